import numpy as np
import pytest
import torch

from mi_msdi.body.models import SMPLX, MannequinBody, ModelFileError, load_body
from mi_msdi.body.motion import X_from_axis_angle, joint_positions
from mi_msdi.body.rotations import axis_angle_to_matrix, matrix_to_6d


def _random_pose(B, seed):
    rng = np.random.default_rng(seed)
    return (
        torch.tensor(rng.normal(size=(B, 3))),
        torch.tensor(rng.normal(size=(B, 3))),
        torch.tensor(rng.normal(scale=0.6, size=(B, 21, 3))),
        torch.tensor(rng.normal(size=(B, 10))),
    )


@pytest.mark.parametrize("flat_hand_mean", [False, True])
def test_smplx_matches_smplx_package(smplx_file, flat_hand_mean):
    smplx = pytest.importorskip("smplx")
    B = 4
    ref = smplx.create(
        smplx_file,
        model_type="smplx",
        use_pca=False,
        flat_hand_mean=flat_hand_mean,
        num_betas=10,
        dtype=torch.float64,
        batch_size=B,
    )
    ours = SMPLX(smplx_file, flat_hand_mean=flat_hand_mean, dtype=torch.float64)
    t, go, bp, be = _random_pose(B, 1)
    r = ref(transl=t, global_orient=go, body_pose=bp.reshape(B, 63), betas=be)
    o = ours(t, go, bp, be)
    assert np.abs(r.vertices.detach().numpy() - o.vertices.numpy()).max() <= 1e-5
    assert np.abs(r.joints[:, :55].detach().numpy() - o.joints.numpy()).max() <= 1e-5
    # non-zero pose correctives are really exercised
    assert np.abs(ours.posedirs.numpy()).max() > 0


def test_smplx_accepts_matrices_6d_axis_angle(smplx_file):
    ours = SMPLX(smplx_file, dtype=torch.float64)
    t, go, bp, be = _random_pose(2, 2)
    a = ours(t, go, bp, be).vertices
    b = ours(t, axis_angle_to_matrix(go), axis_angle_to_matrix(bp), be).vertices
    c = ours(t, matrix_to_6d(axis_angle_to_matrix(go)), matrix_to_6d(axis_angle_to_matrix(bp)), be).vertices
    torch.testing.assert_close(a, b)
    torch.testing.assert_close(a, c)


def test_smplx_differentiable_in_every_input(smplx_file):
    ours = SMPLX(smplx_file, dtype=torch.float64)
    t, go, bp, be = (x.clone().requires_grad_() for x in _random_pose(1, 3))
    ours(t, go, bp, be).vertices.square().sum().backward()
    for x in (t, go, bp, be):
        assert x.grad is not None and torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0


def test_missing_smplx_file_message(tmp_path, monkeypatch):
    monkeypatch.delenv("MI_MSDI_SMPLX_DIR", raising=False)
    with pytest.raises(ModelFileError, match="mannequin") as e:
        load_body(str(tmp_path / "SMPLX_NEUTRAL.npz"))
    assert "SMPLX_NEUTRAL.npz" in str(e.value) and "MI_MSDI_SMPLX_DIR" in str(e.value)
    with pytest.raises(ModelFileError, match="no SMPLX_NEUTRAL"):
        load_body(str(tmp_path))
    with pytest.raises(ModelFileError, match="no SMPL-X model given"):
        load_body("smplx")
    bad = tmp_path / "bad.npz"
    np.savez(bad, v_template=np.zeros((3, 3)))
    with pytest.raises(ModelFileError, match="missing"):
        SMPLX(str(bad))


def test_smplx_dir_from_environment(smplx_file, monkeypatch):
    import os

    monkeypatch.setenv("MI_MSDI_SMPLX_DIR", os.path.dirname(smplx_file))
    assert load_body("smplx").path == smplx_file


