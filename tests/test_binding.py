import numpy as np
import pytest
import torch

from mi_msdi.assets.gaussians import GaussianCloud, read_ply, write_ply
from mi_msdi.assets.human import GaussianHuman, load_human, procedural_human
from mi_msdi.assets.binding import bind, binding_from_extras, closest_point_on_triangles, deform
from mi_msdi.body.motion import Motion, X_from_axis_angle
from mi_msdi.body.rotations import axis_angle_to_matrix, quaternion_to_matrix


def test_closest_point_on_triangle_regions():
    a, b, c = np.array([[0.0, 0, 0]]), np.array([[1.0, 0, 0]]), np.array([[0.0, 1, 0]])
    cases = {
        (0.2, 0.2, 0.5): (0.2, 0.2, 0.0),
        (-1, -1, 0): (0, 0, 0),
        (2, -1, 0): (1, 0, 0),
        (0.5, -1, 1): (0.5, 0, 0),
        (1, 1, 0): (0.5, 0.5, 0),
        (-1, 0.5, 0): (0, 0.5, 0),
    }
    for p, q in cases.items():
        pts, bary = closest_point_on_triangles(np.array([p], float), a, b, c)
        np.testing.assert_allclose(pts[0], q, atol=1e-12)
        np.testing.assert_allclose(bary.sum(), 1.0)


def _noisy_cloud(body, n=3000, seed=0):
    """Gaussians off the surface (up to 3 cm), random orientations: not what binding produces."""
    rng = np.random.default_rng(seed)
    v = body.rest_vertices().numpy()
    idx = rng.choice(len(v), n)
    means = v[idx] + rng.normal(scale=0.01, size=(n, 3))
    return GaussianCloud(
        torch.tensor(means, dtype=torch.float32),
        torch.nn.functional.normalize(torch.randn(n, 4), dim=-1),
        torch.rand(n, 3) * 0.01 + 0.002,
        torch.rand(n) * 0.9 + 0.05,
        torch.randn(n, 4, 3),
    )


def test_identity_at_rest(mannequin):
    cloud = _noisy_cloud(mannequin)
    kept, binding, report = bind(cloud, mannequin.rest_vertices(), mannequin.faces)
    assert report.culled == 0 and report.kept == len(cloud)
    means, R, scales = deform(binding, mannequin.rest_vertices()[None], mannequin.faces)
    assert (means[0] - cloud.means).abs().max() <= 1e-5
    assert (R[0] - quaternion_to_matrix(cloud.quats)).abs().max() <= 1e-4
    torch.testing.assert_close(scales[0], cloud.scales, atol=1e-6, rtol=1e-5)
    # and through the body with the rest motion (transl 0)
    human = GaussianHuman(mannequin, kept, binding)
    m, q, s = human.pose(Motion.rest(1).X)
    assert (m[0] - cloud.means).abs().max() <= 1e-5


def test_rigid_body_transform_moves_gaussians_rigidly(mannequin):
    cloud, binding = procedural_human(mannequin, count=2000, seed=1)
    human = GaussianHuman(mannequin, cloud, binding)
    rng = np.random.default_rng(0)
    pose = rng.normal(scale=0.4, size=(1, 63))
    X0 = X_from_axis_angle(np.zeros((1, 3)), np.zeros((1, 3)), pose)
    aa = np.array([[0.3, -1.1, 0.5]])
    t = np.array([[0.7, 0.2, -1.5]])
    X1 = X_from_axis_angle(t, aa, pose)
    m0, q0, s0 = human.pose(X0)
    m1, q1, s1 = human.pose(X1)
    Rg = axis_angle_to_matrix(torch.tensor(aa, dtype=torch.float32))[0]
    j0 = mannequin.rest_joints()[0]
    expected = (m0[0] - j0) @ Rg.T + j0 + torch.tensor(t[0], dtype=torch.float32)
    assert (m1[0] - expected).abs().max() <= 1e-5
    torch.testing.assert_close(quaternion_to_matrix(q1[0]), Rg @ quaternion_to_matrix(q0[0]), atol=1e-4, rtol=0)
    torch.testing.assert_close(s1, s0, atol=1e-6, rtol=1e-5)


def test_binding_is_differentiable_in_X(mannequin):
    cloud, binding = procedural_human(mannequin, count=500)
    human = GaussianHuman(mannequin, cloud, binding)
    X = Motion.rest(2).X.clone().requires_grad_()
    m, q, s = human.pose(X)
    (m.square().sum() + q[..., 1].sum() + s.sum()).backward()
    assert torch.isfinite(X.grad).all() and X.grad[:, :3].abs().sum() > 0 and X.grad[:, 9:].abs().sum() > 0


def test_far_gaussians_are_culled_and_counted(mannequin, capsys):
    cloud = _noisy_cloud(mannequin, n=100)
    cloud.means[:7] += 2.0
    kept, binding, report = bind(cloud, mannequin.rest_vertices(), mannequin.faces, max_distance=0.1)
    assert report.culled == 7 and len(kept) == 93
    assert "culled 7 of 100" in capsys.readouterr().out


def test_bound_human_is_one_ply_file(mannequin, tmp_path):
    cloud, binding = procedural_human(mannequin, count=800)
    write_ply(cloud, tmp_path / "human.ply")
    back = read_ply(tmp_path / "human.ply")
    b2 = binding_from_extras(back.extras, mannequin.rest_vertices(), mannequin.faces)
    torch.testing.assert_close(b2.bary, binding.bary)
    assert torch.equal(b2.face, binding.face)
    c2, b3 = load_human(str(tmp_path / "human.ply"), mannequin)
    X = X_from_axis_angle(
        np.zeros((1, 3)), np.array([[0, 1.0, 0]]), np.random.default_rng(0).normal(scale=0.3, size=(1, 63))
    )
    a = GaussianHuman(mannequin, cloud, binding).pose(X)[0]
    b = GaussianHuman(mannequin, c2, b3).pose(X)[0]
    assert (a - b).abs().max() < 1e-5


def test_binding_for_another_body_is_refused(mannequin):
    cloud, binding = procedural_human(mannequin, count=100)
    extras = dict(cloud.extras)
    extras["bind_face"] = extras["bind_face"] + 10**6
    with pytest.raises(ValueError, match="another body model"):
        binding_from_extras(extras, mannequin.rest_vertices(), mannequin.faces)


def test_procedural_human_looks_like_a_person(mannequin):
    cloud, _ = procedural_human(mannequin, count=5000)
    assert len(cloud) == 5000
    col = cloud.colors.numpy()
    head = cloud.means[:, 1].numpy() > 0.2  # head and neck: skin
    feet = cloud.means[:, 1].numpy() < -1.2  # shoes
    assert col[head].mean(0)[0] > col[head].mean(0)[2]  # skin is reddish
    assert not np.allclose(col[head].mean(0), col[feet].mean(0), atol=0.1)
