"""Plan refinement shared by every planner: collision detection against object footprints
inflated by a body radius, detours (shortest path on a visibility graph), smoothing, a speed
profile with bounded acceleration, a vertical profile for jumps/steps/sitting, and the frame
count. Output: a per-frame root (pelvis) trajectory.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field

import numpy as np

from .plan import MAX_FRAMES, WORLD_LIMIT, Plan, PlanError, SceneDescription

GAITS = {  # cruise speed (m/s), acceleration bound (m/s²)
    "walk": (1.2, 1.0),
    "run": (3.0, 2.5),
    "jump": (1.0, 1.0),
    "step": (0.9, 0.8),
    "sit": (0.9, 0.8),
    "stand": (1.0, 1.0),
    "turn": (1.0, 1.0),
    "other": (1.0, 1.0),
}


SIT_BACK = 0.4  # m: a sit stops at least this far before the seat point and goes back onto it while sitting down
SIT_CLEAR = 0.2  # m: ... and at least this far in front of the seat's front edge (refine.sit_back)
# m: a sit ends with the pelvis at most this far behind the seat's front edge (a sofa's is 0.85 m deep)
SEAT_DEPTH = 0.3
REVERSAL_DEG = 120.0  # a path turning back by more than this at a waypoint stops and turns on the spot there
SIT_TURN_FRAMES = 30  # the turn on the spot before sitting down (1.5 s: a smoothstep over 20 frames turned the hips 13.5 degrees a frame at its middle)
SIT_FRAMES = 25  # the sit-down itself (the pelvis goes back and down onto the seat)
OVER_TAKE_OFF, OVER_LANDING = 0.35, 0.35  # m: a jump over an object takes off this far before it, lands this far past
OVER_SPEED = 2.2  # m/s: ... with a run-up (a 1.2-m flight in about half a second)
OVER_RISE, OVER_TUCK = 0.2, 0.55  # m: its pelvis rises at least this much, and to this far above the top (feet tucked)
SIT_HOLD_FRAMES = 30  # then seated, still, long enough to read as seated (1.5 s at 20 fps)
STAND_UP_FRAMES = 30  # a stand-up after it: the pelvis forward over the feet and up to standing
STAND_HOLD_FRAMES = 10  # ... and standing still at the end
STAGE_LEAD_FRAMES = 10  # a jump or step stage starts this many frames before the planned rise (its last steps)
# an end turn is followed by 1 s standing, facing the new way (ended on the turn's last frame, the features' root
# frame, the facing smoothed over +-2 s, had reached 2/3 of a 90-degree turn: the body ended 16 deg short)
TURN_HOLD_FRAMES = 20


def _smoothstep(u):
    return 3 * u**2 - 2 * u**3


@dataclass
class RefineOptions:
    body_radius: float = 0.3  # footprint inflation (half shoulder width + margin)
    corner_offset: float = 0.25  # visibility nodes sit this far outside inflated corners (room to smooth)
    spacing: float = 0.05  # arclength resampling (m)
    min_frames: int = 20
    max_frames: int = MAX_FRAMES  # longer plans are refused (a clear error, retried for LLM plans)


@dataclass
class Trajectory:
    """Root trajectory per frame: pelvis (N,3) world positions, headings (N,), at ``fps``."""

    pelvis: np.ndarray
    heading: np.ndarray
    fps: float
    plan: Plan
    height_known: np.ndarray  # (N,) True where the pelvis height is prescribed (jumps, steps, sitting)
    notes: list[str] = field(default_factory=list)
    # (first frame, motion prompt) of each stage of the plan (none: its motion_prompt throughout)
    stages: list[tuple[int, str]] = field(default_factory=list)

    @property
    def frames(self) -> int:
        return len(self.pelvis)

    def stage_summary(self) -> str:
        """One line: each stage's prompt and first frame; "" for a plan of one prompt."""
        return "; ".join(f"{p!r} from frame {k} ({k / self.fps:.1f} s)" for k, p in self.stages)

    def to_json(self) -> dict:
        return {
            "fps": self.fps,
            "frames": self.frames,
            "pelvis": np.round(self.pelvis, 4).tolist(),
            "heading": np.round(self.heading, 4).tolist(),
            "height_known": self.height_known.tolist(),
            "plan": self.plan.to_json(),
            "notes": self.notes,
            "stages": [list(st) for st in self.stages],
        }