@pytest.mark.parametrize("seed", [0, 1])
def test_mannequin_matches_numpy_skinning(seed):
    from mannequin import Mannequin

    rng = np.random.default_rng(seed)
    betas = rng.normal(size=10).astype(np.float32) * (seed > 0)
    ref = Mannequin("wooden", shape=betas)
    body = MannequinBody(betas, dtype=torch.float64)
    pose = ref.rest_pose(batch_dims=(3,))
    pose["body_pose"] = rng.normal(scale=0.6, size=(3, 21, 3)).astype(np.float32)
    pose["global_rotation"] = rng.normal(size=(3, 3)).astype(np.float32)
    pose["global_translation"] = rng.normal(size=(3, 3)).astype(np.float32)
    expected = ref.vertices(pose)
    go = torch.tensor(pose["global_rotation"], dtype=torch.float64)
    # mannequin-x rotates about the origin; our protocol uses SMPL-X transl (about the pelvis)
    j0 = body.rest_joints()[0]
    transl = torch.tensor(pose["global_translation"], dtype=torch.float64) + axis_angle_to_matrix(go) @ j0 - j0
    out = body(transl, go, torch.tensor(pose["body_pose"], dtype=torch.float64))
    assert np.abs(out.vertices.numpy() - expected).max() <= 1e-5
    joints = ref.joint_transforms(pose)[..., :3, 3]
    assert np.abs(out.joints.numpy() - joints).max() <= 1e-5


def test_mannequin_joint_names_are_smplx():
    from mannequin import Mannequin

    from mi_msdi.body.models import BODY_JOINT_NAMES

    names = Mannequin("wooden").joint_names[:22]
    assert [n.lower() for n in names] == [n.replace("left_", "l_").replace("right_", "r_") for n in BODY_JOINT_NAMES]


def test_mannequin_betas_are_fixed_per_instance(mannequin):
    with pytest.raises(ValueError, match="not differentiable"):
        mannequin(torch.zeros(1, 3), torch.zeros(1, 3), torch.zeros(1, 21, 3), betas=torch.ones(10))


def test_fk_joints_equal_body_joints(mannequin):
    rng = np.random.default_rng(5)
    X = X_from_axis_angle(rng.normal(size=(4, 3)), rng.normal(size=(4, 3)), rng.normal(scale=0.5, size=(4, 63)))
    J = joint_positions(X, mannequin)
    from mi_msdi.body.motion import body_inputs

    out = mannequin(*body_inputs(X))
    torch.testing.assert_close(J, out.joints[:, :22])
    # the pelvis sits at rest_pelvis + transl (SMPL-X semantics), whatever the orientation
    torch.testing.assert_close(J[:, 0], mannequin.rest_joints()[0] + X[:, :3], atol=1e-6, rtol=0)


def test_surface_points_are_the_skinned_vertices_and_normals(mannequin):
    """The collision test's vertex subset: positions = the full forward's vertices there; normals
    = the rest normals moved by each vertex's K weighted joint rotations (the sparse oracle)."""
    from mi_msdi.body.motion import body_inputs

    rng = np.random.default_rng(6)
    X = X_from_axis_angle(rng.normal(size=(3, 3)), rng.normal(size=(3, 3)), rng.normal(scale=0.5, size=(3, 63)))
    index = torch.from_numpy(np.sort(rng.choice(len(mannequin.rest_vertices()), 500, replace=False)))
    pts, n = mannequin.surface_points(*body_inputs(X), index)
    torch.testing.assert_close(pts, mannequin(*body_inputs(X)).vertices[:, index], atol=2e-6, rtol=0)
    R = mannequin(*body_inputs(X)).joint_rotations  # world rotations = the skinning maps' linear parts
    rest_n = mannequin.rest_normals()[index]
    idx, w = mannequin.idx[index], mannequin.w[index]  # (M,K) influences, weights
    ref = ((R[:, idx] @ rest_n[None, :, None, :, None])[..., 0] * w[None, ..., None]).sum(2)
    torch.testing.assert_close(n, torch.nn.functional.normalize(ref, dim=-1), atol=2e-6, rtol=0)
    torch.testing.assert_close(mannequin.posed_points(*body_inputs(X), index), pts, atol=0, rtol=0)


