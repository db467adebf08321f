"""HumanML3D-layout features: exactness, invariances, contacts, gradients, and an oracle written
here from the official definitions (HumanML3D's process_file / recover_from_ric: quaternions,
qbetween, arcsin of the rotation velocity's y component), independent of our implementation."""

import math

import numpy as np
import pytest
import torch
from scipy.ndimage import gaussian_filter1d

from mi_msdi.body import features as F
from mi_msdi.body.models import MannequinBody
from mi_msdi.body.motion import X_from_axis_angle, joint_positions


@pytest.fixture(scope="module")
def body64():
    return MannequinBody(dtype=torch.float64)


def synthetic_walk(n=60, turn=0.4, speed=(0.4, 1.0), seed=0, dtype=torch.float32):
    """A root that moves along a curve and turns, legs and arms swinging."""
    g = torch.Generator().manual_seed(seed)
    t = torch.arange(n, dtype=torch.float64) / 20.0
    pose = torch.zeros(n, 21, 3, dtype=torch.float64)
    ph = 2 * math.pi * 1.8 * t / 2
    pose[:, 0, 0], pose[:, 1, 0] = 0.5 * torch.sin(ph), -0.5 * torch.sin(ph)  # hips
    pose[:, 3, 0], pose[:, 4, 0] = 0.3 * (1 + torch.sin(ph)), 0.3 * (1 - torch.sin(ph))  # knees
    pose[:, 15, 2], pose[:, 16, 2] = -1.2 + 0.2 * torch.sin(ph), 1.2 + 0.2 * torch.sin(ph)  # arms down
    pose += 0.02 * torch.randn(pose.shape, generator=g, dtype=torch.float64)
    root = torch.zeros(n, 3, dtype=torch.float64)
    root[:, 1] = turn * t
    trans = torch.stack([speed[0] * t, torch.full((n,), 0.9, dtype=torch.float64), speed[1] * t], 1)
    X = X_from_axis_angle(trans.numpy(), root.numpy(), pose.reshape(n, 63).numpy())
    return X.to(dtype)


# -------------------------------------------------------------------------------------------------
# the oracle: HumanML3D's definitions with quaternions (w, x, y, z), numpy float64
# -------------------------------------------------------------------------------------------------


def qmul(a, b):
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        -1,
    )


def qinv(q):
    return q * np.array([1, -1, -1, -1])


def qrot(q, v):
    qv = np.concatenate([np.zeros(v.shape[:-1] + (1,)), v], -1)
    return qmul(qmul(q, qv), qinv(q))[..., 1:]


def qbetween(a, b):
    """Rotation taking direction a onto b (HumanML3D's qbetween_np)."""
    v = np.cross(a, b)
    w = np.sqrt((a**2).sum(-1) * (b**2).sum(-1)) + (a * b).sum(-1)
    q = np.concatenate([w[..., None], v], -1)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def oracle_features(positions, sigma=20.0, thres=0.002):
    """process_file without the skeleton steps (the joints are given), for rows 0..N-2."""
    pos = positions.copy()
    r_hip, l_hip, sdr_r, sdr_l = 2, 1, 17, 16
    # per-frame root rotation from the smoothed forward direction (inverse_kinematics_np)
    across = (pos[:, r_hip] - pos[:, l_hip]) + (pos[:, sdr_r] - pos[:, sdr_l])
    across = across / np.linalg.norm(across, axis=-1, keepdims=True)
    forward = np.cross(np.array([[0, 1, 0]]), across, axis=-1)
    forward = gaussian_filter1d(forward, sigma, axis=0, mode="nearest")
    forward = forward / np.linalg.norm(forward, axis=-1, keepdims=True)
    r_rot = qbetween(forward, np.tile([0.0, 0.0, 1.0], (len(pos), 1)))

    # feet
    def detect(ids):
        d = ((pos[1:, ids] - pos[:-1, ids]) ** 2).sum(-1)
        return (d < thres).astype(np.float64)

    feet_l, feet_r = detect([7, 10]), detect([8, 11])
    velocity = qrot(r_rot[1:], pos[1:, 0] - pos[:-1, 0])
    r_velocity = qmul(r_rot[1:], qinv(r_rot[:-1]))
    # HumanML3D takes arcsin of y without fixing the quaternion's sign: where the heading crosses
    # 180 deg, qbetween flips and the velocity changes sign. Ours is the wrapped angle difference;
    # the oracle picks the w >= 0 quaternion, the one that value corresponds to.
    r_velocity = r_velocity * np.where(r_velocity[:, :1] < 0, -1.0, 1.0)
    ric = pos.copy()
    ric[..., 0] -= pos[:, 0:1, 0]
    ric[..., 2] -= pos[:, 0:1, 2]
    ric = qrot(np.repeat(r_rot[:, None], 22, 1), ric)
    root_y = pos[:, 0, 1:2]
    r_vel = np.arcsin(r_velocity[:, 2:3])
    l_vel = velocity[:, [0, 2]]
    local_vel = qrot(np.repeat(r_rot[:-1, None], 22, 1), pos[1:] - pos[:-1]).reshape(len(pos) - 1, -1)
    return np.concatenate(
        [r_vel, l_vel, root_y[:-1], ric[:-1, 1:].reshape(len(pos) - 1, -1), local_vel, feet_l, feet_r], -1
    )