# --------------------------------------------------------------------------------------------
# geometry
# --------------------------------------------------------------------------------------------


def inflated_rects(scene: SceneDescription, radius: float, skip: set[str] = frozenset()) -> list[tuple]:
    """(name, x0, z0, x1, z1) of every object's footprint grown by ``radius``."""
    return [
        (o.name, o.aabb_min[0] - radius, o.aabb_min[2] - radius, o.aabb_max[0] + radius, o.aabb_max[2] + radius)
        for o in scene.objects
        if o.name not in skip
    ]


def point_in_rect(p, r, strict: bool = True) -> bool:
    _, x0, z0, x1, z1 = r
    if strict:
        return x0 < p[0] < x1 and z0 < p[1] < z1
    return x0 <= p[0] <= x1 and z0 <= p[1] <= z1


def segment_hits_rect(a, b, r, eps: float = 1e-9) -> bool:
    """Does segment a-b pass through the open rectangle r (Liang-Barsky clipping)?"""
    _, x0, z0, x1, z1 = r
    dx, dz = b[0] - a[0], b[1] - a[1]
    t0, t1 = 0.0, 1.0
    for p, q in ((-dx, a[0] - x0), (dx, x1 - a[0]), (-dz, a[1] - z0), (dz, z1 - a[1])):
        if abs(p) < eps:
            if q <= eps:
                return False
            continue
        t = q / p
        if p < 0:
            t0 = max(t0, t)
        else:
            t1 = min(t1, t)
        if t0 >= t1 - eps:
            return False
    return True


