"""Linear blend skinning as pure, batched torch functions.

Shapes: B = batch (frames), J = joints, V = vertices, F = faces, K = influences per vertex.
Every function is differentiable in its float inputs. No state, no globals.
"""

from __future__ import annotations

import torch


def forward_kinematics(
    local_rot: torch.Tensor,
    rest_joints: torch.Tensor,
    parents: list[int],
    root_rot: torch.Tensor | None = None,
    transl: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """World joint rotations and positions of a kinematic tree.

    local_rot:   (B,J,3,3) rotation of each joint relative to its parent (joint 0 included)
    rest_joints: (B,J,3) or (J,3) joint positions at rest (parents come before children)
    parents:     list of J parent indices, parents[0] = -1
    root_rot:    (B,3,3) optional rotation applied to the whole body *about the root joint*
    transl:      (B,3) optional translation added to everything (SMPL-X ``transl`` semantics:
                 the root joint ends at rest_joints[0] + transl)
    returns:     world rotations (B,J,3,3), world joint positions (B,J,3)
    """
    B, J = local_rot.shape[:2]
    rest = rest_joints.expand(B, J, 3) if rest_joints.dim() == 2 else rest_joints
    offsets = rest.clone()
    offsets[:, 1:] = rest[:, 1:] - rest[:, parents[1:]]
    rot0 = local_rot[:, 0] if root_rot is None else root_rot @ local_rot[:, 0]
    rots, pos = [rot0], [rest[:, 0]]
    for j in range(1, J):
        p = parents[j]
        rots.append(rots[p] @ local_rot[:, j])
        pos.append(pos[p] + (rots[p] @ offsets[:, j, :, None])[..., 0])
    R = torch.stack(rots, 1)
    P = torch.stack(pos, 1)
    if transl is not None:
        P = P + transl[:, None, :]
    return R, P


def skinning_transforms(
    world_rot: torch.Tensor,
    world_pos: torch.Tensor,
    rest_joints: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-joint affine maps from rest to posed space: x' = A x + b.

    world_rot (B,J,3,3), world_pos (B,J,3), rest_joints (B,J,3)|(J,3) -> A (B,J,3,3), b (B,J,3)
    """
    rest = rest_joints.expand_as(world_pos)
    b = world_pos - (world_rot @ rest[..., None])[..., 0]
    return world_rot, b


def blend_transforms(weights: torch.Tensor, A: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-vertex blended maps: weights (V,J), A (B,J,3,3), b (B,J,3) -> T (B,V,3,3), t (B,V,3),
    one matrix product each (no gathers: cheap forward and backward)."""
    T = torch.einsum("vj,bjkl->bvkl", weights, A)
    t = torch.einsum("vj,bjk->bvk", weights, b)
    return T, t


def fixed_point_coefficients(
    points: torch.Tensor,
    weights: torch.Tensor,
    homogeneous: float = 1.0,
) -> torch.Tensor:
    """LBS of points that do not change with pose, as coefficients: points (V,3), weights (V,J) ->
    C (V,J*4) with C[v, 4j:4j+4] = w_vj (x_v, homogeneous), so that :func:`skin_fixed` poses them
    with one matrix product. ``homogeneous = 0`` skins directions (normals) instead of points."""
    h = torch.full_like(points[:, :1], homogeneous)
    return (weights[:, :, None] * torch.cat([points, h], 1)[:, None, :]).reshape(len(points), -1)


def skin_fixed(coeffs: torch.Tensor, A: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """coeffs (V,J*4) of :func:`fixed_point_coefficients`, A (B,J,3,3), b (B,J,3) -> (B,V,3):
    Σ_j w_vj (A_j x_v + b_j) as one (V,J*4) x (J*4,3) product per frame, with no (B,V,3,3)
    blended matrices (forward 3.4x, forward+backward 2.6x faster than :func:`skin_dense` on 3000
    vertices of 120 frames, bench/collision.py)."""
    stacked = torch.cat([A.transpose(-1, -2), b[:, :, None, :]], 2).reshape(A.shape[0], -1, 3)  # (B,J*4,3)
    return torch.einsum("vm,bmk->bvk", coeffs, stacked)


def skin_dense(
    v_rest: torch.Tensor,
    weights: torch.Tensor,
    A: torch.Tensor,
    b: torch.Tensor,
) -> torch.Tensor:
    """Dense LBS: v_rest (B,V,3), weights (V,J), A (B,J,3,3), b (B,J,3) -> (B,V,3)."""
    T, t = blend_transforms(weights, A, b)
    return (T @ v_rest[..., None])[..., 0] + t


def blend_shapes(coeffs: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
    """coeffs (B,C), dirs (V,3,C) -> displacements (B,V,3)."""
    return torch.einsum("bc,vkc->bvk", coeffs, dirs)


def pose_feature(local_rot: torch.Tensor) -> torch.Tensor:
    """SMPL pose-corrective feature: (R_j - I) for joints 1.. flattened: (B,J,3,3) -> (B,(J-1)*9)."""
    eye = torch.eye(3, dtype=local_rot.dtype, device=local_rot.device)
    return (local_rot[:, 1:] - eye).reshape(local_rot.shape[0], -1)


def face_normals(verts: torch.Tensor, faces: torch.Tensor, normalise: bool = True) -> torch.Tensor:
    """verts (B,V,3), faces (F,3) long -> (B,F,3); unnormalised normals have |n| = 2 * area."""
    v0, v1, v2 = verts[:, faces[:, 0]], verts[:, faces[:, 1]], verts[:, faces[:, 2]]
    n = torch.cross(v1 - v0, v2 - v0, dim=-1)
    return torch.nn.functional.normalize(n, dim=-1) if normalise else n


def vertex_normals(verts: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Area-weighted vertex normals: verts (B,V,3), faces (F,3) -> (B,V,3) unit."""
    fn = face_normals(verts, faces, normalise=False)  # (B,F,3)
    vn = torch.zeros_like(verts)
    for k in range(3):
        vn = vn.index_add(1, faces[:, k], fn)
    return torch.nn.functional.normalize(vn, dim=-1)