def oracle_recover(data):
    """recover_from_ric with quaternions."""
    rot_vel = data[:, 0]
    ang = np.zeros_like(rot_vel)
    ang[1:] = rot_vel[:-1]
    ang = np.cumsum(ang)
    q = np.zeros((len(data), 4))
    q[:, 0], q[:, 2] = np.cos(ang), np.sin(ang)
    r_pos = np.zeros((len(data), 3))
    r_pos[1:, [0, 2]] = data[:-1, 1:3]
    r_pos = qrot(qinv(q), r_pos)
    r_pos = np.cumsum(r_pos, 0)
    r_pos[:, 1] = data[:, 3]
    ric = data[:, 4:67].reshape(-1, 21, 3)
    world = qrot(np.repeat(qinv(q)[:, None], 21, 1), ric)
    world[..., 0] += r_pos[:, None, 0]
    world[..., 2] += r_pos[:, None, 2]
    return np.concatenate([r_pos[:, None], world], 1)


def test_matches_the_oracle_on_synthetic_motions(body64):
    for seed, turn in ((0, 0.4), (1, -1.5), (2, 3.0)):
        X = synthetic_walk(70, turn=turn, seed=seed, dtype=torch.float64)
        f = F.motion_to_features(X, body64).numpy()
        J = joint_positions(X, body64).numpy()
        ref = oracle_features(J)
        ours = np.concatenate([f[:-1, :67], f[:-1, F.LOCAL_VEL], f[:-1, F.CONTACTS]], 1)
        np.testing.assert_allclose(ours, ref, atol=1e-9)
        # and the oracle's recovery of our features gives the joints in the canonical frame
        np.testing.assert_allclose(F.recover_joints(torch.from_numpy(f)).numpy(), oracle_recover(f), atol=1e-9)


def test_round_trip_features_joints_features(body64):
    X = synthetic_walk(80, turn=1.0, dtype=torch.float64)
    f = F.motion_to_features(X, body64)
    J = F.recover_joints(f)
    f2 = F.joints_to_features(J, f[:, F.ROT].reshape(-1, 21, 6))
    assert (f2 - f).abs().max() <= 1e-5
    # and through X: features -> X -> features
    X2 = F.features_to_motion(f, body64).double()
    f3 = F.motion_to_features(X2, body64)
    assert (f3 - f).abs().max() <= 1e-5


def test_invariant_to_rotation_about_y_and_translation(body64):
    from mi_msdi.corpus.build import rotate_about_y
    from mi_msdi.body.rotations import rotation_about_y

    X = synthetic_walk(60, dtype=torch.float64)
    f = F.motion_to_features(X, body64)
    Ry = rotation_about_y(torch.tensor([1.1], dtype=torch.float64))[0]
    Y = rotate_about_y(X, Ry, body64, origin=torch.tensor([3.0, 0.0, -2.0], dtype=torch.float64))
    Y[:, [0, 2]] += torch.tensor([5.0, -7.0], dtype=torch.float64)
    assert (F.motion_to_features(Y, body64) - f).abs().max() < 1e-9