def free_path(a, b, rects: list[tuple], corner_offset: float) -> list[np.ndarray]:
    """Shortest collision-free polyline from a to b around inflated rectangles (visibility
    graph over their corners, Dijkstra). Raises PlanError when none exists."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if not any(segment_hits_rect(a, b, r) for r in rects):
        return [a, b]
    nodes = [a, b]
    for r in rects:
        _, x0, z0, x1, z1 = r
        e = corner_offset
        for c in ((x0 - e, z0 - e), (x1 + e, z0 - e), (x1 + e, z1 + e), (x0 - e, z1 + e)):
            if not any(point_in_rect(c, q) for q in rects):
                nodes.append(np.array(c))
    n = len(nodes)
    dist = [math.inf] * n
    prev = [-1] * n
    dist[0] = 0.0
    heap = [(0.0, 0)]
    while heap:
        d, i = heapq.heappop(heap)
        if d > dist[i]:
            continue
        if i == 1:
            break
        for j in range(n):
            if j == i:
                continue
            if any(segment_hits_rect(nodes[i], nodes[j], r) for r in rects):
                continue
            nd = d + float(np.linalg.norm(nodes[j] - nodes[i]))
            if nd < dist[j]:
                dist[j], prev[j] = nd, i
                heapq.heappush(heap, (nd, j))
    if math.isinf(dist[1]):
        raise PlanError(
            f"no collision-free path from {a.round(2).tolist()} to {b.round(2).tolist()} around the objects"
        )
    path, k = [], 1
    while k != -1:
        path.append(nodes[k])
        k = prev[k]
    return path[::-1]


def chaikin(poly: np.ndarray, iterations: int) -> np.ndarray:
    for _ in range(iterations):
        if len(poly) < 3:
            return poly
        q = 0.75 * poly[:-1] + 0.25 * poly[1:]
        r = 0.25 * poly[:-1] + 0.75 * poly[1:]
        inner = np.empty((2 * (len(poly) - 1), poly.shape[1]))
        inner[0::2], inner[1::2] = q, r
        poly = np.concatenate([poly[:1], inner[1:-1], poly[-1:]])
    return poly


def resample_polyline(poly: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    s = np.concatenate([[0], np.cumsum(seg)])
    if s[-1] < 1e-9:
        return poly[:1], np.zeros(1)
    n = max(2, int(math.ceil(s[-1] / spacing)) + 1)
    u = np.linspace(0, s[-1], n)
    return np.stack([np.interp(u, s, poly[:, k]) for k in range(poly.shape[1])], 1), u


def speed_profile(
    length: float, vmax: float, amax: float, duration: float | None, fps: float, min_frames: int
) -> tuple[np.ndarray, float]:
    """Arclength s(t) per frame for a rest-to-rest trapezoidal profile (a <= amax, v <= vmax). A
    longer ``duration`` slows the cruise; a shorter one is refused (the caller notes it)."""
    if length < 1e-6:
        n = max(min_frames, int(round((duration or min_frames / fps) * fps)) + 1)
        return np.zeros(n), 0.0
    t_acc = vmax / amax
    if vmax * t_acc >= length:  # triangular profile
        vpeak = math.sqrt(length * amax)
        T_min = 2 * vpeak / amax
    else:
        T_min = 2 * t_acc + (length - vmax * t_acc) / vmax
    T = max(T_min, duration or 0.0, (min_frames - 1) / fps)
    # cruise speed v for total time T with the same acceleration: v^2/a - v T + L = 0
    disc = T * T - 4 * length / amax
    v = (T - math.sqrt(max(disc, 0.0))) / (2 / amax) if disc >= 0 else math.sqrt(length * amax)
    ta = v / amax
    n = int(round(T * fps)) + 1
    t = np.linspace(0, T, n)
    s = np.where(
        t < ta,
        0.5 * amax * t**2,
        np.where(t < T - ta, 0.5 * amax * ta**2 + v * (t - ta), length - 0.5 * amax * np.clip(T - t, 0, None) ** 2),
    )
    return np.clip(s, 0, length), T


def detoured(
    pts: list[np.ndarray], rects, obstacles, target, opts: RefineOptions, notes: list[str]
) -> tuple[np.ndarray, list[int]]:
    """The polyline (M,2) through the waypoints with detours between consecutive ones (only the
    last leg may enter the contact target), and the index in it of each waypoint."""
    poly, at = [pts[0]], [0]
    for i in range(1, len(pts)):
        avoid = obstacles if i == len(pts) - 1 or target is None else rects
        if any(point_in_rect(poly[-1], r) for r in avoid if r[0] == target):
            avoid = obstacles  # already at (or in) the target
        leg = free_path(poly[-1], pts[i], avoid, opts.corner_offset)
        if len(leg) > 2:
            notes.append(f"detour around {sorted({r[0] for r in avoid if segment_hits_rect(poly[-1], pts[i], r)})}")
        poly.extend(leg[1:])
        at.append(len(poly) - 1)
    return np.array(poly), at


def split_at_reversals(poly: np.ndarray, at: list[int], max_turn: float = REVERSAL_DEG) -> list[np.ndarray]:
    """``poly`` split into legs at the waypoints ``at`` where it turns back by more than
    ``max_turn`` degrees (A -> B -> A): a walker stops there and turns on the spot. Consecutive
    legs share that point."""
    cuts = [0]
    for k in at[1:-1]:
        a, b = poly[k] - poly[k - 1], poly[k + 1] - poly[k]
        na, nb = np.linalg.norm(a), np.linalg.norm(b)
        if na > 1e-6 and nb > 1e-6 and np.dot(a, b) / (na * nb) < math.cos(math.radians(max_turn)):
            cuts.append(k)
    cuts.append(len(poly) - 1)
    return [poly[a : b + 1] for a, b in zip(cuts, cuts[1:])] if len(poly) > 1 else [poly]


def smoothed(poly: np.ndarray, obstacles, opts: RefineOptions) -> np.ndarray:
    """Chaikin smoothing of ``poly``, as many iterations (3 down to 0) as keep it clear of the obstacles."""
    for it in (3, 2, 1, 0):
        smooth = chaikin(poly, it)
        dense, _ = resample_polyline(smooth, opts.spacing)
        if not any(point_in_rect(p, r) for p in dense for r in obstacles):
            break
    return smooth


def _direction(path: np.ndarray, end: bool = False) -> float | None:
    """Heading (rad about +Y, 0 = +Z) of a polyline's first (or last) 0.3 m; None if it has no length."""
    d = path - path[-1] if end else path - path[0]
    dist = np.linalg.norm(d, axis=1)
    if dist.max() < 1e-9:
        return None
    far = np.nonzero(dist >= min(0.3, 0.5 * dist.max()))[0]  # the first (last) point 0.3 m along, or halfway
    v = -d[far[-1]] if end else d[far[0]]
    return math.atan2(v[0], v[1])


