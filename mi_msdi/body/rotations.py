"""Rotation conversions in torch, batched over any leading dimensions, on ``roma``.

Conventions (``docs/conventions.md``): quaternions are **wxyz** (roma's are xyzw: converted at
this boundary); 6D = the first two *rows* of the rotation matrix, flattened (PyTorch3D / MDM
``matrix_to_rotation_6d``), mapped back by Gram-Schmidt. All functions are differentiable; shapes
are ``(..., D)``. The tests check them against SciPy's ``Rotation`` in float64.
"""

from __future__ import annotations

import roma
import torch
import torch.nn.functional as F


def axis_angle_to_matrix(aa: torch.Tensor) -> torch.Tensor:
    """(...,3) axis-angle -> (...,3,3) rotation matrices (Rodrigues; first order below 1e-6 rad)."""
    return roma.rotvec_to_rotmat(aa)


def matrix_to_quaternion(R: torch.Tensor) -> torch.Tensor:
    """(...,3,3) -> (...,4) wxyz unit quaternions with w >= 0."""
    q = roma.quat_xyzw_to_wxyz(roma.rotmat_to_unitquat(R))
    return torch.where(q[..., :1] < 0, -q, q)


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """(...,4) wxyz (normalised here) -> (...,3,3)."""
    return roma.unitquat_to_rotmat(roma.quat_wxyz_to_xyzw(F.normalize(q, dim=-1)))


def quaternion_to_axis_angle(q: torch.Tensor) -> torch.Tensor:
    """(...,4) wxyz -> (...,3) axis-angle with angle in [0, pi]."""
    return roma.unitquat_to_rotvec(roma.quat_wxyz_to_xyzw(F.normalize(q, dim=-1)), shortest_arc=True)


def axis_angle_to_quaternion(aa: torch.Tensor) -> torch.Tensor:
    """(...,3) -> (...,4) wxyz."""
    return roma.quat_xyzw_to_wxyz(roma.rotvec_to_unitquat(aa))


def matrix_to_axis_angle(R: torch.Tensor) -> torch.Tensor:
    """(...,3,3) -> (...,3) axis-angle with angle in [0, pi]."""
    return roma.rotmat_to_rotvec(R)


def matrix_to_6d(R: torch.Tensor) -> torch.Tensor:
    """(...,3,3) -> (...,6): first two rows, flattened."""
    return R[..., :2, :].reshape(*R.shape[:-2], 6)


def rotation_6d_to_matrix(d6: torch.Tensor) -> torch.Tensor:
    """(...,6) -> (...,3,3) by Gram-Schmidt on the two rows (the third row is their cross)."""
    rows = torch.stack([d6[..., :3], d6[..., 3:]], -1)  # the two rows as the columns roma orthonormalises
    return roma.special_gramschmidt(rows).transpose(-1, -2)


def axis_angle_to_6d(aa: torch.Tensor) -> torch.Tensor:
    return matrix_to_6d(axis_angle_to_matrix(aa))


def rotation_6d_to_axis_angle(d6: torch.Tensor) -> torch.Tensor:
    return matrix_to_axis_angle(rotation_6d_to_matrix(d6))


def quaternion_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product of wxyz quaternions (..,4) x (..,4)."""
    xyzw = roma.quat_product(roma.quat_wxyz_to_xyzw(a), roma.quat_wxyz_to_xyzw(b))
    return roma.quat_xyzw_to_wxyz(xyzw)


def rotation_between(u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """(...,3), (...,3) -> (...,3,3): the smallest rotation taking the direction of u to that of v
    (about u × v; HumanML3D's ``qbetween``). Undefined for opposite directions."""
    w = u.norm(dim=-1, keepdim=True) * v.norm(dim=-1, keepdim=True) + (u * v).sum(-1, keepdim=True)
    return quaternion_to_matrix(torch.cat([w, torch.cross(u, v, dim=-1)], -1))


def rotation_about_y(angle: torch.Tensor) -> torch.Tensor:
    """(...,) heading angles -> (...,3,3) rotations about +Y (the up axis)."""
    c, s = torch.cos(angle), torch.sin(angle)
    o, z = torch.ones_like(c), torch.zeros_like(c)
    return torch.stack([c, z, s, z, o, z, -s, z, c], -1).reshape(*angle.shape, 3, 3)


def angle_deg(a, b):
    """Angle in degrees between vectors ``a`` and ``b`` (numpy, (...,3) each; 0 = parallel)."""
    import numpy as np

    c = (a * b).sum(-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1) + 1e-12)
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))
