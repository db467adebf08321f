"""Position-based retargeting of any skeleton's motion to the SMPL-X body joints (numpy).

Input: world positions of the 22 SMPL-X body joints (pelvis + 21) per frame, taken from a
source skeleton by name mapping (``BVH_MAPS`` in :mod:`mi_msdi.corpus.sources`), in our frame
(Y up; the source is turned to face +Z first). For every SMPL-X joint we build an orthonormal
frame from its bone direction and a secondary direction (hinge axis of a limb, lateral axis of
pelvis and chest) in the source pose and in the SMPL-X rest pose; the world rotation is
F_src F_rest^T, the local rotation R_parent^T R_joint. So bone *directions* follow the source and
bone *lengths* are SMPL-X's (the rest-pose alignment per joint), and the root trajectory is
scaled by the ratio of leg lengths, then put on the floor.
"""

from __future__ import annotations

import numpy as np

PARENTS22 = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19]
# bone used for each joint's primary direction: joint -> child
CHILD = {
    0: 3,
    1: 4,
    2: 5,
    3: 6,
    4: 7,
    5: 8,
    6: 9,
    7: 10,
    8: 11,
    9: 12,
    12: 15,
    13: 16,
    14: 17,
    16: 18,
    17: 19,
    18: 20,
    19: 21,
}
RIGID = {10: 7, 11: 8, 15: 12, 20: 18, 21: 19}  # joints without a child bone: follow this joint


def _normalize(v, eps=1e-9):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), eps)


def _frame(primary, secondary):
    """(...,3),(...,3) -> (...,3,3) columns [a, b, a x b], a = primary, b = secondary ⟂ a."""
    a = _normalize(primary)
    b = _normalize(secondary - (secondary * a).sum(-1, keepdims=True) * a)
    return np.stack([a, b, np.cross(a, b)], -1)


def _smooth_hinge(upper, lower, fallback, lo=0.08, hi=0.3):
    """Hinge axis of a limb from its two segments, blended to ``fallback`` when nearly straight."""
    c = np.cross(_normalize(upper), _normalize(lower))
    s = np.linalg.norm(c, axis=-1, keepdims=True)
    w = np.clip((s - lo) / (hi - lo), 0.0, 1.0)
    w = w * w * (3 - 2 * w)
    return _normalize(w * c / np.maximum(s, 1e-9) + (1 - w) * _normalize(fallback))


def joint_frames(P: np.ndarray) -> np.ndarray:
    """World frames (...,22,3,3) of the 22 SMPL-X joints from their positions P (...,22,3)."""
    lateral_hips = P[..., 1, :] - P[..., 2, :]  # left hip - right hip: +X at rest
    lateral_chest = P[..., 16, :] - P[..., 17, :]  # left shoulder - right shoulder
    up = P[..., 9, :] - P[..., 0, :]  # pelvis -> spine3
    chest_up = P[..., 12, :] - P[..., 9, :]
    F = np.zeros(P.shape + (3,))
    seg = lambda j: P[..., CHILD[j], :] - P[..., j, :]  # noqa: E731
    mix = lambda a, b, t: (1 - t) * _normalize(a) + t * _normalize(b)  # noqa: E731
    # trunk: primary = up the spine, secondary = lateral (hips at the pelvis, shoulders at the chest)
    F[..., 0, :, :] = _frame(up, lateral_hips)
    F[..., 3, :, :] = _frame(seg(3), mix(lateral_hips, lateral_chest, 1 / 3))
    F[..., 6, :, :] = _frame(seg(6), mix(lateral_hips, lateral_chest, 2 / 3))
    F[..., 9, :, :] = _frame(seg(9), lateral_chest)
    F[..., 12, :, :] = _frame(seg(12), lateral_chest)
    F[..., 13, :, :] = _frame(seg(13), chest_up)
    F[..., 14, :, :] = _frame(seg(14), chest_up)
    # legs: hinge axis of the knee (+X at rest for both legs)
    for hip, knee, ankle in ((1, 4, 7), (2, 5, 8)):
        h = _smooth_hinge(seg(hip), seg(knee), lateral_hips)
        F[..., hip, :, :] = _frame(seg(hip), h)
        F[..., knee, :, :] = _frame(seg(knee), h)
        F[..., ankle, :, :] = _frame(seg(ankle), h)
    # arms: hinge axis of the elbow (-Y for the left arm, +Y for the right at the T-pose)
    for sh, el, sign in ((16, 18, -1.0), (17, 19, 1.0)):
        h = _smooth_hinge(seg(sh), seg(el), sign * chest_up)
        F[..., sh, :, :] = _frame(seg(sh), h)
        F[..., el, :, :] = _frame(seg(el), h)
    for j, src in RIGID.items():
        F[..., j, :, :] = F[..., src, :, :]
    return F


def positions_to_rotations(P: np.ndarray, rest: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Source joint positions P (T,22,3) and SMPL-X rest joints (22,3) ->
    (global orientation (T,3,3), local body rotations (T,21,3,3))."""
    Fs = joint_frames(P)
    Fr = joint_frames(rest[None])[0]
    G = Fs @ np.swapaxes(Fr, -1, -2)[None]  # world rotation of each joint (T,22,3,3)
    # orthonormalise (numerical safety)
    u, _, vt = np.linalg.svd(G)
    G = u @ vt
    local = np.empty_like(G)
    local[:, 0] = G[:, 0]
    for j in range(1, 22):
        local[:, j] = np.swapaxes(G[:, PARENTS22[j]], -1, -2) @ G[:, j]
    return G[:, 0], local[:, 1:]


def leg_length(P: np.ndarray) -> float:
    """Mean hip-knee-ankle length of both legs over frames: P (...,22,3)."""
    P = P.reshape(-1, 22, 3)
    length = 0.0
    for a, b, c in ((1, 4, 7), (2, 5, 8)):
        length += np.linalg.norm(P[:, b] - P[:, a], axis=-1).mean() + np.linalg.norm(P[:, c] - P[:, b], axis=-1).mean()
    return length / 2
