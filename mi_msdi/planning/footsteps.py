"""Footstep planning: where and when each foot is put down along a planned root trajectory.

The prior alone takes too few steps for the speed a plan asks (bench/RESULTS.md), and no
gradient adds a step. A footstep plan makes the stepping explicit, as locomotion controllers do:
steps come at a cadence set by the root's speed, each foot lands where the pelvis will pass over
it half a step later (half a hip width to the side of the heading there: at landing the foot is
half a step length ahead of the pelvis, as at heel strike), stays there for its stance, and
swings to its next placement on a smooth arc.
The plan then conditions the prior (the feet's channels are inpainted while sampling,
:class:`mi_msdi.prior.prior.FootControl`) and is what the final foot-lock pass pins the feet to
(:func:`mi_msdi.optimise.footlock.follow_footsteps`).

Timing. Step k lifts a foot when the accumulated step count ``∫ cadence dt`` reaches k; a foot
swings for ``swing_fraction × 2 / cadence`` seconds (0.4 of the gait cycle walking, 0.62
running: a flight phase). The step count advances only while the root moves (horizontal speed,
plus ``turn_radius × |turn rate|`` so that turning on the spot takes steps too) faster than
``min_speed``; when the root stops, the trailing foot is brought beside the other.

Cadence (steps per second) against speed v (m/s), :func:`cadence`: walking ``1.0 + 0.7 v``
(1.42 at 0.6, 1.84 at 1.2, 2.05 at 1.5 m/s; step length 0.42–0.73 m), running above 2 m/s
``2.4 + 0.15 v`` (2.85 steps/s at 3 m/s): straight lines chosen to pass through typical adult
values for overground walking and running (e.g. Grieve & Gear 1966; Cavanagh & Kram 1989).

Running (a step whose root speed, at its lift or half a step on, is above ``RUN_SPEED``): the
foot lands ``run_ahead`` (0.3 m) ahead of the pelvis and lifts at the latest when the pelvis is
``run_behind`` (0.4 m) past it (a contact length of 0.7 m, about 0.23 s at 3 m/s), so that the
leg reaches the ground without the pelvis crouching; the plan holds the swing only near lift-off
and landing and leaves the middle of it to the prior (knee flexed, heel up behind), and its
ankle path is kept within the leg's reach of the hip. Before this the suite's "run past the
sofa" had half-step heel strikes 0.5 m ahead and 2-m swings dragged along the floor behind the
hips; the final pass lowered the pelvis to 0.36 m to reach them (a knee 7 cm into the floor).

Shapes: N frames; feet index 0 = left (ankle joint 7), 1 = right (ankle joint 8); positions are
world ankle positions, Y up.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np
from scipy.ndimage import binary_closing, binary_opening, maximum_filter1d
from ..errors import UserError

RUN_SPEED = 2.0  # m/s above which steps are running steps


def cadence(speed) -> np.ndarray:
    """Steps per second at horizontal speed ``speed`` (m/s), walking below 2 m/s, running above."""
    v = np.asarray(speed, dtype=float)
    return np.where(v < RUN_SPEED, np.clip(1.0 + 0.7 * v, 1.2, 2.4), np.clip(2.4 + 0.15 * v, 2.4, 3.2))


@dataclass
class Step:
    foot: int  # 0 left, 1 right
    lift: int  # first frame off the ground
    land: int  # first frame back on the ground
    position: np.ndarray  # (3,) ankle position in its next stance (foot flat)
    yaw: float = 0.0  # the foot's facing in that stance (0 faces +Z)
    run: bool = False  # a running step: the plan lets go of the foot mid-swing


@dataclass
class FootstepOptions:
    lateral: float = 0.09  # half the distance between the ankles, m
    ankle_height: float = 0.08  # ankle above the sole standing flat, m
    foot_length: float = 0.125  # ankle to toe joint, horizontally, standing flat, m
    toe_height: float = 0.02  # toe joint above the sole, m
    heel_off: float = 35.0  # degrees the foot pivots about its toes by lift-off (heel rise)
    min_speed: float = 0.15  # m/s of root motion below which no step is taken
    turn_radius: float = 0.3  # m: turning at ω rad/s counts as walking at turn_radius·ω
    clearance: tuple[float, float] = (0.05, 0.12)  # swing height of the ankle: min, max (m)
    first_foot: int = 0  # which foot steps first (0 left)
    close_distance: float = 0.08  # when the root stops, a foot further than this from its end place steps there
    over_foot: float = 0.5  # steps of root travel after a landing at which the pelvis passes over that foot
    sole: tuple[float, float] = (0.065, 0.2)  # the sole's extent behind and ahead of the ankle, m
    arrive: float = 0.8  # share of a swing by which the foot is over its landing spot; it then sets down vertically
    run_ahead: float = 0.3  # m: a running foot lands this far ahead of the pelvis (along the path)
    run_behind: float = 0.4  # m: a running foot lifts at the latest when the pelvis is this far past it
    leg: float = 0.79  # m: hip to ankle at full stretch (a swinging ankle stays within it of its hip)
    hip_lateral: float = 0.06  # m: half the distance between the hip joints
    hip_drop: float = 0.09  # m: the pelvis joint above the hip joints
    knee_room: float = 0.4  # a foot stands this share of a rise's height back from it (the knee bends forward over the toes stepping up)

    def __post_init__(self):
        if not 0.5 <= self.arrive <= 1.0:
            raise UserError(f"FootstepOptions.arrive = {self.arrive}: expected a share of the swing in [0.5, 1]")


@dataclass
class Footsteps:
    """Per-frame planned feet: ``ankle`` and ``toe`` (N,2,3) world joint positions, ``stance``
    (N,2) bool (toes on the ground), ``weight`` (N,2) in [0,1] (how strongly the plan holds each
    foot: 0 where it leaves the feet free, e.g. in a jump's flight), and the ``steps`` that make
    them."""

    ankle: np.ndarray
    toe: np.ndarray
    stance: np.ndarray
    weight: np.ndarray
    steps: list[Step] = field(default_factory=list)

    @property
    def frames(self) -> int:
        return len(self.ankle)

    def held_to(self, n: int) -> "Footsteps":
        """The plan extended to ``n`` frames with both feet held where they last stand."""
        k = n - self.frames
        if k <= 0:
            return self
        rep = lambda a: np.concatenate([a, np.repeat(a[-1:], k, 0)])  # noqa: E731
        return Footsteps(
            rep(self.ankle),
            rep(self.toe),
            np.concatenate([self.stance, np.ones((k, 2), bool)]),
            np.concatenate([self.weight, np.ones((k, 2))]),
            list(self.steps),
        )

    def steps_per_second(self, fps: float) -> float:
        return len(self.steps) / max(self.frames / fps, 1e-9)


def observed_footsteps(ankle: np.ndarray, toe: np.ndarray, fps: float, still: float = 0.2) -> Footsteps:
    """The footsteps a motion takes: ``ankle``, ``toe`` (N,2,3) world joint positions (left,
    right); a foot stands where both its joints move less than ``still`` m/s horizontally and the
    toe less than that vertically too (a foot being set down is still in the air; the ankle rises
    in a stance's heel-off); gaps of up to two frames closed, single frames dropped; the paths are
    the motion's own, held with weight 1 throughout (as a plan's swings are: left free, MSDS drags
    a swinging foot along the floor); one :class:`Step` per swing between two stances. What MSDI
    keeps when no plan gives the feet (``mi-msdi generate --no-footsteps``): the stances the
    sampler held."""
    n = len(ankle)
    speed = lambda p: np.linalg.norm(np.diff(p[..., [0, 2]], axis=0), axis=-1) * fps  # noqa: E731
    v = np.maximum(np.maximum(speed(ankle), speed(toe)), np.abs(np.diff(toe[..., 1], axis=0)) * fps)  # (N-1,2)
    moving = np.concatenate([v[:1], np.maximum(v[1:], v[:-1]), v[-1:]]) >= still  # a frame moves if it or its step does
    stance = ~moving
    stance = binary_opening(binary_closing(stance, np.ones((5, 1)), border_value=1), np.ones((3, 1)), border_value=1)
    steps = []
    for k in range(2):
        edges = np.flatnonzero(np.diff(np.r_[0, stance[:, k].astype(int), 0]))
        starts, ends = edges[::2], edges[1::2]  # of the stances
        steps += [Step(k, int(lift), int(land), ankle[land, k].copy()) for lift, land in zip(ends[:-1], starts[1:])]
    steps.sort(key=lambda s: s.land)
    return Footsteps(ankle.copy(), toe.copy(), stance, np.ones((n, 2)), steps)


def _floor(xz: np.ndarray) -> np.ndarray:
    return np.zeros(len(xz))


def sole_points(ankle_xz: np.ndarray, yaw, o: FootstepOptions, count: int = 7) -> np.ndarray:
    """(...,2) ankle positions and facing -> (...,count,2) points along the sole, heel to toe tip."""
    f = np.stack([np.sin(yaw), np.cos(yaw)], -1)[..., None, :]
    s = np.linspace(-o.sole[0], o.sole[1], count)[:, None]
    return np.asarray(ankle_xz)[..., None, :] + s * f


def level_spot(
    xz: np.ndarray,
    yaw: float,
    ground,
    o: FootstepOptions,
    reach: float = 0.5,
    tolerance: float = 0.01,
    margin: float = 0.04,
) -> tuple[np.ndarray, float]:
    """The nearest ankle position along the facing to ``xz`` (2,) at which the whole sole, and
    ``margin`` beyond its heel and toes, is on one level (a foot half over an edge would have its
    toes in the box or its heel in the air), with ``o.knee_room`` times the height of a rise ahead
    of its toes clear as well (the stance knee bends forward over the toes as the body steps up: a
    foot 8 cm before a 0.5-m box put the knee 4 cm into its face), and that level's height; ``xz``
    itself when no level spot is within ``reach``."""
    f = np.array([np.sin(yaw), np.cos(yaw)])
    wide = replace(o, sole=(o.sole[0] + margin, o.sole[1] + margin))
    ahead = np.linspace(0.0, 0.3, 16)[:, None] * f  # up to 0.3 m beyond the toes' margin
    for d in sorted(np.arange(-reach, reach + 1e-9, 0.02), key=abs):
        p = xz + d * f
        g = ground(sole_points(p, yaw, wide))
        if g.max() - g.min() > tolerance:
            continue
        front = ground(p + (o.sole[1] + margin) * f + ahead) - g.max()  # (16,) heights beyond the toes
        room = o.knee_room * float(front.max())
        if np.all(front[np.linalg.norm(ahead, axis=1) < room] <= tolerance):
            return p, float(g.max())
    return np.asarray(xz, float), float(ground(sole_points(xz, yaw, o)).max())


def _smootherstep(u):
    return u**3 * (10 - 15 * u + 6 * u**2)


def plan_footsteps(
    pelvis: np.ndarray,
    heading: np.ndarray,
    fps: float,
    opts: FootstepOptions | None = None,
    ground: Callable[[np.ndarray], np.ndarray] | None = None,
    free_from: int | None = None,
) -> Footsteps:
    """Footsteps along a root trajectory: pelvis (N,3) world positions and facing ``heading`` (N,)
    (0 faces +Z). ``ground`` maps (M,2) xz to surface heights (default the floor, y = 0).
    ``free_from``: the plan holds the feet up to this frame (e.g. a jump's take-off) and leaves
    them free after it (blended out over 4 frames); :meth:`Footsteps.held_to` instead keeps them
    where they last stand (e.g. while sitting down)."""
    o = opts or FootstepOptions()
    ground = ground or _floor
    pelvis, heading = np.asarray(pelvis, float), np.asarray(heading, float)
    n = len(pelvis)
    xz = pelvis[:, [0, 2]]
    speed = np.linalg.norm(np.gradient(xz, axis=0), axis=1) * fps if n > 1 else np.zeros(n)
    turn = np.abs(np.gradient(np.unwrap(heading))) * fps if n > 1 else np.zeros(n)
    drive = np.maximum(speed, o.turn_radius * turn)
    rate = np.where(drive > o.min_speed, cadence(drive), 0.0)  # steps per second
    count = np.concatenate([[0.0], np.cumsum((rate[1:] + rate[:-1]) / 2 / fps)])  # steps taken by frame k

    def placement(k: int, foot: int) -> Step:
        k = int(np.clip(k, 0, n - 1))
        side = 1.0 if foot == 0 else -1.0  # the left foot is on +X of a body facing +Z
        right = np.array([np.cos(heading[k]), -np.sin(heading[k])])  # +X turned by the heading
        p, h = level_spot(xz[k] + side * o.lateral * right, float(heading[k]), ground, o)
        return Step(foot, 0, 0, np.array([p[0], h + o.ankle_height, p[1]]), float(heading[k]))

    def frame_at(c: float) -> int | None:  # first frame by which ``c`` steps are taken
        k = np.nonzero(count >= c - 1e-9)[0]
        return int(k[0]) if len(k) else None

    travel = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xz, axis=0), axis=1))])  # root path length

    def passed(k: int, d: float) -> int | None:  # first frame by which the root has gone d further than at k
        j = np.nonzero(travel >= travel[min(k, n - 1)] + d - 1e-9)[0]
        return int(j[0]) if len(j) else None

    start = [placement(0, 0), placement(0, 1)]
    feet = [start[0].position, start[1].position]
    steps: list[Step] = []
    free_at = [0, 0]  # frame from which each foot may lift again (after landing)
    over_at = [0, 0]  # frame at which the pelvis passes over each foot's current stance
    k_step, foot = 0, o.first_foot
    max_swing = int(round(0.8 * fps))  # a swing the root stops in still ends
    while True:
        due = frame_at(k_step + 1e-6)
        if due is None:
            break
        ahead = frame_at(k_step + 0.5)  # the speed of the step, not of its lift-off (a run accelerates)
        running = max(speed[due], speed[due if ahead is None else ahead]) >= RUN_SPEED
        air = 2.0 * (0.62 if running else 0.4)  # swing, in steps
        if running:  # a running stance ends before the pelvis is past the leg's reach (flight follows)
            behind = passed(over_at[foot], o.run_behind)
            due = due if behind is None else min(due, behind)
        lift = max(due, free_at[foot])
        land = frame_at(k_step + air)
        land = max(lift + 2, lift + max_swing if land is None else min(land, lift + max_swing))
        if land >= n:
            break
        # when the pelvis passes over the landed foot: half a step later walking (heel strike ahead
        # of the body), ``run_ahead`` further along the path running
        over = passed(land, o.run_ahead) if running else frame_at(k_step + air + o.over_foot)
        over = n - 1 if over is None else over
        target = placement(over, foot)
        target.lift, target.land, target.run = lift, land, running
        steps.append(target)
        free_at[foot], over_at[foot] = land + 1, over
        feet[foot] = target.position
        k_step += 1
        foot = 1 - foot
    # when the root stops: bring each foot that is not beside the other to its place
    last = max((s.land for s in steps), default=0)
    for f in (foot, 1 - foot):
        end = placement(n - 1, f)
        if np.linalg.norm((feet[f] - end.position)[[0, 2]]) > o.close_distance:
            end.lift = max(last + 2, free_at[f])
            end.land = min(end.lift + max(4, int(round(0.4 * fps))), n - 1)  # hurried when the root stops late
            if end.land - end.lift >= 3:
                steps.append(end)
                free_at[f], feet[f], last = end.land + 1, end.position, end.land
    return _trajectories(steps, n, start, o, free_from, ground, hip_joints(pelvis, heading, o))


def hip_joints(pelvis: np.ndarray, heading: np.ndarray, o: FootstepOptions) -> np.ndarray:
    """(N,2,3) left and right hip joints of a body whose pelvis is at ``pelvis`` (N,3) facing
    ``heading`` (N,): ``hip_lateral`` to each side, ``hip_drop`` below."""
    right = np.stack([np.cos(heading), np.zeros_like(heading), -np.sin(heading)], -1)  # +X turned by the heading
    down = np.array([0.0, o.hip_drop, 0.0])
    return np.stack([pelvis + s * o.hip_lateral * right - down for s in (1.0, -1.0)], 1)


def within_reach(path: np.ndarray, hip: np.ndarray, leg: float) -> np.ndarray:
    """Swing ankle positions (M,3) brought within ``leg`` of their hips (M,3): a point out of
    reach is raised onto the sphere of the leg's length around the hip (a foot trailing far behind
    goes up, as a running swing's heel does, rather than the leg being stretched short of it), and
    where it is more than 98 % of a leg away horizontally, pulled toward the hip too."""
    out = path.copy()
    d = out - hip
    horiz = np.linalg.norm(d[:, [0, 2]], axis=1)
    far = np.linalg.norm(d, axis=1) > leg
    scale = np.minimum(1.0, 0.98 * leg / np.maximum(horiz, 1e-9))
    out[:, [0, 2]] = np.where(far[:, None], hip[:, [0, 2]] + d[:, [0, 2]] * scale[:, None], out[:, [0, 2]])
    h = np.minimum(horiz, 0.98 * leg)
    out[:, 1] = np.where(far, np.maximum(out[:, 1], hip[:, 1] - np.sqrt(np.maximum(leg**2 - h**2, 0.0))), out[:, 1])
    return out


def _toe_to_ankle(pitch, yaw, o: FootstepOptions) -> np.ndarray:
    """(..,) pitch (heel raised about the toes, radians) and yaw -> the toe→ankle vector (..,3)."""
    r = np.hypot(o.foot_length, o.ankle_height - o.toe_height)
    a = np.arctan2(o.ankle_height - o.toe_height, -o.foot_length) - pitch
    f, y = r * np.cos(a), r * np.sin(a)
    return np.stack([f * np.sin(yaw), y, f * np.cos(yaw)], -1)


def _trajectories(
    steps: list[Step], n: int, start: list[Step], o: FootstepOptions, free_from: int | None, ground, hips: np.ndarray
) -> Footsteps:
    """Per-frame ankle and toe paths from the steps. In stance the foot stands flat where it was
    put down, then (before a lift) its heel rises about the planted toes to ``heel_off`` degrees;
    in swing the ankle follows a smooth arc (horizontal smootherstep, so the foot leaves the ground
    slowly; over its landing spot by ``arrive`` of the swing and then set down vertically, as in
    terminal swing: without that the landing foot still slides at 0.2-0.3 m/s in the frame before
    touch-down while the other pivots on its toes, and neither is planted; lifted by a clearance
    that grows with the step's length, reaching a higher surface early in the swing, and never
    with the sole below the surface under it, and, running, never out of the leg's reach from its
    hip ``hips`` (N,2,3), :func:`within_reach`) while the foot levels out and turns to its next
    facing. A running swing is held only near its lift-off and landing (weight 1 - 2 sin(pi u):
    0 from u = 1/6 to 5/6): a planned arc 2 m long at 3 m/s stretched the trailing leg straight
    out behind; the prior's own running swing flexes the knee."""
    ankle, toe = np.zeros((n, 2, 3)), np.zeros((n, 2, 3))
    stance = np.ones((n, 2), bool)
    weight = np.ones((n, 2))
    phi = np.radians(o.heel_off)
    lo, hi = o.clearance
    for f in (0, 1):
        seq = [start[f]] + sorted((s for s in steps if s.foot == f), key=lambda s: s.lift)
        for i, s in enumerate(seq):  # stance i: from its landing to the next lift (or the end)
            a, b = (0 if i == 0 else s.land), (seq[i + 1].lift if i + 1 < len(seq) else n)
            planted = s.position - _toe_to_ankle(0.0, s.yaw, o)
            u = np.clip((np.arange(a, b) - a + 1) / max(b - a, 1) * 2.0 - 1.0, 0, 1)
            pitch = phi * u**2 if i + 1 < len(seq) else np.zeros(b - a)  # heel-off before a lift
            toe[a:b, f] = planted
            ankle[a:b, f] = planted + _toe_to_ankle(pitch, s.yaw, o)
            if i + 1 == len(seq):
                break
            nxt = seq[i + 1]
            lift_ankle, lift_pitch = ankle[b - 1, f].copy(), float(pitch[-1]) if len(pitch) else 0.0
            u = (np.arange(nxt.lift, nxt.land) - nxt.lift + 1) / (nxt.land - nxt.lift + 1)  # in (0,1)
            # horizontal progress: as the smootherstep at lift-off (a faster toe-off slides along
            # the floor), over the landing spot by ``arrive``: u + k u² reaches 1 there
            w = u + (1.0 - o.arrive) / o.arrive**2 * u**2
            h = _smootherstep(np.clip(w, 0, 1))[:, None]
            path = lift_ankle + h * (nxt.position - lift_ankle)
            d = float(np.linalg.norm((nxt.position - s.position)[[0, 2]]))
            up = float(nxt.position[1] - lift_ankle[1])
            rise = np.clip(u / 0.4, 0, 1) if up > 0 else np.clip((u - 0.6) / 0.4, 0, 1)  # up early, down late
            path[:, 1] = lift_ankle[1] + up * _smootherstep(rise) + np.clip(0.1 * d + 0.03, lo, hi) * np.sin(np.pi * u)
            yaw = s.yaw + h[:, 0] * (np.angle(np.exp(1j * (nxt.yaw - s.yaw))))
            under = ground(sole_points(path[:, [0, 2]], yaw, o).reshape(-1, 2)).reshape(len(u), -1).max(1)
            short = np.maximum(0.0, under + o.ankle_height - path[:, 1])  # over an edge: lift the whole sole clear
            if short.any():
                path[:, 1] += maximum_filter1d(short, size=3, mode="nearest")
            if nxt.run:  # a running swing out of reach of its hip is raised (walking: the IK's straight leg
                # at toe-off reads better; raised there too, "walk around the table" got jerkier, 145 -> 175)
                path = within_reach(path, hips[nxt.lift : nxt.land, f], o.leg)
            ankle[nxt.lift : nxt.land, f] = path
            # the foot levels out as the ankle moves on (a toe that un-pitches at once slides forward on the floor)
            toe[nxt.lift : nxt.land, f] = path - _toe_to_ankle(lift_pitch * (1 - _smootherstep(u)), yaw, o)
            stance[nxt.lift : nxt.land, f] = False
            if nxt.run:  # the prior swings a running leg (knee flexed, heel up behind); the plan places it
                weight[nxt.lift : nxt.land, f] = np.clip(1.0 - 2.0 * np.sin(np.pi * u), 0.0, 1.0)
    if free_from is not None and free_from < n:
        ramp = np.clip(1.0 - (np.arange(n) - free_from + 1) / 4.0, 0.0, 1.0)
        weight *= ramp[:, None]
    return Footsteps(ankle, toe, stance, weight, steps)
