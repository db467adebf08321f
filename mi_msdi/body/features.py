"""Motion features in the HumanML3D layout (263 per frame at 20 fps), differentiable in torch.

Written from the definitions of HumanML3D's ``motion_representation`` (``process_file``,
``recover_root_rot_pos``, ``recover_from_ric``), ``common/skeleton.py`` and ``paramUtil.py``
(EricGuo5513/HumanML3D, MIT); our own code. Joints are the 22 SMPL(-X) body joints in SMPL
order, Y up, floor at y = 0, 20 fps.

Per frame t (B batch, N frames, shapes in comments):

========  ======  ==========================================================================
slice     size    meaning
========  ======  ==========================================================================
0         1       root angular velocity about +Y, HumanML3D's sign and half-angle convention:
                  ``-wrap(θ[t+1] - θ[t]) / 2`` with θ the heading (0 faces +Z, + turns to +X);
                  HumanML3D's arcsin of an unsigned quaternion flips sign where θ crosses
                  180°, the wrapped difference does not
1:3       2       root linear velocity (x, z) per frame, in the heading frame of t+1
3         1       root (pelvis) height above the floor
4:67      21×3    joints 1..21 relative to the root's floor point, in the heading frame of t
                  (heights absolute)
67:193    21×6    local rotations of joints 1..21 (our X's 6D: first two *rows*)
193:259   22×3    joint velocities per frame (t -> t+1) in the heading frame of t
259:263   4       foot contacts (left ankle 7, left toe 10, right ankle 8, right toe 11):
                  squared displacement per frame < 0.002 m² (HumanML3D's threshold)
========  ======  ==========================================================================

The heading comes from the face joints as in HumanML3D: across = (r_hip − l_hip) + (r_shoulder
− l_shoulder), forward = up × across, Gaussian-smoothed over time (σ = 20 frames, 'nearest'
edges). HumanML3D drops the last frame (features have N−1 rows); here features have N rows and
the last row repeats the velocities and contacts of the one before (rows 0..N−2 equal HumanML3D's
definition), so that a motion and its features have one length. Recovery (:func:`recover_joints`)
integrates the root from its velocities starting at the origin facing +Z, like
``recover_from_ric``; the last row's velocities are unused by it.

This is the shipped prior's own variant of the layout (``hml263``): the heading uses the across
vector as HumanML3D's comments intend, and the rotation channels carry the body's local joint
rotations (what our body model consumes). HumanML3D's own features, with its IK rotations and
the quirks of its code, are :func:`mi_msdi.body.humanml3d.process_file` (official models need them). :func:`uniform_skeleton` is HumanML3D's
bone-length normalisation (same bone directions, target lengths, root scaled by the leg ratio).
"""

from __future__ import annotations

import math

import torch

from .rotations import matrix_to_6d, rotation_6d_to_matrix, rotation_about_y, rotation_between
from ..errors import UserError

JOINTS = 22
DIM = 4 + (JOINTS - 1) * 3 + (JOINTS - 1) * 6 + JOINTS * 3 + 4  # 263
FACE_JOINTS = (2, 1, 17, 16)  # r_hip, l_hip, r_shoulder, l_shoulder
FOOT_JOINTS = (7, 10, 8, 11)  # left ankle, left toe, right ankle, right toe
CONTACT_THRESHOLD = 0.002  # m² of displacement per frame (HumanML3D's feet_thre at 20 fps)
SMOOTH_SIGMA = 20.0  # frames (HumanML3D's smooth_forward)
PARENTS22 = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)

