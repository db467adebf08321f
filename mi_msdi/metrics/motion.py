"""Motion quality metrics on joint positions (numpy/torch), 20 fps, Y up, metres.

All take J (N,22,3) SMPL-X body joints unless noted; lower is better except pose variation.
"""

from __future__ import annotations

import numpy as np
import torch

from ..body.rotations import angle_deg

FEET = (7, 8, 10, 11)  # ankles and toes


def _np(a):
    return a.detach().cpu().numpy() if torch.is_tensor(a) else np.asarray(a)


def jerk(J, fps: float = 20.0) -> float:
    """Mean norm of the third time derivative of joint positions (m/s³)."""
    J = _np(J)
    if len(J) < 4:
        return 0.0
    d3 = np.diff(J, n=3, axis=0) * fps**3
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


# -- gait: what a viewer sees of the feet ------------------------------------------------------


def _speeds(J, fps):
    J = _np(J)
    pel = np.linalg.norm(np.diff(J[:, 0, [0, 2]], axis=0), axis=1) * fps
    foot = {j: np.linalg.norm(np.diff(J[:, j, [0, 2]], axis=0), axis=1) * fps for j in (7, 8, 10, 11)}
    return J, pel, foot


def _fore_aft(J):
    """Fore-aft separation of the ankles (left minus right) along the hips' facing, per frame."""
    lat = J[:, 1] - J[:, 2]
    h = np.arctan2(-lat[:, 2], lat[:, 0])
    fwd = np.stack([np.sin(h), np.zeros(len(h)), np.cos(h)], 1)
    return ((J[:, 7] - J[:, 8]) * fwd).sum(1)


def gait(J, fps: float = 20.0, moving_speed: float = 0.3, planted_speed: float = 0.2) -> dict[str, float]:
    """Gait figures, as ``shared/tools/gait.py`` measures them: ``planted`` = share of moving
    frames (pelvis > 0.3 m/s) in which the slower foot (ankle and toe both) moves < 0.2 m/s
    horizontally; ``steps_per_s`` = sign changes of the fore-aft ankle separation per moving
    second; ``median_speed`` of the pelvis while moving; ``frozen_legs`` = 1 when some 2-s span of
    moving frames keeps the ankles' fore-aft spread under 5 cm."""
    J, pel, foot = _speeds(J, fps)
    moving = pel > moving_speed
    slower = np.minimum(np.maximum(foot[7], foot[10]), np.maximum(foot[8], foot[11]))
    fa = _fore_aft(J)[1:]
    sg = np.sign(fa[moving])
    sg = sg[sg != 0]
    secs = moving.sum() / fps
    w = int(2 * fps)
    frozen = any(moving[i : i + w].all() and np.ptp(fa[i : i + w]) < 0.05 for i in range(max(0, len(pel) - w)))
    return {
        "planted": float((slower[moving] < planted_speed).mean()) if moving.any() else float("nan"),
        "steps_per_s": float((np.diff(sg) != 0).sum() / secs) if secs > 1 else float("nan"),
        "median_speed": float(np.median(pel[moving])) if moving.any() else float(np.median(pel)),
        "frozen_legs": float(frozen),
        "moving_frames": int(moving.sum()),
    }


def skating_ratio(
    J, rest_toe_height: float, fps: float = 20.0, height: float = 0.05, step: float = 0.025, window: int = 5
) -> float:
    """The foot-skating ratio as OmniControl/GMD define it: the share of frames in which a foot
    (toe joint 10 or 11) that is on the ground in this and the next frame (height < 5 cm) slides
    more than 2.5 cm horizontally in the frame, and on average over a 5-frame window too (0.5 m/s
    at 20 fps). Heights are measured from where the toe joint sits when the body stands on the
    floor (``rest_toe_height``), as HumanML3D's floor is its lowest joint."""
    from scipy.ndimage import uniform_filter1d

    f = _np(J)[:, [10, 11]]
    hgt = f[..., 1] - rest_toe_height
    disp = np.linalg.norm(np.diff(f[..., [0, 2]], axis=0), axis=-1)  # (N-1,2) m per frame
    avg = uniform_filter1d(disp, size=window, axis=0, mode="constant")
    ground = (hgt[:-1] < height) & (hgt[1:] < height)
    skating = ground & (disp > step) & (avg > step)
    return float(skating.any(1).mean()) if len(disp) else 0.0


