"""HumanML3D's own features, as its ``process_file`` computes them, quirks included.

Official HumanML3D models (MDM, and anything trained on ``new_joint_vecs``) were trained on the
features of EricGuo5513/HumanML3D's ``motion_representation.ipynb`` ``process_file``; to feed
them, joints must go through the same steps. Written from that code (MIT) and
``common/skeleton.py``; our own implementation, differentiable in torch:

1. **Uniform skeleton** (``uniform_skeleton``): the bones' directions kept, their lengths set to
   the reference subject's (:data:`~mi_msdi.body.features.HML_BONE_LENGTHS`), the root path
   scaled by the ratio of leg lengths (knee and ankle bones) of the first frame.
2. **Floor**: the lowest joint of the whole clip at y = 0. **Origin**: the first frame's root
   above (0, 0).
3. **Facing +Z at the first frame**, with ``process_file``'s own across vector
   ``(r_hip − l_hip) + (r_shoulder − l_shoulder)`` (joints 2 − 1 and 17 − 16), unsmoothed.
4. **The root rotation of every frame** from ``Skeleton.inverse_kinematics_np(...,
   smooth_forward=True)``, with two quirks of that function:

   - *the hip term is flipped*: it unpacks ``face_joint_indx = [2, 1, 17, 16]`` as
     ``l_hip, r_hip, sdr_r, sdr_l`` (its comment expects r_hip, l_hip first), so its across
     vector is ``(J1 − J2) + (J17 − J16)``: the shoulders' direction minus the hips' (the two
     nearly cancel; the heading follows the shoulders, which are wider than the hips);
   - *the first frame's root rotation is the identity* (``root_quat[0] = [1, 0, 0, 0]``), not
     that heading: frame 0's channels are in the world frame of step 3.

   forward = up × across, Gaussian-smoothed over time (σ = 20 frames, ``mode='nearest'``), then
   normalised.
5. **Channels** (rows 0..N−2; the last frame has no velocity, so a clip of N frames gives N−1
   rows): root angular velocity ``arcsin(y of r[t+1]·r[t]⁻¹)`` with quaternions of non-negative
   w (a half angle; where the heading crosses ±180° its sign flips against the wrapped
   difference, as in the dataset), root velocity (x, z) in the frame of t+1, root height, joints
   relative to the root's floor point in the frame of t, the IK rotations of joints 1..21 (6D =
   the first two *columns*; a chain's first bone relative to the root rotation), joint velocities
   in the frame of t, foot contacts (squared displacement < 0.002 on joints 7, 10 / 8, 11).

On the dataset's own sample (``new_joints_012314`` → ``new_joint_vecs_012314``, tests/fixtures)
this reproduces the shipped features to 3e-4 (root), 7e-3 (RIC), 1.3e-2 (rotations) and 4e-4
(velocities): the precision of HumanML3D's own code on those joints (its ``new_joints`` are
``recover_from_ric`` of float32 features; running ``process_file`` on them gives the same gaps).
"""

from __future__ import annotations

import torch

from . import features as F
from .rotations import rotation_about_y


def ik_heading(J: torch.Tensor, sigma: float = F.SMOOTH_SIGMA, first_identity: bool = True) -> torch.Tensor:
    """The root heading θ (...,N) that ``Skeleton.inverse_kinematics_np(smooth_forward=True)``
    uses, of joints J (...,N,22,3): the flipped-hip across vector (module docstring, step 4),
    smoothed; ``θ[..., 0] = 0`` (its first frame's root rotation is the identity) unless
    ``first_identity`` is off. 0 faces +Z."""
    across = (J[..., 1, :] - J[..., 2, :]) + (J[..., 17, :] - J[..., 16, :])
    across = across / across.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    forward = torch.stack([across[..., 2], torch.zeros_like(across[..., 0]), -across[..., 0]], -1)
    forward = F.gaussian_smooth(forward, sigma, dim=-2) if sigma > 0 else forward
    theta = torch.atan2(forward[..., 0], forward[..., 2])
    if not first_identity:
        return theta
    return torch.cat([torch.zeros_like(theta[..., :1]), theta[..., 1:]], -1)


def canonical_joints(J: torch.Tensor) -> torch.Tensor:
    """Steps 1-3 of ``process_file``: joints (...,N,22,3) of any skeleton on HumanML3D's, on the
    floor, the first frame's root above the origin and facing +Z."""
    U = F.uniform_skeleton(J, torch.tensor(F.HML_BONE_LENGTHS, dtype=J.dtype))
    floor = U[..., 1].amin((-1, -2), keepdim=True)  # (...,1,1)
    root0 = U[..., :1, :1, :]  # (...,1,1,3)
    shift = torch.cat([root0[..., :1], floor[..., None], root0[..., 2:]], -1)
    U = U - shift
    theta0 = F.heading_angle(U[..., :1, :, :], sigma=0)  # (...,1): process_file's own across
    return (rotation_about_y(-theta0)[..., None, :, :] @ U[..., None])[..., 0]


