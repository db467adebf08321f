import roma
import torch

from mi_msdi.body import rotations as R


def _rand_aa(n, scale=1.5, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, 3, generator=g, dtype=torch.float64) * scale


def test_axis_angle_matrix_against_roma():
    aa = torch.cat([_rand_aa(200), torch.zeros(1, 3, dtype=torch.float64), torch.full((1, 3), 1e-6, dtype=torch.float64)])
    torch.testing.assert_close(R.axis_angle_to_matrix(aa), roma.rotvec_to_rotmat(aa), atol=1e-10, rtol=0)
    M = roma.rotvec_to_rotmat(aa)
    torch.testing.assert_close(R.matrix_to_axis_angle(M), roma.rotmat_to_rotvec(M), atol=1e-8, rtol=0)


def test_quaternion_conventions_against_roma():
    aa = _rand_aa(100)
    q_xyzw = roma.rotvec_to_unitquat(aa)
    q_wxyz = R.axis_angle_to_quaternion(aa)
    torch.testing.assert_close(q_wxyz, torch.cat([q_xyzw[:, 3:], q_xyzw[:, :3]], 1), atol=1e-10, rtol=0)
    M = R.quaternion_to_matrix(q_wxyz)
    torch.testing.assert_close(M, roma.unitquat_to_rotmat(q_xyzw), atol=1e-10, rtol=0)
    q2 = R.matrix_to_quaternion(M)
    assert torch.allclose(torch.abs((q2 * q_wxyz).sum(-1)), torch.ones(100, dtype=torch.float64), atol=1e-10)
    a, b = R.axis_angle_to_quaternion(_rand_aa(50, seed=1)), R.axis_angle_to_quaternion(_rand_aa(50, seed=2))
    torch.testing.assert_close(R.quaternion_to_matrix(R.quaternion_multiply(a, b)),
                               R.quaternion_to_matrix(a) @ R.quaternion_to_matrix(b), atol=1e-10, rtol=0)


def test_6d_round_trip_and_row_convention():
    M = R.axis_angle_to_matrix(_rand_aa(100))
    d6 = R.matrix_to_6d(M)
    torch.testing.assert_close(d6[:, :3], M[:, 0, :])  # first *row*
    torch.testing.assert_close(R.rotation_6d_to_matrix(d6), M, atol=1e-12, rtol=0)
    noisy = d6 + 0.05 * torch.randn_like(d6)
    Mn = R.rotation_6d_to_matrix(noisy)
    torch.testing.assert_close(Mn @ Mn.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(100, 3, 3), atol=1e-12, rtol=0)
    assert torch.allclose(torch.linalg.det(Mn), torch.ones(100, dtype=torch.float64))


def test_gradients_finite_near_identity():
    aa = torch.zeros(4, 3, dtype=torch.float64, requires_grad=True)
    R.axis_angle_to_matrix(aa).sum().backward()
    assert torch.isfinite(aa.grad).all()
    assert torch.autograd.gradcheck(R.axis_angle_to_matrix, (_rand_aa(3).requires_grad_(),))
    assert torch.autograd.gradcheck(R.rotation_6d_to_matrix, (torch.randn(3, 6, dtype=torch.float64, requires_grad=True),))