def heading_errors(J, heading) -> np.ndarray:
    """|θ_body − θ_plan| (N,) in degrees per frame; θ_body from hips and shoulders (HumanML3D's
    face joints), unsmoothed."""
    from ..body.features import heading_angle

    theta = heading_angle(torch.as_tensor(_np(J), dtype=torch.float64), sigma=0.0).numpy()
    return np.degrees(np.abs((theta - np.asarray(heading) + np.pi) % (2 * np.pi) - np.pi))


def heading_error(J, heading, weight=None) -> float:
    """Median of :func:`heading_errors` over the frames where ``weight`` (N,) > 0 (e.g. where the
    root moves; none: every frame)."""
    err = heading_errors(J, heading)
    sel = np.ones(len(err), bool) if weight is None else np.asarray(weight) > 0
    return float(np.median(err[sel])) if sel.any() else float("nan")


def heading_figures(J, heading) -> dict[str, float]:
    """The heading against the plan over every frame, turns on the spot and the last pose
    included (the median over moving frames alone misses a turn that overshoots or ends off):
    median and 95th percentile over all frames, the last frame's (mean of the last 5), and the
    hips' largest yaw change from one frame to the next (degrees)."""
    err = heading_errors(J, heading)
    return {
        "heading_error_all_deg": float(np.median(err)),
        "heading_error_p95_deg": float(np.percentile(err, 95)),
        "heading_error_end_deg": float(err[-5:].mean()),
        "hip_yaw_step_max_deg": hip_yaw_step_max(J),
    }


def hip_yaw_step_max(J) -> float:
    """The hips' largest yaw change from one frame to the next (degrees) of J (N,22,3)."""
    J = _np(J)
    step = np.degrees(np.abs(np.diff(np.unwrap(np.radians(_yaw(J[:, 2] - J[:, 1]))))))
    return float(step.max()) if len(step) else 0.0


def plan_figures(J, pelvis, heading, fps: float = 20.0, moving: float = 0.3) -> dict[str, float]:
    """Whether what the plan asked for happened, planned against done (issue #38's per-stage
    checks), from joints J (N,22,3) and the plan's pelvis (N,3) and heading (N,) radians:
    cruise speed (90th percentile of the pelvis' floor speed, planned and walked, m/s), the share
    of moving frames whose body faces against its velocity (backwards: planned and done), how often
    the pelvis crosses from one side of the start-to-end line to the other (a zig-zag) and the
    farthest it bows out from that line (a curve, m; nan when the path ends within 0.5 m of its
    start), the net
    turn from the first to the last frame (degrees, + = left; planned and done), the pelvis drop
    from its start height and how long it stays within 3 cm of its lowest (a sit, held: seconds),
    how far it ends above that lowest (a stand-up) and the highest the lower foot gets above the
    floor (a jump)."""
    from ..body.features import heading_angle

    J, pelvis, heading = _np(J), np.asarray(pelvis, float), np.asarray(heading, float)

    def speed(xz):
        return np.linalg.norm(np.gradient(xz, axis=0), axis=1) * fps if len(xz) > 1 else np.zeros(len(xz))

    def backward(v, xz, theta):
        d = np.gradient(xz, axis=0)
        face = np.stack([np.sin(theta), np.cos(theta)], 1)
        sel = v > moving
        return float(((d * face).sum(1)[sel] < 0).mean()) if sel.any() else 0.0

    theta = heading_angle(torch.as_tensor(J, dtype=torch.float64), sigma=0.0).numpy()
    vp, vj = speed(pelvis[:, [0, 2]]), speed(J[:, 0, [0, 2]])
    turn = lambda th: float(np.degrees(np.unwrap(th)[-5:].mean() - np.unwrap(th)[:5].mean()))  # noqa: E731
    lower = np.minimum(J[:, [7, 10], 1].min(1), J[:, [8, 11], 1].min(1))

    def offsets(xz):  # signed distance of each frame from the start-end line (m)
        d = xz[-1] - xz[0]
        return (d[0] * (xz[:, 1] - xz[0, 1]) - d[1] * (xz[:, 0] - xz[0, 0])) / max(float(np.linalg.norm(d)), 1e-9)

    def crossings(xz):  # from one side of the start-end line to the other, more than 15 cm out each time
        off = offsets(xz)
        sides = np.sign(off[np.abs(off) > 0.15])
        return int((sides[1:] != sides[:-1]).sum())

    def bow(xz):  # how far the path bows out from the start-end line (a curve); none for a path that comes back
        return float(np.abs(offsets(xz)).max()) if np.linalg.norm(xz[-1] - xz[0]) >= 0.5 else float("nan")

    return {
        "cruise_speed_planned": float(np.percentile(vp, 90)),
        "cruise_speed_done": float(np.percentile(vj, 90)),
        "backward_share_planned": backward(vp, pelvis[:, [0, 2]], heading),
        "backward_share_done": backward(vj, J[:, 0, [0, 2]], theta),
        "turn_planned_deg": turn(heading),
        "turn_done_deg": turn(theta),
        "side_changes_planned": crossings(pelvis[:, [0, 2]]),
        "side_changes_done": crossings(J[:, 0, [0, 2]]),
        "bow_planned": bow(pelvis[:, [0, 2]]),
        "bow_done": bow(J[:, 0, [0, 2]]),
        "pelvis_drop": float(J[:5, 0, 1].mean() - J[:, 0, 1].min()),
        "pelvis_low_s": float((J[:, 0, 1] < J[:, 0, 1].min() + 0.03).sum() / fps),
        "pelvis_rise_end": float(J[-5:, 0, 1].mean() - J[:, 0, 1].min()),
        "lower_foot_up_max": float(lower.max() - J[:, [7, 8, 10, 11], 1].min()),
    }