# HumanML3D's reference skeleton (paramUtil.t2m_raw_offsets / t2m_kinematic_chain): the rest
# direction of the bone ending at each joint, and the chains its IK walks
RAW_OFFSETS = (
    (0, 0, 0),
    (1, 0, 0),
    (-1, 0, 0),
    (0, 1, 0),
    (0, -1, 0),
    (0, -1, 0),
    (0, 1, 0),
    (0, -1, 0),
    (0, -1, 0),
    (0, 1, 0),
    (0, 0, 1),
    (0, 0, 1),
    (0, 1, 0),
    (1, 0, 0),
    (-1, 0, 0),
    (0, 0, 1),
    (0, -1, 0),
    (0, -1, 0),
    (0, -1, 0),
    (0, -1, 0),
    (0, -1, 0),
    (0, -1, 0),
)
KINEMATIC_CHAIN = ((0, 2, 5, 8, 11), (0, 1, 4, 7, 10), (0, 3, 6, 9, 12, 15), (9, 14, 17, 19, 21), (9, 13, 16, 18, 20))
# Bone lengths (m) of HumanML3D's target subject 000021, the skeleton every HumanML3D motion is
# rebuilt on ("uniform skeleton"); measured on the dataset's own sample 012314 (new_joints), where
# they are constant to 1e-6 over all frames.
HML_BONE_LENGTHS = (
    0.0,
    0.103074,
    0.109883,
    0.131568,
    0.393623,
    0.390188,
    0.143190,
    0.432433,
    0.425643,
    0.057365,
    0.143382,
    0.149419,
    0.219360,
    0.137487,
    0.143383,
    0.103039,
    0.131614,
    0.122984,
    0.256840,
    0.263092,
    0.266012,
    0.269876,
)

# named slices of the 263 features
ROOT_ROT_VEL = slice(0, 1)
ROOT_LIN_VEL = slice(1, 3)
ROOT_HEIGHT = slice(3, 4)
RIC = slice(4, 67)
ROT = slice(67, 193)
LOCAL_VEL = slice(193, 259)
CONTACTS = slice(259, 263)
ROOT = slice(0, 4)


class FeatureError(UserError):
    """Features or a checkpoint do not have the layout this module defines."""


def length_scale(s: float) -> torch.Tensor:
    """(263,) factors that make the features of a motion those of the same motion ``s`` times the
    size: root velocity, root height, joint positions and velocities times s; angles and contacts
    unchanged."""
    k = torch.ones(DIM)
    for sl in (ROOT_LIN_VEL, ROOT_HEIGHT, RIC, LOCAL_VEL):
        k[sl] = s
    return k


def check_features(f: torch.Tensor, where: str = "features") -> None:
    if f.shape[-1] != DIM:
        raise FeatureError(
            f"{where}: expected the HumanML3D layout with {DIM} features per frame, got "
            f"{f.shape[-1]} (shape {tuple(f.shape)})"
        )


def gaussian_smooth(x: torch.Tensor, sigma: float, dim: int = -2, truncate: float = 4.0) -> torch.Tensor:
    """Gaussian filter along ``dim`` with 'nearest' edges (scipy's gaussian_filter1d defaults)."""
    if sigma <= 0:
        return x
    r = int(truncate * sigma + 0.5)
    k = torch.arange(-r, r + 1, dtype=x.dtype, device=x.device)
    w = torch.exp(-0.5 * (k / sigma) ** 2)
    w = w / w.sum()
    x = x.movedim(dim, -1)
    lead, n = x.shape[:-1], x.shape[-1]
    flat = x.reshape(-1, 1, n)
    padded = torch.cat([flat[..., :1].expand(-1, -1, r), flat, flat[..., -1:].expand(-1, -1, r)], -1)
    out = torch.nn.functional.conv1d(padded, w.flip(0)[None, None]).reshape(*lead, n)
    return out.movedim(-1, dim)


