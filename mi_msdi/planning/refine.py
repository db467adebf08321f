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
    "walk": (1.2, 1.0), "run": (3.0, 2.5), "jump": (1.0, 1.0), "step": (0.9, 0.8), "sit": (0.9, 0.8),
    "stand": (1.0, 1.0), "turn": (1.0, 1.0), "other": (1.0, 1.0)}


SIT_BACK = 0.4  # m: a sit stops this far before the seat's centre and goes back onto it while sitting down
SIT_TURN_FRAMES = 20  # the turn on the spot before sitting down
SIT_FRAMES = 25  # the sit-down itself (the pelvis goes back and down onto the seat)


def _smoothstep(u):
    return 3 * u ** 2 - 2 * u ** 3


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

    @property
    def frames(self) -> int:
        return len(self.pelvis)

    def to_json(self) -> dict:
        return {"fps": self.fps, "frames": self.frames, "pelvis": np.round(self.pelvis, 4).tolist(),
                "heading": np.round(self.heading, 4).tolist(), "height_known": self.height_known.tolist(),
                "plan": self.plan.to_json(), "notes": self.notes}


# --------------------------------------------------------------------------------------------
# geometry
# --------------------------------------------------------------------------------------------

def inflated_rects(scene: SceneDescription, radius: float, skip: set[str] = frozenset()) -> list[tuple]:
    """(name, x0, z0, x1, z1) of every object's footprint grown by ``radius``."""
    return [(o.name, o.aabb_min[0] - radius, o.aabb_min[2] - radius, o.aabb_max[0] + radius, o.aabb_max[2] + radius)
            for o in scene.objects if o.name not in skip]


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
        raise PlanError(f"no collision-free path from {a.round(2).tolist()} to {b.round(2).tolist()} around the objects")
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


def speed_profile(length: float, vmax: float, amax: float, duration: float | None, fps: float,
                  min_frames: int) -> tuple[np.ndarray, float]:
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
    s = np.where(t < ta, 0.5 * amax * t ** 2,
                 np.where(t < T - ta, 0.5 * amax * ta ** 2 + v * (t - ta),
                          length - 0.5 * amax * np.clip(T - t, 0, None) ** 2))
    return np.clip(s, 0, length), T


