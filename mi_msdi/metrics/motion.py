"""Motion quality metrics on joint positions (numpy/torch), 20 fps, Y up, metres.

All take J (N,22,3) SMPL-X body joints unless noted; lower is better except pose variation.
"""

from __future__ import annotations

import numpy as np
import torch

FEET = (7, 8, 10, 11)  # ankles and toes


def _np(a):
    return a.detach().cpu().numpy() if torch.is_tensor(a) else np.asarray(a)


def jerk(J, fps: float = 20.0) -> float:
    """Mean norm of the third time derivative of joint positions (m/s³)."""
    J = _np(J)
    if len(J) < 4:
        return 0.0
    d3 = np.diff(J, n=3, axis=0) * fps ** 3
    return float(np.linalg.norm(d3, axis=-1).mean())


def foot_skating(J, fps: float = 20.0, height: float = 0.05, speed: float = 0.2) -> float:
    """Fraction of foot-joint frames in contact (below ``height`` above the floor y = 0) that
    slide faster than ``speed`` m/s horizontally."""
    f = _np(J)[:, FEET]
    v = np.linalg.norm(np.diff(f[..., [0, 2]], axis=0), axis=-1) * fps
    contact = f[1:, :, 1] < height
    n = contact.sum()
    return float(((v > speed) & contact).sum() / n) if n else 0.0


def ground_penetration(J) -> float:
    """Mean depth (m) of foot joints below the floor over frames (0 when none are below)."""
    f = _np(J)[:, FEET, 1]
    return float(np.clip(-f, 0, None).max(1).mean())


def floating(J, threshold: float = 0.1) -> float:
    """Fraction of frames where the lowest foot joint is more than ``threshold`` above the floor."""
    f = _np(J)[:, FEET, 1]
    return float((f.min(1) > threshold).mean())


def joint_limit_violations(J) -> float:
    """Fraction of frames with a knee bent the wrong way (hyperextended by more than 10°): a
    flexed knee's hinge axis (thigh x shin) must point to the body's left, like the hips' lateral
    axis. (Elbows are not judged: their bend direction depends on the shoulder twist.)"""
    J = _np(J)
    lateral = J[:, 1] - J[:, 2]
    bad = np.zeros(len(J), bool)
    for a, b, c in ((1, 4, 7), (2, 5, 8)):
        u, w = J[:, b] - J[:, a], J[:, c] - J[:, b]
        cr = np.cross(u, w)
        s = np.linalg.norm(cr, axis=-1) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(w, axis=-1) + 1e-9)
        bad |= ((cr * lateral).sum(-1) < 0) & (s > np.sin(np.radians(10)))
    return float(bad.mean())


def pose_variation(X) -> float:
    """The paper's Pose Variation: temporal std of the pose vector (body 6D), averaged."""
    X = _np(X)
    return float(X[:, 9:].std(0).mean())


def trajectory_length(X) -> float:
    """Root path length (m) on the floor plane."""
    X = _np(X)
    return float(np.linalg.norm(np.diff(X[:, [0, 2]], axis=0), axis=1).sum())


def summary(J, X) -> dict[str, float]:
    return {"jerk": jerk(J), "foot_skating": foot_skating(J), "penetration": ground_penetration(J),
            "floating": floating(J), "joint_limit_violations": joint_limit_violations(J),
            "pose_variation": pose_variation(X), "trajectory_length": trajectory_length(X)}
