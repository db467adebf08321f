"""Final foot-lock pass: pin each foot where it is in contact, with two-bone leg IK.

For every contact segment of a foot (consecutive frames labelled in contact), the ankle's target is
its mean position over the segment (the foot stays where it was put down) and, with ``ground``, at
the height that puts the sole on the surface under it (the floor, or the top of a box the plan
stands on) when that is within ``max_lift`` of where the foot is; the target is blended
in and out over ``blend`` frames at the segment's ends so that lift-off and landing do not pop.
Each leg is then solved analytically: hip fixed, thigh and shin lengths kept, the knee in the
leg's original bending plane (its original knee as the pole), the foot's world orientation kept
(with ``ground``: put flat, sole and toes level with no pitch or roll, so that neither the toes
nor an edge of the sole dig into the surface, and turned to the segment's mean heading, so the
toes do not swivel about the pinned ankle).
Pure torch on X (N,135); the first 22 joints' world rotations are composed from X directly.
"""

from __future__ import annotations

from typing import Callable

import torch

from ..body.features import PARENTS22
from ..body.rotations import rotation_about_y
from ..body.motion import body_inputs, join_X, joint_positions, split_X
from ..body.rotations import matrix_to_6d, rotation_6d_to_matrix
from ..prior.contact import hold_runs

LEGS = ((1, 4, 7), (2, 5, 8))  # (hip, knee, ankle) left, right


def _unit(v: torch.Tensor) -> torch.Tensor:
    return v / v.norm(dim=-1, keepdim=True).clamp_min(1e-9)