def _turn_frames(a: float | None, b: float | None, fps: float) -> int:
    """Frames to turn on the spot from heading ``a`` to ``b``: 1.6 s for a half turn, at least 0.5 s."""
    if a is None or b is None:
        return 0
    d = abs((b - a + math.pi) % (2 * math.pi) - math.pi)
    return int(round(max(0.5, d / math.pi * 1.6) * fps))


TURN_RATE_MAX = math.radians(120.0)
"""rad/s: the fastest the plan's facing turns (6 degrees a frame at 20 fps; real walking turns' hips
turn at most about 10 degrees a frame, the corpus' 'turn' clips). A path corner that the tangent
would take faster is spread over more frames: the body turns into the corner before the path does.
At 150 deg/s the sits' hips still turned 13.5-14.1 degrees a frame at their corners, at 120 12.4-12.6
(suite configs; bench/RESULTS.md)."""


def limit_turn_rate(heading: np.ndarray, max_step: float, iterations: int = 2000) -> np.ndarray:
    """``heading`` (N,) (unwrapped, rad) diffused ([1/4, 1/2, 1/4], first and last frames fixed)
    until no frame turns more than ``max_step`` rad from the last: the same net turn, spread over
    more frames where it was fast, gentle stretches hardly changed."""
    h = np.asarray(heading, np.float64).copy()
    for _ in range(iterations):
        if len(h) < 3 or np.abs(np.diff(h)).max() <= max_step:
            break
        fast = np.abs(np.diff(h)) > max_step
        near = np.convolve(fast.astype(float), np.ones(9), "same") > 0  # the fast steps and 4 either side
        inner = near[:-1] | near[1:]  # frames 1..N-2 whose step before or after is near a fast one
        h[1:-1] = np.where(inner, 0.25 * h[:-2] + 0.5 * h[1:-1] + 0.25 * h[2:], h[1:-1])
    return h


def path_heading(xz: np.ndarray, start: float) -> np.ndarray:
    """Heading per frame along the motion of ``xz`` (N,2), held where the root stands still (from
    ``start`` before it first moves)."""
    d = np.gradient(xz, axis=0) if len(xz) > 1 else np.zeros_like(xz)
    moving = np.linalg.norm(d, axis=1) > 1e-4
    heading = np.full(len(xz), float(start))
    heading[moving] = np.arctan2(d[moving, 0], d[moving, 1])
    for k in range(1, len(heading)):
        if not moving[k]:
            heading[k] = heading[k - 1]
    return np.unwrap(heading)


def _to_front_edge(obj, p: np.ndarray) -> float | None:
    """Distance from ``p`` (x, z) along a seat's front direction to its footprint's edge (negative
    when ``p`` is in front of it); None for objects without a front."""
    if obj is None or obj.front is None:
        return None
    f = np.asarray(obj.front, float) / np.linalg.norm(obj.front)
    lo, hi = np.array(obj.aabb_min)[[0, 2]], np.array(obj.aabb_max)[[0, 2]]
    axis = np.abs(f) > 1e-9
    return float(np.min((np.where(f > 0, hi, lo) - p)[axis] / f[axis]))


def seat_point(obj, end: np.ndarray, notes: list[str]) -> np.ndarray:
    """Where a sit on ``obj`` ends (x, z): ``end``, brought forward to :data:`SEAT_DEPTH` behind the
    seat's front edge when it lies deeper (at a sofa's centre the stop before sitting, where the
    feet stand, was inside its base)."""
    to_edge = _to_front_edge(obj, end)
    if to_edge is None or to_edge <= SEAT_DEPTH:
        return end
    notes.append(f"sits {to_edge - SEAT_DEPTH:.2f} m nearer the front of '{obj.name}' (its seat is deep)")
    return end + np.asarray(obj.front, float) / np.linalg.norm(obj.front) * (to_edge - SEAT_DEPTH)