def test_fixed_point_skinning_equals_dense_lbs_and_its_gradients():
    """lbs.skin_fixed (one product with precomputed coefficients) against lbs.skin_dense, values
    and gradients w.r.t. the joint maps, in float64."""
    from mi_msdi.body import lbs

    g = torch.Generator().manual_seed(3)
    V, J, B = 40, 7, 3
    pts = torch.randn(V, 3, dtype=torch.float64, generator=g)
    w = torch.rand(V, J, dtype=torch.float64, generator=g)
    w = w / w.sum(1, keepdim=True)
    A = torch.randn(B, J, 3, 3, dtype=torch.float64, generator=g, requires_grad=True)
    b = torch.randn(B, J, 3, dtype=torch.float64, generator=g, requires_grad=True)
    dense = lbs.skin_dense(pts.expand(B, V, 3), w, A, b)
    fixed = lbs.skin_fixed(lbs.fixed_point_coefficients(pts, w), A, b)
    torch.testing.assert_close(fixed, dense, atol=1e-12, rtol=0)
    up = torch.randn(B, V, 3, dtype=torch.float64, generator=g)
    gd = torch.autograd.grad((dense * up).sum(), (A, b))
    gf = torch.autograd.grad((fixed * up).sum(), (A, b))
    for x, y in zip(gf, gd):
        torch.testing.assert_close(x, y, atol=1e-12, rtol=0)
    # directions (homogeneous 0) ignore the translations
    direction = lbs.skin_fixed(lbs.fixed_point_coefficients(pts, w, 0.0), A, b)
    torch.testing.assert_close(
        direction, lbs.skin_dense(pts.expand(B, V, 3), w, A, torch.zeros_like(b)), atol=1e-12, rtol=0
    )


def test_rest_pose_stands_on_floor(mannequin):
    assert 1.0 < mannequin.floor_offset() < 1.5
    n = mannequin(torch.zeros(1, 3), torch.zeros(1, 3), torch.zeros(1, 21, 3)).normals
    assert torch.allclose(n.norm(dim=-1), torch.ones(1))


def test_smplx_joints_with_per_frame_betas(smplx_file):
    """joints() with betas (B,10) gives each frame its own skeleton: equal to the full forward's
    joints (which blend the shape per frame) and to one call per frame."""
    ours = SMPLX(smplx_file, dtype=torch.float64)
    t, go, bp, be = _random_pose(3, 5)
    J = ours.joints(t, go, bp, be)
    torch.testing.assert_close(J, ours(t, go, bp, be).joints[:, : J.shape[1]])
    for i in range(3):
        torch.testing.assert_close(J[i : i + 1], ours.joints(t[i : i + 1], go[i : i + 1], bp[i : i + 1], be[i]))
    assert (J[0] - ours.joints(t, go, bp, be[0])[0]).abs().max() < 1e-12  # frame 0's own shape
    assert (J[1] - ours.joints(t, go, bp, be[0])[1]).abs().max() > 1e-3  # not frame 0's shape for frame 1


def test_body_models_are_modules_with_buffers(smplx_file):
    """The arrays are buffers: .double() moves the whole model (and its cached rest geometry), and
    the result equals a model built in float64."""
    for make in (lambda dt: SMPLX(smplx_file, dtype=dt), lambda dt: MannequinBody(dtype=dt)):
        body = make(torch.float32)
        assert isinstance(body, torch.nn.Module) and len(list(body.buffers())) >= 5
        body.rest_vertices()  # fills the cache in float32
        body.double()
        ref = make(torch.float64)
        assert body.dtype == torch.float64 and body.rest_vertices().dtype == torch.float64
        t, go, bp, be = _random_pose(2, 7)
        be = be if isinstance(body, SMPLX) else None
        torch.testing.assert_close(body(t, go, bp, be).vertices, ref(t, go, bp, be).vertices, rtol=1e-6, atol=1e-6)