def heading_angle(J: torch.Tensor, sigma: float = SMOOTH_SIGMA) -> torch.Tensor:
    """Heading θ (...,N) of joints J (...,N,22,3): 0 faces +Z, positive turns toward +X."""
    r_hip, l_hip, r_sdr, l_sdr = FACE_JOINTS
    across = (J[..., r_hip, :] - J[..., l_hip, :]) + (J[..., r_sdr, :] - J[..., l_sdr, :])
    if sigma <= 0:  # unsmoothed (losses, metrics): forward = up x across = (a_z, 0, -a_x)
        return torch.atan2(across[..., 2], -across[..., 0])
    across = across / across.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    forward = torch.stack([across[..., 2], torch.zeros_like(across[..., 0]), -across[..., 0]], -1)  # up x across
    forward = gaussian_smooth(forward, sigma, dim=-2)  # smoothed before normalising, as HumanML3D does
    return torch.atan2(forward[..., 0], forward[..., 2])


def root_heading(facing: torch.Tensor, sigma: float = SMOOTH_SIGMA) -> torch.Tensor:
    """The heading of the features' root frame (...,N) for a body whose facing is ``facing`` (...,N)
    radians: the facing's forward vector smoothed over frames as :func:`heading_angle` (and
    HumanML3D's ``smooth_forward``) smooths it, continuous with ``facing`` (no wrap). A plan gives
    the body's facing; imposed unsmoothed on the root channels, a 1.5-s turn reads to the prior as a
    far faster body turn than any capture holds (σ = 20 frames spreads a capture's turn over ±2 s),
    and the body swivels to catch up."""
    facing = torch.as_tensor(facing)
    forward = torch.stack([torch.sin(facing), torch.cos(facing)], -1)
    forward = gaussian_smooth(forward, sigma, dim=-2)
    return facing + _wrap(torch.atan2(forward[..., 0], forward[..., 1]) - facing)


def _wrap(a: torch.Tensor) -> torch.Tensor:
    return torch.remainder(a + math.pi, 2 * math.pi) - math.pi


def foot_contacts(J: torch.Tensor, threshold: float = CONTACT_THRESHOLD) -> torch.Tensor:
    """(...,N,22,3) -> (...,N-1,4) HumanML3D contact labels (1 = foot joint in contact)."""
    d = J[..., 1:, FOOT_JOINTS, :] - J[..., :-1, FOOT_JOINTS, :]
    return ((d**2).sum(-1) < threshold).to(J.dtype)


def _extend(v: torch.Tensor) -> torch.Tensor:
    """(...,N-1,C) per-step values -> (...,N,C): the last row repeats the one before (zeros if N = 1)."""
    if v.shape[-2] == 0:
        return torch.zeros(*v.shape[:-2], 1, v.shape[-1], dtype=v.dtype, device=v.device)
    return torch.cat([v, v[..., -1:, :]], -2)


def heading_frame_positions(P: torch.Tensor, root: torch.Tensor, R_inv: torch.Tensor) -> torch.Tensor:
    """Points P (...,N,K,3) relative to the root's floor point (root (...,N,3); heights stay
    absolute), in the heading frame (R_inv (...,N,3,3) world -> heading): the RIC channels."""
    floor_pt = torch.stack([root[..., 0], torch.zeros_like(root[..., 0]), root[..., 2]], -1)
    return (R_inv[..., None, :, :] @ (P - floor_pt[..., None, :])[..., None])[..., 0]


def heading_frame_velocities(P: torch.Tensor, R_inv: torch.Tensor) -> torch.Tensor:
    """Per-frame displacements (...,N-1,K,3) of points P (...,N,K,3) from t to t+1, in the
    heading frame of t: the joint-velocity channels (before the last row is repeated)."""
    return (R_inv[..., :-1, None, :, :] @ (P[..., 1:, :, :] - P[..., :-1, :, :])[..., None])[..., 0]


