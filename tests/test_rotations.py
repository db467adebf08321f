"""Rotation conversions (on roma) against SciPy's ``Rotation`` in float64, an independent
implementation, and the conventions the package documents (wxyz quaternions, 6D = two rows)."""

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from mi_msdi.body import rotations as R


def _rand_aa(n, scale=1.5, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, 3, generator=g, dtype=torch.float64) * scale


def _scipy(aa):
    return Rotation.from_rotvec(aa.numpy())


def test_axis_angle_matrix_against_scipy():
    aa = torch.cat(
        [_rand_aa(200), torch.zeros(1, 3, dtype=torch.float64), torch.full((1, 3), 1e-6, dtype=torch.float64)]
    )
    np.testing.assert_allclose(R.axis_angle_to_matrix(aa).numpy(), _scipy(aa).as_matrix(), atol=1e-10, rtol=0)
    M = torch.from_numpy(_scipy(aa).as_matrix())
    np.testing.assert_allclose(
        R.matrix_to_axis_angle(M).numpy(), Rotation.from_matrix(M.numpy()).as_rotvec(), atol=1e-8, rtol=0
    )
    assert float(R.matrix_to_axis_angle(M).norm(dim=-1).max()) <= np.pi + 1e-12


def test_quaternions_are_wxyz_against_scipy():
    aa = _rand_aa(100)
    xyzw = _scipy(aa).as_quat()  # SciPy: scalar last
    q = R.axis_angle_to_quaternion(aa)
    same = np.sign((q.numpy()[:, 1:] * xyzw[:, :3]).sum(1) + q.numpy()[:, 0] * xyzw[:, 3])[:, None]
    np.testing.assert_allclose(q.numpy(), same * np.concatenate([xyzw[:, 3:], xyzw[:, :3]], 1), atol=1e-10, rtol=0)
    M = R.quaternion_to_matrix(q)
    np.testing.assert_allclose(M.numpy(), _scipy(aa).as_matrix(), atol=1e-10, rtol=0)
    q2 = R.matrix_to_quaternion(M)
    assert (q2[:, 0] >= 0).all()
    np.testing.assert_allclose(np.abs((q2 * q).sum(-1).numpy()), 1.0, atol=1e-10)
    np.testing.assert_allclose(R.quaternion_to_axis_angle(q2).numpy(), _scipy(aa).as_rotvec(), atol=1e-8, rtol=0)
    a, b = _rand_aa(50, seed=1), _rand_aa(50, seed=2)
    ab = R.quaternion_multiply(R.axis_angle_to_quaternion(a), R.axis_angle_to_quaternion(b))
    np.testing.assert_allclose(
        R.quaternion_to_matrix(ab).numpy(), (_scipy(a) * _scipy(b)).as_matrix(), atol=1e-10, rtol=0
    )


def test_6d_round_trip_and_row_convention():
    M = R.axis_angle_to_matrix(_rand_aa(100))
    d6 = R.matrix_to_6d(M)
    torch.testing.assert_close(d6[:, :3], M[:, 0, :])  # first *row*
    torch.testing.assert_close(R.rotation_6d_to_matrix(d6), M, atol=1e-12, rtol=0)
    noisy = d6 + 0.05 * torch.randn_like(d6)
    Mn = R.rotation_6d_to_matrix(noisy)
    torch.testing.assert_close(
        Mn @ Mn.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(100, 3, 3), atol=1e-12, rtol=0
    )
    assert torch.allclose(torch.linalg.det(Mn), torch.ones(100, dtype=torch.float64))
    # Gram-Schmidt keeps the first row's direction and the second row in the plane of the two
    torch.testing.assert_close(Mn[:, 0], torch.nn.functional.normalize(noisy[:, :3], dim=-1), atol=1e-12, rtol=0)
    assert float((Mn[:, 2] * noisy[:, 3:]).sum(-1).abs().max()) < 1e-12


def test_gradients_finite_near_identity():
    aa = torch.zeros(4, 3, dtype=torch.float64, requires_grad=True)
    R.axis_angle_to_matrix(aa).sum().backward()
    assert torch.isfinite(aa.grad).all()
    assert torch.autograd.gradcheck(R.axis_angle_to_matrix, (_rand_aa(3).requires_grad_(),))
    assert torch.autograd.gradcheck(
        R.rotation_6d_to_matrix, (torch.randn(3, 6, dtype=torch.float64, requires_grad=True),)
    )
    assert torch.autograd.gradcheck(R.matrix_to_axis_angle, (R.axis_angle_to_matrix(_rand_aa(3)).requires_grad_(),))


def test_rotation_about_y_and_between():
    a = torch.tensor([0.3, -1.2, 2.5], dtype=torch.float64)
    np.testing.assert_allclose(
        R.rotation_about_y(a).numpy(), Rotation.from_euler("y", a.numpy()[:, None]).as_matrix(), atol=1e-12
    )
    u, v = _rand_aa(20, seed=3), _rand_aa(20, seed=4)
    Q = R.rotation_between(u, v)
    np.testing.assert_allclose(
        torch.nn.functional.normalize((Q @ u[..., None])[..., 0], dim=-1).numpy(),
        torch.nn.functional.normalize(v, dim=-1).numpy(),
        atol=1e-10,
    )