def refine(plan: Plan, scene: SceneDescription, opts: RefineOptions | None = None) -> Trajectory:
    """Turn a validated plan into a per-frame, collision-free root trajectory."""
    opts = opts or RefineOptions()
    notes = list(plan.notes)
    target = next((c.object for c in plan.contacts if c.kind in ("feet_on_top", "pelvis_on_seat")), None)
    rects = inflated_rects(scene, opts.body_radius)
    obstacles = [r for r in rects if r[0] != target]
    wps = plan.waypoints
    pts = [np.array([w.x, w.z]) for w in wps]
    start = np.array(scene.start, float)
    if np.linalg.norm(pts[0] - start) > 1e-3:
        pts.insert(0, start)
        wps = [type(wps[0])(0.0, *scene.start)] + list(wps)
        notes.append("prepended the human's start position")
    for i, (w, p) in enumerate(zip(wps, pts)):
        for r in obstacles:
            if point_in_rect(p, r):
                raise PlanError(f"waypoint {i} ({p[0]:.2f}, {p[1]:.2f}) lies inside object '{r[0]}' (inflated by "
                                f"{opts.body_radius} m); move it outside or plan a contact on that object")
    # detours between consecutive waypoints; only the last leg may enter the contact target
    poly = [pts[0]]
    for i in range(1, len(pts)):
        avoid = obstacles if i == len(pts) - 1 or target is None else rects
        if any(point_in_rect(poly[-1], r) for r in avoid if r[0] == target):
            avoid = obstacles  # already at (or in) the target
        leg = free_path(poly[-1], pts[i], avoid, opts.corner_offset)
        if len(leg) > 2:
            notes.append(f"detour around {sorted({r[0] for r in avoid if segment_hits_rect(poly[-1], pts[i], r)})}")
        poly.extend(leg[1:])
    poly = np.array(poly)
    # smoothing that keeps clear of the obstacles
    for it in (3, 2, 1, 0):
        smooth = chaikin(poly, it)
        dense, _ = resample_polyline(smooth, opts.spacing)
        if not any(point_in_rect(p, r) for p in dense for r in obstacles):
            break
    length = float(np.linalg.norm(np.diff(smooth, axis=0), axis=1).sum())
    vmax, amax = GAITS.get(plan.gait, GAITS["walk"])
    duration = None if plan.frames is None else (plan.frames - 1) / scene.fps
    t_min = length / vmax + vmax / amax  # a rest-to-rest trapezoid takes at least this long
    if t_min * scene.fps + 1 > opts.max_frames:
        raise PlanError(f"the plan covers {length:.1f} m, which takes {t_min:.0f} s at {plan.gait} speed; the "
                        f"limit is {opts.max_frames} frames ({opts.max_frames / scene.fps:g} s at "
                        f"{scene.fps:g} fps): ask for a shorter motion")
    if not np.all(np.abs(smooth) <= WORLD_LIMIT):
        raise PlanError(f"the planned path leaves the +-{WORLD_LIMIT:g} m world; keep positions within it")
    path, s_of = resample_polyline(smooth, opts.spacing / 2)
    sit = plan.gait == "sit"
    walk = max(0.0, length - SIT_BACK) if sit else length  # a sit walks to a stop in front of the seat
    if sit and duration is not None:
        duration = max(duration - (SIT_TURN_FRAMES + SIT_FRAMES) / scene.fps, 0.5)
    s, T = speed_profile(walk, vmax, amax, duration, scene.fps, opts.min_frames)
    if len(s) > opts.max_frames:
        raise PlanError(f"the plan needs {len(s)} frames ({T:.1f} s); the limit is {opts.max_frames} frames: "
                        "ask for a shorter motion")
    if duration is not None and abs(T - duration) > 0.5 / scene.fps:
        notes.append(f"the plan's {plan.frames} frames are too few for {length:.2f} m at <= {vmax} m/s; "
                     f"using {len(s)} frames")
    if sit:  # then turns around on the spot and sits down, moving back onto the seat
        u = _smoothstep(np.linspace(0.0, 1.0, SIT_FRAMES + 1)[1:])
        s = np.concatenate([s, np.full(SIT_TURN_FRAMES, s[-1]), s[-1] + u * (length - s[-1])])
    xz = np.stack([np.interp(s, s_of, path[:, 0]), np.interp(s, s_of, path[:, 1])], 1)
    # heading: along the motion, held where the root stands still
    d = np.gradient(xz, axis=0)
    sp = np.linalg.norm(d, axis=1)
    heading = np.full(len(xz), scene.heading)
    moving = sp > 1e-4
    heading[moving] = np.arctan2(d[moving, 0], d[moving, 1])
    for k in range(1, len(heading)):
        if not moving[k]:
            heading[k] = heading[k - 1]
    heading = np.unwrap(heading)
    if plan.facing == "backward":  # walking backwards: the body faces against the path
        heading = heading + np.pi
    if plan.turn_deg:  # an explicit turn at the end, in place: hold the end position while turning
        turn = math.radians(plan.turn_deg)
        n_turn = int(round(max(1.0, abs(plan.turn_deg) / 180 * 1.6) * scene.fps))
        moving_path = length > 1e-3
        if moving_path:
            xz = np.concatenate([xz, np.repeat(xz[-1:], n_turn, 0)])
            s = np.concatenate([s, np.full(n_turn, s[-1])])
            heading = np.concatenate([heading, np.full(n_turn, heading[-1])])
        k0 = max(0, len(heading) - n_turn)
        u = np.linspace(0, 1, len(heading) - k0)
        heading[k0:] += turn * (3 * u ** 2 - 2 * u ** 3)
        notes.append(f"turns {plan.turn_deg:+.0f} deg at the end")
        if len(heading) > opts.max_frames:
            raise PlanError(f"the plan needs {len(heading)} frames with its final turn; the limit is "
                            f"{opts.max_frames} frames: ask for a shorter motion")
    if sit:  # turn around in place, then keep the back to the seat while going down onto it
        k0 = len(heading) - SIT_FRAMES - SIT_TURN_FRAMES
        heading[k0:] = heading[k0 - 1] if k0 > 0 else heading[0]
        heading[k0:k0 + SIT_TURN_FRAMES] += np.pi * _smoothstep(np.linspace(0.0, 1.0, SIT_TURN_FRAMES))
        heading[k0 + SIT_TURN_FRAMES:] += np.pi
        if len(heading) > opts.max_frames:
            raise PlanError(f"the plan needs {len(heading)} frames with its turn and sit-down; the limit is "
                            f"{opts.max_frames} frames: ask for a shorter motion")
    y, known = vertical_profile(plan, scene, xz, s, length, target)
    pelvis = np.stack([xz[:, 0], y, xz[:, 1]], 1)
    return Trajectory(pelvis, heading, scene.fps, plan, known, notes)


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
    if plan.gait == "jump":
        k0 = int(np.searchsorted(s, max(0.0, s[k_in] - 0.6)))  # take-off 0.6 m before the edge
        k1 = min(len(s) - 1, k_in + max(2, (k_in - k0) // 2))
        u = np.linspace(0, 1, k1 - k0 + 1)
        y[k0:k1 + 1] = h0 + top * u + 1.2 * u * (1 - u)  # a parabola 30 cm above the straight rise
        y[k1:] = h0 + top
        dip = max(0, k0 - 4)
        y[dip:k0] = h0 - 0.12 * np.sin(np.linspace(0, np.pi / 2, k0 - dip))
        known[dip:] = True
    elif plan.gait == "step":
        k0 = int(np.searchsorted(s, max(0.0, s[k_in] - 0.3)))
        k1 = min(len(s) - 1, k_in + 6)
        u = np.linspace(0, 1, k1 - k0 + 1)
        y[k0:k1 + 1] = h0 + top * (3 * u ** 2 - 2 * u ** 3)
        y[k1:] = h0 + top
        known[k0:] = True
    elif plan.gait == "sit":
        seat = top + scene.seat_offset  # the pelvis joint sits this far above the seat surface
        n = len(s)
        k0 = max(0, n - SIT_FRAMES)
        y[k0:] = h0 + (seat - h0) * _smoothstep(np.linspace(0, 1, n - k0))
        known[k0:] = True
    return y, known