def process_file(J: torch.Tensor) -> torch.Tensor:
    """HumanML3D's ``process_file``: joints (...,N,22,3) → features (...,N−1,263), exactly its
    steps and quirks (module docstring). Differentiable."""
    if J.shape[-2:] != (F.JOINTS, 3) or J.shape[-3] < 2:
        raise F.FeatureError(f"expected joints (...,N,22,3) with N >= 2, got {tuple(J.shape)}")
    P = canonical_joints(J)
    theta = ik_heading(P)
    R_inv = rotation_about_y(-theta)  # the IK root rotation: world -> the frame of t
    root = P[..., 0, :]
    # arcsin of the y component of r[t+1] r[t]^-1, r[t] = (cos(θ/2), 0, -sin(θ/2), 0) with w >= 0
    r_vel = torch.asin(torch.sin(0.5 * (theta[..., :-1] - theta[..., 1:])).clamp(-1, 1))[..., None]
    dp = root[..., 1:, :] - root[..., :-1, :]
    l_vel = (R_inv[..., 1:, :, :] @ dp[..., None])[..., 0][..., [0, 2]]
    height = root[..., :-1, 1:2]
    lead = P.shape[:-3]
    n = P.shape[-3] - 1
    ric = F.heading_frame_positions(P[..., 1:, :], root, R_inv)[..., :-1, :, :].reshape(*lead, n, -1)
    rot = F.hml_rotations_6d(P, theta)[..., :-1, :, :].reshape(*lead, n, -1)
    lvel = F.heading_frame_velocities(P, R_inv).reshape(*lead, n, -1)
    contacts = F.foot_contacts(P)
    return torch.cat([r_vel, l_vel, height, ric, rot, lvel, contacts], -1)


def humanml3d_features(J: torch.Tensor) -> torch.Tensor:
    """:func:`process_file` with one row per frame (...,N,263): the last row repeats the one
    before, so that a motion and its features keep one length (what samplers and MSDS need)."""
    f = process_file(J)
    return torch.cat([f, f[..., -1:, :]], -2)


def read_new_joint_vecs(path: str) -> torch.Tensor:
    """A HumanML3D ``new_joint_vecs`` file (N,263) as float64, checked; errors name the file."""
    import numpy as np

    try:
        a = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise F.FeatureError(f"{path}: not a readable .npy file ({str(e).splitlines()[0][:200]})") from None
    if (
        a.ndim != 2
        or a.shape[1] != F.DIM
        or len(a) < 2
        or not np.issubdtype(a.dtype, np.floating)
        or not np.isfinite(a).all()
    ):
        raise F.FeatureError(
            f"{path}: shape {a.shape} {a.dtype}; expected HumanML3D new_joint_vecs, (N, {F.DIM}) "
            f"finite floats with N >= 2"
        )
    return torch.from_numpy(a.astype(np.float64))


def skeleton_scale(body) -> float:
    """HumanML3D's reference skeleton over ``body``'s, by leg length (knee and ankle bones, as
    ``uniform_skeleton`` scales the root): body metres × scale = HumanML3D metres."""
    src = F.bone_lengths(body.rest_joints()[: F.JOINTS].double())
    tgt = F.HML_BONE_LENGTHS
    return float((tgt[5] + tgt[8]) / (src[5] + src[8]))


def motion_to_humanml3d(X: torch.Tensor, body) -> tuple[torch.Tensor, torch.Tensor]:
    """A motion X (N,135) on ``body`` as HumanML3D stores a clip: ``new_joint_vecs`` (N−1,263)
    (:func:`process_file` of its 22 joints) and ``new_joints`` (N−1,22,3), which HumanML3D's
    pipeline writes as ``recover_from_ric`` of those features (float32, as the dataset)."""
    from .motion import joint_positions

    with torch.no_grad():
        J = joint_positions(X.detach().double(), body)[:, : F.JOINTS]
        vecs = process_file(J).float()
        return vecs, F.recover_joints(vecs)


def humanml3d_to_motion(vecs: torch.Tensor, body, fit_iters: int = 0) -> torch.Tensor:
    """HumanML3D features (N,263) → a motion X (N,135) on ``body``: joints recovered as
    ``recover_from_ric`` does, scaled from HumanML3D's skeleton to the body's, rotations by swing
    IK (:func:`~mi_msdi.body.features.joints_to_motion`; ``fit_iters`` > 0 refines them)."""
    F.check_features(vecs)
    J = F.recover_joints(vecs.detach().double()) / skeleton_scale(body)
    return F.joints_to_motion(J, body, None, fit_iters)