def rotation_between(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Smallest rotations (...,3,3) that turn directions a onto b (...,3) (Rodrigues)."""
    a, b = _unit(a), _unit(b)
    v = torch.linalg.cross(a, b)
    c = (a * b).sum(-1, keepdim=True)[..., None]
    K = torch.zeros(*v.shape[:-1], 3, 3, dtype=v.dtype)
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    K = K - K.transpose(-1, -2)
    eye = torch.eye(3, dtype=v.dtype).expand_as(K)
    return eye + K + K @ K / (1 + c).clamp_min(1e-6)


def world_rotations(X: torch.Tensor) -> torch.Tensor:
    """(N,135) -> world rotations (N,22,3,3) of the 22 body joints."""
    _, o6, p6 = split_X(X)
    local = rotation_6d_to_matrix(p6)
    R = [rotation_6d_to_matrix(o6)]
    for j in range(1, 22):
        R.append(R[PARENTS22[j]] @ local[:, j - 1])
    return torch.stack(R, 1)


Ground = Callable[[torch.Tensor], torch.Tensor]  # (M,2) floor positions (x, z) -> (M,) surface heights


def contact_targets(
    ankle: torch.Tensor,
    contact: torch.Tensor,
    blend: int = 3,
    ground: Ground | None = None,
    lift: float = 0.0,
    max_lift: float = 0.2,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Ankle positions (N,3) and contact labels (N,) bool -> (target (N,3), weight (N,) in [0,1]).
    With ``ground``, a segment's target height is the surface height under its mean position plus
    ``lift`` (the ankle's height above the sole), unless that is more than ``max_lift`` away."""
    n = len(ankle)
    target = ankle.clone()
    weight = torch.zeros(n, dtype=ankle.dtype)
    k = 0
    while k < n:
        if not contact[k]:
            k += 1
            continue
        e = k
        while e < n and contact[e]:
            e += 1
        target[k:e] = ankle[k:e].mean(0)
        if ground is not None:
            y = float(ground(target[k : k + 1, [0, 2]])[0]) + lift
            if abs(y - float(target[k, 1])) <= max_lift:
                target[k:e, 1] = y
        ramp = torch.ones(e - k, dtype=ankle.dtype)
        r = min(blend, (e - k) // 2)
        if r > 0:  # in at landing, out at lift-off; none at the ends of the motion (no landing there)
            up = torch.arange(1, r + 1, dtype=ankle.dtype) / (r + 1)
            if k > 0:
                ramp[:r] = up
            if e < n:
                ramp[-r:] = torch.minimum(ramp[-r:], up.flip(0))
        weight[k:e] = ramp
        k = e
    return target, weight


def solve_leg(H, K, A, T, pole=None):
    """Two-bone IK: hip H, knee K, ankle A (N,3) and ankle targets T (N,3) -> new knee K' (N,3)
    and ankle A' (N,3), with the thigh and shin lengths kept and the knee on the side of ``pole``
    (N,3) (default: its original side, K - H)."""
    l1, l2 = (K - H).norm(dim=-1), (A - K).norm(dim=-1)
    d = (T - H).norm(dim=-1).clamp((l1 - l2).abs() + 1e-4, l1 + l2 - 1e-4)
    u = _unit(T - H)
    cos_a = ((l1**2 + d**2 - l2**2) / (2 * l1 * d)).clamp(-1, 1)
    pole = K - H if pole is None else pole
    w = _unit(pole - (pole * u).sum(-1, keepdim=True) * u)
    return H + l1[:, None] * (cos_a[:, None] * u + (1 - cos_a**2).clamp_min(0).sqrt()[:, None] * w), H + d[:, None] * u


def ankle_lift(body) -> dict[int, float]:
    """Each ankle's height above the sole in the rest pose ({7: left, 8: right}): where an ankle
    is when its foot stands flat on a surface."""
    sole = float(body.rest_vertices()[:, 1].min())
    rest = body.rest_joints()
    return {a: float(rest[a, 1]) - sole for _, _, a in LEGS}


def sole_depth(X: torch.Tensor, body, ankle: int, ground: Ground) -> torch.Tensor:
    """(N,) how far (m, >= 0) the lowest vertex of the foot at joint ``ankle`` (the vertices skinned
    mostly to it or its toes) is below the surface under it: a foot whose toes point down can have
    its joints above their flat heights and its toe tips under the floor (a running swing of the
    suite: 2.9 cm)."""
    parts = torch.as_tensor(body.skin_parts())
    idx = torch.nonzero((parts == ankle) | (parts == ankle + 3)).flatten()
    V = body.posed_points(*body_inputs(X), idx)  # (N,M,3)
    under = ground(V[..., [0, 2]].reshape(-1, 2)).reshape(V.shape[:2]).to(V.dtype)
    return (under - V[..., 1]).max(1).values.clamp_min(0)


def floor(xz: torch.Tensor) -> torch.Tensor:
    """The ground of an empty scene: y = 0 everywhere."""
    return torch.zeros(len(xz), dtype=xz.dtype)


@torch.no_grad()
def foot_lock(
    X: torch.Tensor,
    body,
    contact: torch.Tensor,
    blend: int = 3,
    ground: Ground | None = None,
    max_lift: float = 0.2,
    only: torch.Tensor | None = None,
) -> torch.Tensor:
    """X (N,135) with ``contact`` (N,2) bool (left, right foot) -> X with the contact feet pinned
    (and, with ``ground``, their soles put on the surface under them; every foot, in contact or
    not, is lifted where its heel or toes would be below the surface and flattened there).
    ``only`` (N,2) bool: lift and flatten feet only in those frames."""
    X = X.clone()
    J = joint_positions(X, body)
    lift, rest = ankle_lift(body), body.rest_joints()
    R = world_rotations(X)
    t, o6, p6 = split_X(X)
    local = rotation_6d_to_matrix(p6).clone()  # (N,21,3,3); joint j at index j-1
    for side, (h, k, a) in enumerate(LEGS):
        target, weight = contact_targets(J[:, a], contact[:, side].bool(), blend, ground, lift[a], max_lift)
        T = weight[:, None] * target + (1 - weight[:, None]) * J[:, a]
        raised = torch.zeros(len(T), dtype=torch.bool)
        if ground is not None:  # no sole below the surface under its heel or toes (a swing foot over an edge)
            at_toe = ground((J[:, a + 3] - J[:, a] + T)[:, [0, 2]]).to(T.dtype)
            low = torch.maximum(ground(T[:, [0, 2]]).to(T.dtype), at_toe) + lift[a]
            raised = T[:, 1] < low - 1e-4
            if only is not None:
                raised &= only[:, side]
            T[:, 1] = torch.where(raised, low, T[:, 1])
            toe_y = J[:, a + 3, 1] + (T[:, 1] - J[:, a, 1])  # where the toes go with the ankle, before flattening
            toes_in = toe_y < at_toe + float(rest[a + 3, 1] - rest[a, 1]) + lift[a] - 1e-4  # toes into the surface
            raised |= toes_in if only is None else toes_in & only[:, side]
            # toe tips or heel into it with the joints above (toes pointing down): levelled, eased
            # in and out over two frames so that the foot does not snap flat for one frame
            tip = (sole_depth(X, body, a, ground) > 1e-3).to(weight.dtype)
            tip = torch.maximum(tip, _dilate(tip) * 2 / 3)
            tip = torch.maximum(tip, _dilate(tip) / 2)
            if only is not None:
                tip = tip * only[:, side].to(tip.dtype)
        if not ((weight > 0).any() or raised.any() or (ground is not None and bool((tip > 0).any()))):
            continue
        R_foot = None
        if ground is not None:  # a foot on (or lifted onto) the ground is flat: sole and toes level
            flat = torch.maximum(torch.maximum(weight, raised.to(weight.dtype)), tip)
            heading = held_heading(J[:, a], J[:, a + 3], contact[:, side].bool())
            level = flat_foot(J[:, a], J[:, a + 3], rest[a + 3] - rest[a], heading, weight)
            R_foot = _blend(level, R[:, a], flat[:, None])
        _pose_leg(local, J, R, (h, k, a), *solve_leg(J[:, h], J[:, k], J[:, a], T), R_foot)
        if R_foot is not None:
            _flatten(local, R_foot, level, a, flat)
    return join_X(t, o6, matrix_to_6d(local))


def held_heading(ankle: torch.Tensor, toe: torch.Tensor, contact: torch.Tensor) -> torch.Tensor:
    """Horizontal unit directions (N,3) ankle→toe of a foot, each run of ``contact`` (N,) frames
    replaced by the run's mean direction (the way the planted foot points)."""
    d = _unit((toe - ankle) * torch.tensor([1.0, 0.0, 1.0], dtype=toe.dtype))
    xz = hold_runs(d[None, :, None, [0, 2]], contact[None, :, None])[0, :, 0]
    return _unit(torch.stack([xz[:, 0], torch.zeros_like(xz[:, 0]), xz[:, 1]], -1))


def flat_foot(
    ankle: torch.Tensor,
    toe: torch.Tensor,
    rest_dir: torch.Tensor,
    heading: torch.Tensor | None = None,
    turn: torch.Tensor | None = None,
) -> torch.Tensor:
    """World rotations (N,3,3) of feet standing flat: the rest pose's foot (sole level: no pitch
    and no roll) turned about the vertical to the way the ankle→toe direction points horizontally;
    with ``heading`` (N,3) horizontal units, that facing turned toward it by ``turn`` (N,). Only
    pitching the ankle→toe direction flat leaves the foot's roll: measured on the landing of "jump
    onto the box", a foot rolled 50° about that axis had its joints at their flat heights and the
    edge of its sole 2.9 cm into the top."""
    horiz = _unit((toe - ankle) * torch.tensor([1.0, 0.0, 1.0], dtype=toe.dtype))
    if heading is not None:
        horiz = _unit((1 - turn[:, None]) * horiz + turn[:, None] * heading.to(toe.dtype))
    r = rest_dir.to(toe.dtype)
    return rotation_about_y(torch.atan2(horiz[:, 0], horiz[:, 2]) - torch.atan2(r[0], r[2])).to(toe.dtype)


def _flatten(local: torch.Tensor, R_foot: torch.Tensor, level: torch.Tensor, ankle: int, weight: torch.Tensor) -> None:
    """Write the local rotation (in place) that levels the toes of the foot at joint ``ankle``
    whose world rotation is now ``R_foot`` (N,3,3) toward ``level`` (:func:`flat_foot`) by
    ``weight`` (N,): the toes of a flat foot are flat too."""
    toes = ankle + 3 - 1  # joint j at index j-1
    local[:, toes] = _blend(R_foot.transpose(-1, -2) @ level, local[:, toes], weight[:, None])


def _pose_leg(local, J, R, leg, K2, A2, R_foot=None) -> None:
    """Write the local rotations (N,21,3,3, in place) that move the leg's knee to K2 and ankle to
    A2 (N,3) with the hip fixed, by the smallest rotations; the foot keeps its world orientation
    (or takes ``R_foot`` (N,3,3))."""
    h, k, a = leg
    d1 = rotation_between(J[:, k] - J[:, h], K2 - J[:, h])
    R_hip = d1 @ R[:, h]
    d2 = rotation_between((d1 @ (J[:, a] - J[:, k])[..., None])[..., 0], A2 - K2)
    R_knee = d2 @ d1 @ R[:, k]
    local[:, h - 1] = R[:, PARENTS22[h]].transpose(-1, -2) @ R_hip
    local[:, k - 1] = R_hip.transpose(-1, -2) @ R_knee
    local[:, a - 1] = R_knee.transpose(-1, -2) @ (R[:, a] if R_foot is None else R_foot)


@torch.no_grad()
def seated_legs(X: torch.Tensor, body, weight: torch.Tensor, heading: torch.Tensor) -> torch.Tensor:
    """X (N,135) with the legs bent into a seated pose where ``weight`` (N,) in [0,1] is > 0: each
    ankle goes toward the floor point a thigh's length in front of its hip along ``heading`` (N,)
    (thigh forward, shin upright, sole on y = 0), knee forward, blended from where it was by
    ``weight``. The pose the prior cannot give (no sitting in its data) for a pelvis on a seat."""
    X = X.clone()
    J = joint_positions(X, body)
    R = world_rotations(X)
    t, o6, p6 = split_X(X)
    local = rotation_6d_to_matrix(p6).clone()
    fwd = torch.stack([torch.sin(heading), torch.zeros_like(heading), torch.cos(heading)], 1).to(J.dtype)
    lift = ankle_lift(body)
    w = weight.to(J.dtype)[:, None]
    for h, k, a in LEGS:
        thigh = (J[:, k] - J[:, h]).norm(dim=-1, keepdim=True)
        goal = J[:, h] + thigh * fwd
        goal[:, 1] = lift[a]
        T = w * goal + (1 - w) * J[:, a]
        pole = fwd + torch.tensor([0.0, 0.5, 0.0], dtype=J.dtype)  # the knee forward and up
        _pose_leg(local, J, R, (h, k, a), *solve_leg(J[:, h], J[:, k], J[:, a], T, pole))
    return join_X(t, o6, matrix_to_6d(local))


SPINE = (3, 6, 9, 12, 15)  # spine1-3, neck, head
ARMS = (16, 17)  # left and right shoulder (upper arm) joints


@torch.no_grad()
def upright_torso(X: torch.Tensor, weight: torch.Tensor, heading: torch.Tensor | None = None) -> torch.Tensor:
    """X (N,135) with the pelvis and the spine turned toward upright by ``weight`` (N,) in [0,1]:
    the pelvis toward its own facing without pitch or roll, the spine joints (``SPINE``) toward
    the rest pose's straight back; the legs keep their joint angles, the upper arms their world
    orientation (arms that hung from a bent-over body hang from the upright one; with their joint
    angles kept they stuck out forward). How a body that landed bent over stands up (the pelvis
    stays where it is: the root turns about it). With ``heading`` (N,) radians the pelvis is turned to
    face it instead of its own facing (a sample that spun while standing up faces the plan)."""
    t, o6, p6 = split_X(X)
    R0 = rotation_6d_to_matrix(o6)
    lat = R0[:, :, 0]  # the pelvis's +X (its left) in the world: level under any pitch (its +Z, the facing,
    yaw = (
        torch.atan2(-lat[:, 2], lat[:, 0]) if heading is None else heading.to(X.dtype)
    )  # points down when bent double)
    level = rotation_about_y(yaw).to(X.dtype)
    w = weight.to(X.dtype)[:, None]
    before = world_rotations(X)
    local = rotation_6d_to_matrix(p6).clone()
    eye = torch.eye(3, dtype=X.dtype).expand(len(X), 3, 3)
    for j in SPINE:
        local[:, j - 1] = _blend(eye, local[:, j - 1], w)
    Y = join_X(t, matrix_to_6d(_blend(level, R0, w)), matrix_to_6d(local))
    after = world_rotations(Y)
    for shoulder in ARMS:
        collar = PARENTS22[shoulder]
        local[:, shoulder - 1] = after[:, collar].transpose(-1, -2) @ before[:, shoulder]
    return join_X(t, matrix_to_6d(_blend(level, R0, w)), matrix_to_6d(local))


def shortfall(J: torch.Tensor, leg: tuple[int, int, int], T: torch.Tensor) -> torch.Tensor:
    """How far (N,) the leg's hip must go down for its ankle to reach T (N,3) with the leg (thigh
    + shin, from joints J (N,22,3)) at 99.5 % of its length; 0 where it reaches already."""
    h, k, a = leg
    reach = 0.995 * ((J[:, k] - J[:, h]).norm(dim=-1) + (J[:, a] - J[:, k]).norm(dim=-1))
    horiz = (T - J[:, h])[:, [0, 2]].norm(dim=-1).clamp_max(reach)
    return ((J[:, h, 1] - T[:, 1]) - (reach**2 - horiz**2).sqrt()).clamp_min(0)


@torch.no_grad()
def standing_legs(
    X: torch.Tensor, body, weight: torch.Tensor, height: torch.Tensor, place: torch.Tensor | None = None
) -> torch.Tensor:
    """X (N,135) with the feet brought onto a surface at ``height`` (N,) where ``weight`` (N,) in
    [0,1] is > 0 (sole flat on the surface, knee on its own side), blended from where they were by
    ``weight``: how a body that landed on a box stands on it. The feet stand at ``place`` (2,2),
    (x, z) of the left and right foot, the same in every frame (planted while the pelvis settles
    over them), or without it under the hips frame by frame. Where the legs cannot reach the
    surface (a stooped pelvis sits higher above its feet than an upright one), the whole body is
    lowered by the shortfall."""
    X = X.clone()
    J = joint_positions(X, body)
    lift, rest = ankle_lift(body), body.rest_joints()
    height = height.to(J.dtype)

    def goal(J, side, h, a):
        g = J[:, h].clone()  # straight under the hip, or at its place
        if place is not None:
            g[:, [0, 2]] = place[side].to(J.dtype)
        g[:, 1] = height + lift[a]
        return g

    short = torch.zeros(len(X), dtype=J.dtype)
    for side, (h, k, a) in enumerate(LEGS):
        short = torch.maximum(short, shortfall(J, (h, k, a), goal(J, side, h, a)))
    X[:, 1] -= weight.to(X.dtype) * short.to(X.dtype)
    J = joint_positions(X, body)
    R = world_rotations(X)
    t, o6, p6 = split_X(X)
    local = rotation_6d_to_matrix(p6).clone()
    w = weight.to(J.dtype)[:, None]
    for side, (h, k, a) in enumerate(LEGS):
        T = w * goal(J, side, h, a) + (1 - w) * J[:, a]
        level = flat_foot(J[:, a], J[:, a + 3], rest[a + 3] - rest[a])
        R_foot = _blend(level, R[:, a], w)
        _pose_leg(local, J, R, (h, k, a), *solve_leg(J[:, h], J[:, k], J[:, a], T), R_foot)
        _flatten(local, R_foot, level, a, w[:, 0])
    return join_X(t, o6, matrix_to_6d(local))


def _dilate(x: torch.Tensor, radius: int = 1) -> torch.Tensor:
    """(N,) -> the maximum of x over frames i - radius .. i + radius (ends clamped)."""
    pad = torch.cat([x[:1].expand(radius), x, x[-1:].expand(radius)])
    return pad.unfold(0, 2 * radius + 1, 1).max(1).values


def _blend(A: torch.Tensor, B: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Rotations (N,3,3) between A (w = 1) and B (w = 0) for weights w (N,1), re-orthonormalised."""
    return rotation_6d_to_matrix(matrix_to_6d(w[..., None] * A + (1 - w[..., None]) * B))


@torch.no_grad()
def follow_footsteps(
    X: torch.Tensor,
    body,
    ankle: torch.Tensor,
    toe: torch.Tensor,
    weight: torch.Tensor,
    dip_sigma: float = 2.0,
    stance: torch.Tensor | None = None,
) -> torch.Tensor:
    """X (N,135) with each foot put on planned ankle and toe paths (N,2,3) (left, right; e.g.
    :func:`mi_msdi.planning.footsteps.plan_footsteps`) by ``weight`` (N,2) in [0,1]: where a
    standing leg (``stance`` (N,2) bool, default every frame) cannot reach its planned ankle the
    pelvis goes down by the shortfall (smoothed over ``dip_sigma`` frames, as a walking body's
    does at heel strike; a swinging foot out of reach is not a reason to crouch: on the suite's
    run, swings 0.9 m behind the hips took the pelvis down 0.6 m), each leg is solved by two-bone
    IK (knee in its own bending plane), each foot oriented by the plan (its ankle→toe direction
    the plan's, without roll: flat in stance, heel raised about the toes before lift-off) and its
    toes kept level."""
    from scipy.ndimage import gaussian_filter1d, maximum_filter1d

    X = X.clone()
    dt = X.dtype
    ankle, toe, weight = ankle.to(dt), toe.to(dt), weight.to(dt)
    J = joint_positions(X, body)
    rest = body.rest_joints().to(dt)
    w = weight[..., None]
    T = w * ankle + (1 - w) * J[:, [7, 8]]  # (N,2,3) ankle targets; a free foot stays where it is in the world
    standing = (weight > 0) if stance is None else (weight > 0) & torch.as_tensor(stance, dtype=torch.bool)
    short = torch.zeros(len(X), dtype=dt)
    for side, leg in enumerate(LEGS):
        short = torch.maximum(short, shortfall(J, leg, T[:, side]) * standing[:, side])
    if bool((short > 0).any()):
        dip = gaussian_filter1d(maximum_filter1d(short.numpy(), size=5, mode="nearest"), dip_sigma, mode="nearest")
        X[:, 1] -= torch.as_tensor(dip, dtype=dt)
        J = joint_positions(X, body)
    R = world_rotations(X)
    t, o6, p6 = split_X(X)
    local = rotation_6d_to_matrix(p6).clone()
    for side, (h, k, a) in enumerate(LEGS):
        w = weight[:, side, None]
        d = _unit(toe[:, side] - ankle[:, side])  # the plan's ankle→toe direction
        r = _unit(rest[a + 3] - rest[a]).expand_as(d)
        Ry = rotation_about_y(
            torch.atan2(d[:, 0], d[:, 2]) - torch.atan2(r[:, 0], r[:, 2])
        )  # the foot's planned facing
        planned = rotation_between((Ry @ r[..., None])[..., 0], d) @ Ry  # turned, then pitched: no roll
        R_foot = _blend(planned, R[:, a], w)
        _pose_leg(local, J, R, (h, k, a), *solve_leg(J[:, h], J[:, k], J[:, a], T[:, side]), R_foot)
        # the toes level with the ground whatever the foot's pitch (bent at the ball of the foot
        # when the heel is up, straight when the foot is flat): no toe tips into the ground
        _flatten(local, R_foot, Ry, a, weight[:, side])
    return join_X(t, o6, matrix_to_6d(local))