def joints_to_features(J: torch.Tensor, rot6d: torch.Tensor, sigma: float = SMOOTH_SIGMA) -> torch.Tensor:
    """Joints (...,N,22,3) and body-joint local rotations in 6D (...,N,21,6) -> features (...,N,263)."""
    if J.shape[-2:] != (JOINTS, 3) or rot6d.shape[-2:] != (JOINTS - 1, 6):
        raise FeatureError(
            f"expected joints (...,N,22,3) and rotations (...,N,21,6), got {tuple(J.shape)} and {tuple(rot6d.shape)}"
        )
    theta = heading_angle(J, sigma)  # (...,N)
    R_inv = rotation_about_y(-theta)  # world -> heading frame, (...,N,3,3)
    root = J[..., 0, :]
    # root: angular velocity, linear velocity in the frame of t+1, height
    dtheta = _wrap(theta[..., 1:] - theta[..., :-1])
    r_vel = (-0.5 * dtheta)[..., None]
    dp = root[..., 1:, :] - root[..., :-1, :]
    l_vel = (R_inv[..., 1:, :, :] @ dp[..., None])[..., 0][..., [0, 2]]
    height = root[..., 1:2]
    ric = heading_frame_positions(J[..., 1:, :], root, R_inv)
    lvel = heading_frame_velocities(J, R_inv)
    contacts = foot_contacts(J)
    lead = J.shape[:-2]
    return torch.cat(
        [
            _extend(r_vel),
            _extend(l_vel),
            height,
            ric.reshape(*lead, -1),
            rot6d.reshape(*lead, -1),
            _extend(lvel.reshape(*lvel.shape[:-2], -1)),
            _extend(contacts),
        ],
        -1,
    )