def test_contact_labels_of_a_synthetic_gait():
    """A foot planted for 10 frames, then lifted and moved at 1.2 m/s (6 cm a frame)."""
    n = 20
    J = torch.zeros(n, 22, 3, dtype=torch.float64)
    J[:, 1], J[:, 2], J[:, 16], J[:, 17] = (
        torch.tensor(v, dtype=torch.float64) for v in ([0.1, 0.9, 0], [-0.1, 0.9, 0], [0.2, 1.4, 0], [-0.2, 1.4, 0])
    )
    J[10:, 7, 2] = 0.06 * torch.arange(1, n - 9, dtype=torch.float64)  # left ankle moves after frame 9
    J[:, 10] = J[:, 7] + torch.tensor([0, 0, 0.1], dtype=torch.float64)
    J[::2, 8, 0] = 0.05  # the right ankle jitters 5 cm a frame: squared 0.0025 > 0.002
    c = F.foot_contacts(J)
    assert c[:9, 0].eq(1).all() and c[9:, 0].eq(0).all() and c[9:, 1].eq(0).all()
    assert c[:, 2].eq(0).all() and c[:, 3].eq(1).all()


def test_gradients_of_features_wrt_X_match_finite_differences(body64):
    X = synthetic_walk(24, dtype=torch.float64).requires_grad_(True)
    w = torch.randn(24, F.DIM, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    w[:, F.CONTACTS] = 0  # thresholded labels have no gradient
    loss = lambda Y: (F.motion_to_features(Y, body64, sigma=3.0) * w).sum()  # noqa: E731
    (g,) = torch.autograd.grad(loss(X), X)
    rng = np.random.default_rng(0)
    for _ in range(10):
        i, j = int(rng.integers(24)), int(rng.integers(135))
        eps = 1e-6
        Xp, Xm = X.detach().clone(), X.detach().clone()
        Xp[i, j] += eps
        Xm[i, j] -= eps
        fd = (loss(Xp) - loss(Xm)) / (2 * eps)
        assert float(fd) == pytest.approx(float(g[i, j]), rel=1e-5, abs=1e-7), (i, j)


def test_smoothing_equals_scipy():
    x = torch.randn(3, 90, 3, dtype=torch.float64)
    for sigma in (1.0, 20.0):
        np.testing.assert_allclose(
            F.gaussian_smooth(x, sigma, dim=-2).numpy(),
            gaussian_filter1d(x.numpy(), sigma, axis=-2, mode="nearest"),
            atol=1e-12,
        )


def test_uniform_skeleton_keeps_directions_and_sets_lengths(body64):
    J = joint_positions(synthetic_walk(10, dtype=torch.float64), body64)[:, :22]
    target = F.bone_lengths(J[0]) * torch.linspace(0.8, 1.2, 22, dtype=torch.float64)
    U = F.uniform_skeleton(J, target)
    np.testing.assert_allclose(F.bone_lengths(U).numpy(), target.expand(10, 22).numpy(), atol=1e-9)
    for j in range(1, 22):
        p = F.PARENTS22[j]
        a, b = J[:, j] - J[:, p], U[:, j] - U[:, p]
        cos = (a * b).sum(-1) / (a.norm(dim=-1) * b.norm(dim=-1))
        assert cos.min() > 1 - 1e-12
    src = F.bone_lengths(J[0])
    np.testing.assert_allclose(U[:, 0].numpy(), (J[:, 0] * (target[5] + target[8]) / (src[5] + src[8])).numpy())


def test_wrong_layout_is_a_clear_error(tmp_path):
    from mi_msdi.prior.model import MDM, MDMConfig
    from mi_msdi.prior.prior import MotionPrior, PriorError

    with pytest.raises(F.FeatureError, match="263"):
        F.recover_joints(torch.zeros(10, 135))
    with pytest.raises(PriorError, match="hml263"):
        MotionPrior(
            MDM(MDMConfig(nfeats=135, latent_dim=32, ff_size=32, num_layers=1, num_heads=2)),
            torch.zeros(135),
            torch.ones(135),
            80,
        )
    old = tmp_path / "old.pt"
    torch.save({"format": "mi_msdi-prior-1", "config": {"nfeats": 135}}, old)
    with pytest.raises(PriorError, match="old X135 layout"):
        MotionPrior.load(str(old))
    odd = tmp_path / "odd.pt"
    torch.save({"format": "mi_msdi-prior-2", "layout": "hml135", "config": {"nfeats": 135}}, odd)
    with pytest.raises(PriorError, match="feature layout 'hml135'"):
        MotionPrior.load(str(odd))