def summary(J, X) -> dict[str, float]:
    return {
        "jerk": jerk(J),
        "foot_skating": foot_skating(J),
        "penetration": ground_penetration(J),
        "floating": floating(J),
        "joint_limit_violations": joint_limit_violations(J),
        "pose_variation": pose_variation(X),
        "trajectory_length": trajectory_length(X),
    }


def _yaw(v: np.ndarray) -> np.ndarray:
    return np.degrees(np.arctan2(v[..., 0], v[..., 2]))


def pose_figures(J, fps: float = 20.0, moving: float = 0.3) -> dict:
    """Arm and torso figures of a motion J (N,22,3), as a viewer judges a walk: over the frames
    whose pelvis moves faster than ``moving`` m/s (all frames if none), the median elbow flexion
    (0 = straight arm) and the 95th percentile of the upper arm's angle from straight down, both
    arms; over all frames the 95th percentile of the shoulder-hip yaw twist, and the hips' largest
    yaw change from one frame to the next (degrees)."""
    J = _np(J).astype(np.float64)
    v = np.linalg.norm(np.diff(J[:, 0, [0, 2]], axis=0), axis=1) * fps
    mv = np.r_[v, v[-1:]] > moving if len(J) > 1 else np.ones(len(J), bool)
    mv = mv if mv.any() else np.ones(len(J), bool)
    flex = np.concatenate(
        [angle_deg(J[mv, e] - J[mv, s], J[mv, w] - J[mv, e]) for s, e, w in ((16, 18, 20), (17, 19, 21))]
    )
    arm = np.concatenate([angle_deg(J[mv, e] - J[mv, s], np.array([0.0, -1.0, 0.0])) for s, e in ((16, 18), (17, 19))])
    hips, shoulders = J[:, 2] - J[:, 1], J[:, 17] - J[:, 16]
    twist = np.abs((_yaw(shoulders) - _yaw(hips) + 180) % 360 - 180)
    return {
        "elbow_flexion_median": float(np.median(flex)),
        "upper_arm_p95": float(np.percentile(arm, 95)),
        "twist_p95": float(np.percentile(twist, 95)),
        "hip_yaw_step_max": hip_yaw_step_max(J),
    }


def frechet_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Fréchet distance between Gaussians fitted to the rows of ``a`` (n,D) and ``b`` (m,D):
    |μa − μb|² + tr(Σa + Σb − 2 (Σa Σb)^½), as FID (Heusel et al. 2017) computes it."""
    import warnings

    from scipy import linalg

    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    mu, nu = a.mean(0), b.mean(0)
    sa, sb = np.cov(a, rowvar=False), np.cov(b, rowvar=False)
    # fewer rows than channels: a singular product, whose root is still the one FID takes
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", linalg.LinAlgWarning)
        root, _ = linalg.sqrtm(sa @ sb, disp=False)
    root = root.real
    return float(((mu - nu) ** 2).sum() + np.trace(sa + sb - 2 * root))