def sit_back(obj, end: np.ndarray) -> float:
    """How far in front of the seat point ``end`` a sit stops walking (then turns and sits back onto
    it): :data:`SIT_BACK`, or more so that the walker stands :data:`SIT_CLEAR` in front of the
    seat's edge (toes that reach over a sofa's front go into its base)."""
    to_edge = _to_front_edge(obj, end)
    return SIT_BACK if to_edge is None else max(SIT_BACK, to_edge + SIT_CLEAR)


def refine(plan: Plan, scene: SceneDescription, opts: RefineOptions | None = None) -> Trajectory:
    """Turn a validated plan into a per-frame, collision-free root trajectory."""
    opts = opts or RefineOptions()
    notes = list(plan.notes)
    target = plan.contact_object("feet_on_top", "pelvis_on_seat", "jump_over", "start_on_top")
    rects = inflated_rects(scene, opts.body_radius)
    obstacles = [r for r in rects if r[0] != target]
    wps = plan.waypoints
    pts = [np.array([w.x, w.z]) for w in wps]
    if plan.gait == "sit" and target is not None:
        pts[-1] = seat_point(scene.find(target), pts[-1], notes)
    start = np.array(scene.start, float)
    if plan.contact_kind("start_on_top"):  # the motion starts on the object's top, where the plan puts it
        notes.append(f"starts standing on the top of {target} (the human's start position is not used)")
    elif np.linalg.norm(pts[0] - start) > 1e-3:
        pts.insert(0, start)
        wps = [type(wps[0])(0.0, *scene.start)] + list(wps)
        notes.append("prepended the human's start position")
    for i, (w, p) in enumerate(zip(wps, pts)):
        for r in obstacles:
            if point_in_rect(p, r):
                raise PlanError(
                    f"waypoint {i} ({p[0]:.2f}, {p[1]:.2f}) lies inside object '{r[0]}' (inflated by "
                    f"{opts.body_radius} m); move it outside or plan a contact on that object"
                )
    poly, at = detoured(pts, rects, obstacles, target, opts, notes)
    paths = [smoothed(leg, obstacles, opts) for leg in split_at_reversals(poly, at)]
    if len(paths) > 1:  # a path that turns back stops there and turns on the spot
        notes.append(f"stops and turns on the spot at {len(paths) - 1} reversal(s) of the path")
    lengths = [float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) for p in paths]
    length = sum(lengths)
    vmax, amax = GAITS.get(plan.gait, GAITS["walk"])
    if plan.speed is not None:  # a manner's pace ("slowly"), reached with the gait's acceleration bound
        vmax = plan.speed
    turns = [_turn_frames(_direction(a, end=True), _direction(b), scene.fps) for a, b in zip(paths, paths[1:])]
    duration = None if plan.frames is None else (plan.frames - 1) / scene.fps
    t_min = sum(lg / vmax + vmax / amax for lg in lengths) + sum(turns) / scene.fps  # rest-to-rest trapezoids
    if t_min * scene.fps + 1 > opts.max_frames:
        raise PlanError(
            f"the plan covers {length:.1f} m, which takes {t_min:.0f} s at {plan.gait} speed; the "
            f"limit is {opts.max_frames} frames ({opts.max_frames / scene.fps:g} s at "
            f"{scene.fps:g} fps): ask for a shorter motion"
        )
    if not all(np.all(np.abs(p) <= WORLD_LIMIT) for p in paths):
        raise PlanError(f"the planned path leaves the +-{WORLD_LIMIT:g} m world; keep positions within it")
    sit = plan.gait == "sit"
    if sit and duration is not None:
        duration = max(duration - (SIT_TURN_FRAMES + SIT_FRAMES) / scene.fps, 0.5)
    if duration is not None:  # the legs share the time the turns leave, by length
        duration = max(duration - sum(turns) / scene.fps, 0.5)
    xz, s, heading, offset = [], [], [], 0.0
    for j, (path_j, len_j) in enumerate(zip(paths, lengths)):
        last = j == len(paths) - 1
        walk = (
            max(0.0, len_j - sit_back(scene.find(target), pts[-1])) if sit and last else len_j
        )  # a stop in front of the seat
        share = None if duration is None else duration * (len_j / length if length > 1e-9 else 1.0 / len(paths))
        s_j, _ = speed_profile(walk, vmax, amax, share, scene.fps, opts.min_frames if len(paths) == 1 else 2)
        if sit and last:  # then turns around on the spot and sits down, moving back onto the seat
            u = _smoothstep(np.linspace(0.0, 1.0, SIT_FRAMES + 1)[1:])
            s_j = np.concatenate([s_j, np.full(SIT_TURN_FRAMES, s_j[-1]), s_j[-1] + u * (len_j - s_j[-1])])
        dense, s_of = resample_polyline(path_j, opts.spacing / 2)
        xz_j = np.stack([np.interp(s_j, s_of, dense[:, 0]), np.interp(s_j, s_of, dense[:, 1])], 1)
        h_j = path_heading(xz_j, heading[-1][-1] if heading else scene.heading)
        if heading:  # turn on the spot from the last leg's heading to this one's
            k = turns[j - 1]
            d = (h_j[0] - heading[-1][-1] + math.pi) % (2 * math.pi) - math.pi
            u = _smoothstep(np.linspace(0.0, 1.0, k + 2)[1:-1])
            xz.append(np.repeat(xz[-1][-1:], k, 0))
            s.append(np.full(k, offset))
            heading.append(heading[-1][-1] + d * u)
        xz.append(xz_j)
        s.append(offset + s_j)
        heading.append(h_j)
        offset += len_j
    xz, s, heading = np.concatenate(xz), np.concatenate(s), np.unwrap(np.concatenate(heading))
    heading = limit_turn_rate(heading, TURN_RATE_MAX / scene.fps)
    if len(s) > opts.max_frames:
        raise PlanError(
            f"the plan needs {len(s)} frames ({len(s) / scene.fps:.1f} s); the limit is "
            f"{opts.max_frames} frames: ask for a shorter motion"
        )
    if duration is not None and abs((len(s) - 1) / scene.fps - (plan.frames - 1) / scene.fps) > 0.5 / scene.fps:
        notes.append(
            f"the plan's {plan.frames} frames are too few for {length:.2f} m at <= {vmax} m/s; using {len(s)} frames"
        )
    if plan.facing == "backward":  # walking backwards: the body faces against the path
        heading = heading + np.pi
    phase = {"move": 0}
    if plan.turn_deg:  # an explicit turn at the end, in place: hold the end position while turning
        turn = math.radians(plan.turn_deg)
        n_turn = int(round(max(1.0, abs(plan.turn_deg) / 180 * 1.6) * scene.fps))
        moving_path = length > 1e-3
        if moving_path:
            xz = np.concatenate([xz, np.repeat(xz[-1:], n_turn, 0)])
            s = np.concatenate([s, np.full(n_turn, s[-1])])
            heading = np.concatenate([heading, np.full(n_turn, heading[-1])])
        k0 = max(0, len(heading) - n_turn)
        phase["turn"] = k0
        u = np.linspace(0, 1, len(heading) - k0)
        heading[k0:] += turn * (3 * u**2 - 2 * u**3)
        xz = np.concatenate([xz, np.repeat(xz[-1:], TURN_HOLD_FRAMES, 0)])  # then stands, facing the new way
        s = np.concatenate([s, np.full(TURN_HOLD_FRAMES, s[-1])])
        heading = np.concatenate([heading, np.full(TURN_HOLD_FRAMES, heading[-1])])
        notes.append(f"turns {plan.turn_deg:+.0f} deg at the end")
        if len(heading) > opts.max_frames:
            raise PlanError(
                f"the plan needs {len(heading)} frames with its final turn; the limit is "
                f"{opts.max_frames} frames: ask for a shorter motion"
            )
    if sit:  # turn around in place, then keep the back to the seat while going down onto it
        k0 = len(heading) - SIT_FRAMES - SIT_TURN_FRAMES  # (backing up to the seat already shows it the back:
        phase["sit"] = max(
            0, k0 + SIT_TURN_FRAMES
        )  # after the turn: the sit captures do not turn (a sit-prompted turn swivelled the hips 67 deg in a frame)
        heading[k0:] = heading[k0 - 1] if k0 > 0 else heading[0]  # a still pause instead of the turn)
        about = 0.0 if plan.facing == "backward" else np.pi
        heading[k0 : k0 + SIT_TURN_FRAMES] += about * _smoothstep(np.linspace(0.0, 1.0, SIT_TURN_FRAMES))
        heading[k0 + SIT_TURN_FRAMES :] += about
        if len(heading) > opts.max_frames:
            raise PlanError(
                f"the plan needs {len(heading)} frames with its turn and sit-down; the limit is "
                f"{opts.max_frames} frames: ask for a shorter motion"
            )
    y, known = vertical_profile(plan, scene, xz, s, length, target)
    if plan.gait in ("jump", "step") and known.any():  # the last steps before the take-off / step up
        phase[plan.gait] = max(0, int(np.argmax(known)) - STAGE_LEAD_FRAMES)
    pelvis = np.stack([xz[:, 0], y, xz[:, 1]], 1)
    if sit:
        phase["stand_up"] = len(pelvis) + SIT_HOLD_FRAMES
        stand_at = pelvis[max(0, len(pelvis) - SIT_FRAMES - SIT_TURN_FRAMES)]  # where the feet stand
        pelvis, heading, known = seated_ending(pelvis, heading, known, stand_at, plan.stand_up)
        if plan.stand_up:
            notes.append(f"sits {SIT_HOLD_FRAMES / scene.fps:g} s, then stands up")
        if len(pelvis) > opts.max_frames:
            raise PlanError(
                f"the plan needs {len(pelvis)} frames with its sit; the limit is {opts.max_frames} "
                f"frames: ask for a shorter motion"
            )
    return Trajectory(pelvis, heading, scene.fps, plan, known, notes, stage_frames(plan, phase, len(pelvis)))