def recover_root(f: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Features (...,N,263) -> heading θ (...,N) and root position (...,N,3), integrated from the
    origin facing +Z (HumanML3D's ``recover_root_rot_pos``)."""
    check_features(f)
    theta = torch.cat([torch.zeros_like(f[..., :1, 0]), -2 * torch.cumsum(f[..., :-1, 0], -1)], -1)
    v = f[..., :-1, 1:3]
    step = torch.stack([v[..., 0], torch.zeros_like(v[..., 0]), v[..., 1]], -1)
    step = (rotation_about_y(theta[..., 1:]) @ step[..., None])[..., 0]
    xz = torch.cat([torch.zeros_like(step[..., :1, :]), torch.cumsum(step, -2)], -2)
    root = torch.stack([xz[..., 0], f[..., 3], xz[..., 2]], -1)
    return theta, root


def recover_joints(f: torch.Tensor) -> torch.Tensor:
    """Features (...,N,263) -> joints (...,N,22,3) (HumanML3D's ``recover_from_ric``)."""
    theta, root = recover_root(f)
    ric = f[..., RIC].reshape(*f.shape[:-1], JOINTS - 1, 3)
    world = (rotation_about_y(theta)[..., None, :, :] @ ric[..., None])[..., 0]
    world = world + torch.stack([root[..., 0], torch.zeros_like(root[..., 0]), root[..., 2]], -1)[..., None, :]
    return torch.cat([root[..., None, :], world], -2)


def hml_rotations_6d(J: torch.Tensor, theta: torch.Tensor | None = None, sigma: float = SMOOTH_SIGMA) -> torch.Tensor:
    """HumanML3D's own rotation channels of joints J (...,N,22,3) -> (...,N,21,6), as
    ``Skeleton.inverse_kinematics_np(smooth_forward=True)`` and ``quaternion_to_cont6d`` compute
    them: each bone's global rotation is the smallest one taking its :data:`RAW_OFFSETS` direction
    to its direction in J; the channel of the joint a bone ends at is that rotation relative to the
    previous bone of its :data:`KINEMATIC_CHAIN` (a chain's first bone relative to the root's
    heading rotation, from ``theta`` (...,N) or :func:`heading_angle`); 6D = the first two
    *columns* of the matrix. With ``theta`` from :func:`mi_msdi.body.humanml3d.ik_heading` (the
    flipped hip term, the identity first frame) these are the channels official MDM checkpoints
    read (:func:`mi_msdi.body.humanml3d.process_file`); our own prior's are the body's local
    rotations (:func:`motion_to_features`)."""
    theta = heading_angle(J, sigma) if theta is None else theta
    raw = torch.tensor(RAW_OFFSETS, dtype=J.dtype, device=J.device)
    local: list[torch.Tensor | None] = [None] * JOINTS
    for chain in KINEMATIC_CHAIN:
        R = rotation_about_y(-theta)  # the root's rotation: heading -> +Z
        for a, b in zip(chain[:-1], chain[1:]):
            bone = J[..., b, :] - J[..., a, :]
            G = rotation_between(raw[b].expand_as(bone), bone)
            local[b] = R.transpose(-1, -2) @ G
            R = G
    M = torch.stack(local[1:], -3)  # (...,N,21,3,3)
    return torch.cat([M[..., 0], M[..., 1]], -1)


# -------------------------------------------------------------------------------------------------
# through the body: X <-> features
# -------------------------------------------------------------------------------------------------


def motion_to_features(X: torch.Tensor, body, sigma: float = SMOOTH_SIGMA) -> torch.Tensor:
    """Motion X (N,135) or (B,N,135) -> features (...,N,263), differentiable (body FK)."""
    from .motion import body_inputs

    lead = X.shape[:-1]
    flat = X.reshape(-1, X.shape[-1])
    J = body.joints(*body_inputs(flat))[:, :JOINTS].reshape(*lead, JOINTS, 3)
    rot6d = flat[:, 9:].reshape(*lead, JOINTS - 1, 6)
    rot6d = matrix_to_6d(rotation_6d_to_matrix(rot6d))  # canonical 6D (Gram-Schmidt), like the data
    return joints_to_features(J, rot6d, sigma)


def _kabsch(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Rotations R (...,3,3) minimising Σ|R a_k − b_k|² for point sets a, b (...,K,3)."""
    H = a.transpose(-1, -2) @ b
    U, _, Vt = torch.linalg.svd(H)
    d = torch.sign(torch.det(Vt.transpose(-1, -2) @ U.transpose(-1, -2)))
    D = torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], -1))
    return Vt.transpose(-1, -2) @ D @ U.transpose(-1, -2)


def features_to_motion(
    f: torch.Tensor, body, fit_iters: int = 0, heading: float = 0.0, origin=(0.0, 0.0)
) -> torch.Tensor:
    """Features (N,263) -> motion X (N,135) on ``body``: joints recovered from the features, body
    rotations from the 6D channels (:func:`joints_to_motion`), placed at ``origin`` (x, z) facing
    ``heading``. ``fit_iters`` > 0 then fits the rotations to the recovered joints, so that where
    the rotation channels and the positions disagree (sampled features) the positions win; the
    root translation stays what the root channels integrate to (the quantity a plan controls)."""
    check_features(f)
    rot6d = f[:, ROT].detach().double().reshape(len(f), JOINTS - 1, 6)
    return joints_to_motion(recover_joints(f.detach().double()), body, rot6d, fit_iters, heading, origin)


def _swing_ik(J: torch.Tensor, rest: torch.Tensor, R0: torch.Tensor) -> torch.Tensor:
    """Local rotations (N,21,3,3) of the body joints 1..21 that point the body's rest bones
    (rest (22,3)) along the bones of J (N,22,3) with no twist, given the pelvis' global rotation
    R0 (N,3,3): a joint with one child turns the least that aligns that bone, one with several
    (spine3) is fitted to all of them (Kabsch), end joints keep the rest pose."""
    children = [[k for k in range(JOINTS) if PARENTS22[k] == j] for j in range(JOINTS)]
    G = [R0] + [None] * (JOINTS - 1)
    local = []
    eye = torch.eye(3, dtype=J.dtype).expand(len(J), 3, 3)
    for j in range(1, JOINTS):  # parents come before their children in this order
        Gp, kids = G[PARENTS22[j]], children[j]
        if not kids:
            R = eye
        elif len(kids) == 1:
            target = (Gp.transpose(-1, -2) @ (J[:, kids[0]] - J[:, j])[..., None])[..., 0]
            R = rotation_between((rest[kids[0]] - rest[j]).expand_as(target), target)
        else:
            R = _kabsch((rest[kids] - rest[j]).expand(len(J), -1, -1), (J[:, kids] - J[:, j : j + 1]) @ Gp)
        local.append(R)
        G[j] = Gp @ R
    return torch.stack(local, 1)


def joints_to_motion(
    J: torch.Tensor,
    body,
    rot6d: torch.Tensor | None = None,
    fit_iters: int = 0,
    heading: float = 0.0,
    origin=(0.0, 0.0),
) -> torch.Tensor:
    """Joints (N,22,3) -> motion X (N,135) on ``body``, placed at ``origin`` (x, z) facing
    ``heading``: global orientation fitted to the pelvis' children (Kabsch), translation from the
    pelvis, body rotations from ``rot6d`` (N,21,6, the body's local rotations) or, without them,
    swing IK onto the body's rest skeleton (:func:`_swing_ik`; for joints of another skeleton,
    e.g. HumanML3D's). ``fit_iters`` > 0 then fits the rotations to the joints (Adam)."""
    from .motion import canonical_6d, join_X, joint_positions

    with torch.no_grad():
        J = J.detach().double()
        c, s = math.cos(heading), math.sin(heading)
        Ry = torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=J.dtype)
        J = J @ Ry.T + torch.tensor([origin[0], 0.0, origin[1]], dtype=J.dtype)
        rest = body.rest_joints()[:JOINTS].double()
        kids = [1, 2, 3]
        R0 = _kabsch((rest[kids] - rest[0]).expand(len(J), -1, -1), J[:, kids] - J[:, :1])
        transl = J[:, 0] - rest[0]
        if rot6d is None:
            rot6d = matrix_to_6d(_swing_ik(J, rest, R0))
        else:
            rot6d = matrix_to_6d(rotation_6d_to_matrix(rot6d.detach().double()))
        X = join_X(transl, matrix_to_6d(R0), rot6d).float()
    if fit_iters <= 0:
        return X
    target = J.float()
    root = X[:, :3].clone()
    rot = X[:, 3:].clone().requires_grad_(True)
    opt = torch.optim.Adam([rot], lr=0.01)
    for _ in range(fit_iters):
        opt.zero_grad()
        loss = ((joint_positions(torch.cat([root, rot], 1), body) - target) ** 2).sum(-1).mean()
        loss.backward()
        opt.step()
    return canonical_6d(torch.cat([root, rot.detach()], 1))


def bone_lengths(J: torch.Tensor) -> torch.Tensor:
    """(...,22,3) -> (...,22) length of the bone from each joint's parent (0 for the root)."""
    par = [max(p, 0) for p in PARENTS22]
    L = (J - J[..., par, :]).norm(dim=-1)
    return L * (torch.arange(JOINTS) > 0).to(L.dtype)


def uniform_skeleton(J: torch.Tensor, target_lengths: torch.Tensor) -> torch.Tensor:
    """HumanML3D's skeleton normalisation: joints (...,N,22,3) rebuilt with the same bone directions
    and ``target_lengths`` (22,) (e.g. :func:`bone_lengths` of HumanML3D's reference subject),
    the root trajectory scaled by the ratio of leg lengths (knee + ankle bones, joints 5 and 8)."""
    src = bone_lengths(J[..., :1, :, :].reshape(-1, JOINTS, 3)[0])
    tgt = torch.as_tensor(target_lengths, dtype=J.dtype)
    scale = (tgt[5] + tgt[8]) / (src[5] + src[8]).clamp_min(1e-9)
    out = [J[..., 0, :] * scale]
    for j in range(1, JOINTS):
        p = PARENTS22[j]
        d = J[..., j, :] - J[..., p, :]
        out.append(out[p] + d / d.norm(dim=-1, keepdim=True).clamp_min(1e-9) * tgt[j])
    return torch.stack(out, -2)