def stage_frames(plan: Plan, phase: dict[str, int], frames: int) -> list[tuple[int, str]]:
    """(first frame, prompt) of each of ``plan.stages`` from the frames where refine put each
    phase (``phase`` {action: frame}); a stage whose phase this trajectory lacks is left out,
    and so is one that starts no later than the one before it. No stages: []."""
    out = []
    for st in plan.stages:
        k = phase.get(st.action)
        if k is None or k >= frames or (out and k <= out[-1][0]):
            continue
        out.append((0 if not out else int(k), st.prompt))
    return out if len(out) > 1 else []


def seated_ending(
    pelvis: np.ndarray, heading: np.ndarray, known: np.ndarray, stand_at: np.ndarray, stand_up: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A sit's end: seated and still for :data:`SIT_HOLD_FRAMES`, then, with ``stand_up``, the
    pelvis forward over the feet and up to ``stand_at`` (the standing pelvis where the sit-down
    began) over :data:`STAND_UP_FRAMES` and still for :data:`STAND_HOLD_FRAMES`. Pelvis (N,3),
    heading (N,), height known (N,) in; the longer ones out, every added frame's height known."""
    seat = pelvis[-1]
    parts = [pelvis, np.repeat(seat[None], SIT_HOLD_FRAMES, 0)]
    if stand_up:
        up = _smoothstep(np.linspace(0.0, 1.0, STAND_UP_FRAMES + 1)[1:])
        forward = _smoothstep(np.clip(np.linspace(0.0, 1.6, STAND_UP_FRAMES + 1)[1:], 0, 1))  # over the feet first
        rise = seat + (stand_at - seat) * np.stack([forward, up, forward], 1)
        parts += [rise, np.repeat(stand_at[None], STAND_HOLD_FRAMES, 0)]
    out = np.concatenate(parts)
    added = len(out) - len(pelvis)
    return out, np.concatenate([heading, np.full(added, heading[-1])]), np.concatenate([known, np.ones(added, bool)])


# a step down: the pelvis starts down this many frames before the edge and is down after these
DOWN_LEAD_FRAMES, DOWN_FRAMES = 4, 10
JUMP_DOWN_RISE = 0.15  # m: a jump down rises this much above the straight way down at its middle


def vertical_profile(plan: Plan, scene: SceneDescription, xz, s, length, target):
    """Pelvis height per frame: standing height, or a jump arc / step / sit onto ``target``."""
    h0 = scene.pelvis_height
    y = np.full(len(s), h0)
    known = np.zeros(len(s), bool)
    obj = scene.find(target) if target else None
    if obj is None:
        return y, known
    top = obj.support_height  # the seat of a chair, the top of a box (not the backrest)
    # where the path enters the object's footprint (grown by a foot length)
    x0, z0 = obj.aabb_min[0] - 0.1, obj.aabb_min[2] - 0.1
    x1, z1 = obj.aabb_max[0] + 0.1, obj.aabb_max[2] + 0.1
    inside = (xz[:, 0] > x0) & (xz[:, 0] < x1) & (xz[:, 1] > z0) & (xz[:, 1] < z1)
    k_in = int(np.argmax(inside)) if inside.any() else len(s) - 1
    if plan.gait == "jump" and plan.contact_kind("jump_over"):  # over it, back to the floor
        k_out = len(s) - 1 - int(np.argmax(inside[::-1])) if inside.any() else k_in
        k0 = int(np.searchsorted(s, max(0.0, s[k_in] - OVER_TAKE_OFF)))
        k1 = min(len(s) - 1, int(np.searchsorted(s, s[k_out] + OVER_LANDING)))
        u = np.linspace(0, 1, k1 - k0 + 1)
        rise = max(OVER_RISE, top + OVER_TUCK - h0)  # the pelvis high enough for tucked feet to clear the top
        y[k0 : k1 + 1] = h0 + 4 * rise * u * (1 - u)
        dip, settle = max(0, k0 - 4), min(len(s), k1 + 7)
        y[dip:k0] = h0 - 0.12 * np.sin(np.linspace(0, np.pi / 2, k0 - dip))  # the crouch before take-off
        y[k1 + 1 : settle] = h0 - 0.1 * np.sin(np.linspace(np.pi, 0, settle - k1 - 1))  # ... and on landing
        known[dip:settle] = True
    elif plan.contact_kind("start_on_top"):  # down off the top: a step, or a jump (up a little, then down)
        k_out = int(np.argmax(~inside)) if not inside.all() else len(s) - 1  # the first frame past the edge
        k0 = max(0, k_out - DOWN_LEAD_FRAMES)
        k1 = min(len(s) - 1, k_out + DOWN_FRAMES)
        y[:k0] = h0 + top
        u = np.linspace(0, 1, k1 - k0 + 1)
        y[k0 : k1 + 1] = h0 + top * (1 - (3 * u**2 - 2 * u**3))
        if plan.gait == "jump":
            y[k0 : k1 + 1] += JUMP_DOWN_RISE * 4 * u * (1 - u)
            dip, settle = max(0, k0 - 4), min(len(s), k1 + 7)
            y[dip:k0] = h0 + top - 0.12 * np.sin(np.linspace(0, np.pi / 2, k0 - dip))  # the crouch before take-off
            y[k1 + 1 : settle] = h0 - 0.12 * np.sin(np.linspace(np.pi, 0, settle - k1 - 1))  # ... and on landing
            k1 = settle - 1
        known[: k1 + 1] = True
    elif plan.gait == "jump":
        k0 = int(np.searchsorted(s, max(0.0, s[k_in] - 0.6)))  # take-off 0.6 m before the edge
        k1 = min(len(s) - 1, k_in + max(2, (k_in - k0) // 2))
        u = np.linspace(0, 1, k1 - k0 + 1)
        y[k0 : k1 + 1] = h0 + top * u + 1.2 * u * (1 - u)  # a parabola 30 cm above the straight rise
        y[k1:] = h0 + top
        dip = max(0, k0 - 4)
        y[dip:k0] = h0 - 0.12 * np.sin(np.linspace(0, np.pi / 2, k0 - dip))
        known[dip:] = True
    elif plan.gait == "step":
        k0 = int(np.searchsorted(s, max(0.0, s[k_in] - 0.3)))
        k1 = min(len(s) - 1, k_in + 6)
        u = np.linspace(0, 1, k1 - k0 + 1)
        y[k0 : k1 + 1] = h0 + top * (3 * u**2 - 2 * u**3)
        y[k1:] = h0 + top
        known[k0:] = True
    elif plan.gait == "sit":
        seat = top + scene.seat_offset  # the pelvis joint sits this far above the seat surface
        n = len(s)
        k0 = max(0, n - SIT_FRAMES)
        y[k0:] = h0 + (seat - h0) * _smoothstep(np.linspace(0, 1, n - k0))
        known[k0:] = True
    return y, known
