"""Metrics of a generated result (``metrics.json`` of ``mi-msdi generate``, and ``mi-msdi eval``).

The paper's: Pose Variation (temporal std of the pose vector), Trajectory Length (root path
length), Optical-Flow Score (mean flow magnitude over the rendered views, Horn-Schunck on the
sRGB luminance); Plausibility as the paper judges it: the KL divergence of each frame's pose
posterior to N(0, I) under a VPoser-layout pose VAE (:mod:`mi_msdi.metrics.vposer`, independent
of the motion prior; mean over frames, lower = more plausible); the motion prior's own denoising
error (``prior_denoising_error``, what MSDS lowers); penetration (max depth, % frames over 1 cm),
foot skating, jerk, trajectory error to the plan, ground contact (floating frames).
"""

from __future__ import annotations

import numpy as np
import torch
from scipy import ndimage
from scipy.spatial import cKDTree

from ..body.motion import body_inputs, joint_positions
from . import motion as M


def penetration_depth(human_pts: np.ndarray, human_normals: np.ndarray, obj_pts: np.ndarray) -> float:
    """Largest depth (m) of object surface points inside the human (n·(h − o) at the nearest
    human point), for metrics."""
    if len(obj_pts) == 0:
        return 0.0
    tree = cKDTree(human_pts)
    d, idx = tree.query(obj_pts, k=1)
    s = (human_normals[idx] * (human_pts[idx] - obj_pts)).sum(-1)
    near = d < 0.15  # the nearest-point sign test is meaningful near the surface only
    return float(np.clip(s[near], 0, None).max()) if near.any() else 0.0


def horn_schunck(
    a: np.ndarray, b: np.ndarray, alpha: float = 1.0, iterations: int = 30
) -> tuple[np.ndarray, np.ndarray]:
    """Dense optical flow (u, v) in pixels from grey image a to b (Horn & Schunck 1981)."""
    a = a.astype(np.float64)
    b = b.astype(np.float64)
    kx = np.array([[-1, 1], [-1, 1]]) * 0.25
    ky = np.array([[-1, -1], [1, 1]]) * 0.25
    Ix = ndimage.convolve(a, kx) + ndimage.convolve(b, kx)
    Iy = ndimage.convolve(a, ky) + ndimage.convolve(b, ky)
    It = ndimage.convolve(b - a, np.full((2, 2), 0.25))
    avg = np.array([[1, 2, 1], [2, 0, 2], [1, 2, 1]]) / 12.0
    u = np.zeros_like(a)
    v = np.zeros_like(a)
    for _ in range(iterations):
        ub, vb = ndimage.convolve(u, avg), ndimage.convolve(v, avg)
        d = (Ix * ub + Iy * vb + It) / (alpha**2 + Ix**2 + Iy**2)
        u, v = ub - Ix * d, vb - Iy * d
    return u, v


def optical_flow_score(views: list[list[np.ndarray]], size: int = 128) -> float:
    """Mean flow magnitude (pixels per frame at ``size``²) over consecutive frames of all views."""
    from ..render.images import linear_to_srgb

    mags = []
    for frames in views:
        prev = None
        for img in frames:
            g = linear_to_srgb(np.asarray(img)[..., :3]) @ np.array([0.2126, 0.7152, 0.0722])
            step = max(1, g.shape[0] // size)
            g = g[::step, ::step] * 255.0
            if prev is not None:
                u, v = horn_schunck(prev, g)
                mags.append(float(np.sqrt(u**2 + v**2).mean()))
            prev = g
    return float(np.mean(mags)) if mags else 0.0


def plausibility(X: torch.Tensor, judge) -> dict:
    """The paper's plausibility: per-frame KL of the body pose under the VPoser-layout ``judge``;
    mean (``plausibility``) and the worst frame (``plausibility_max``)."""
    from .vposer import pose_kl

    kl = pose_kl(X, judge)
    return {"plausibility": float(kl.mean()), "plausibility_max": float(kl.max())}


@torch.no_grad()
def prior_denoising_error(X: torch.Tensor, body, prior, t: int = 200, seed: int = 0) -> float:
    """Mean denoising error of the motion prior on windows of X (normalised MSE of its features at
    timestep t; the features are invariant to where the window is and which way it faces). MSDS
    optimises against this prior, so this is not an independent judge (see :func:`plausibility`)."""
    win = prior.window
    starts = list(range(0, max(1, len(X) - win + 1), max(1, win // 2))) if len(X) >= win else [0]
    g = torch.Generator().manual_seed(seed)
    errs = []
    emb = prior.embed(["a person walks forward"])  # a neutral condition; guidance 1 = conditional only
    for s in starts:
        x = prior.features(X[s : s + win], body)[None]
        tt = torch.tensor([t])
        noise = torch.randn(x.shape, generator=g)
        x0 = prior.denoise(prior.schedule.q_sample(x, tt, noise), tt, emb, guidance=1.0)
        errs.append(float(((x0 - x) ** 2).mean()))
    return float(np.mean(errs))


@torch.no_grad()
def penetration(X: torch.Tensor, body, objects, points: int = 4000) -> tuple[float, float]:
    """(max depth in m, fraction of frames deeper than 1 cm) of object surface points inside the
    human, from a vertex subset with skinned normals."""

    if not objects:
        return 0.0, 0.0
    rv = body.rest_vertices()
    idx = torch.from_numpy(np.sort(np.random.default_rng(0).choice(len(rv), min(points, len(rv)), replace=False)))
    depths = np.zeros(len(X))
    inputs = body_inputs(X)
    for obj in objects:
        pts, _ = obj.surface_points(8000)
        lo, hi = obj.aabb
        for f0 in range(0, len(X), 32):
            hp, hn = body.surface_points(*(a[f0 : f0 + 32] for a in inputs), idx)
            for i in range(len(hp)):
                h = hp[i].numpy()
                box_lo, box_hi = np.maximum(h.min(0), lo), np.minimum(h.max(0), hi)
                if np.any(box_lo >= box_hi):
                    continue
                inside = np.all((pts >= box_lo) & (pts <= box_hi), axis=1)
                depths[f0 + i] = max(depths[f0 + i], penetration_depth(h, hn[i].numpy(), pts[inside]))
    return float(depths.max()), float((depths > 0.01).mean())


@torch.no_grad()
def object_depth(obj, points: np.ndarray) -> np.ndarray:
    """How deep (M,) points (M,3) are inside an object (m; <= 0 outside): for a mesh, minus its
    exact signed distance (libigl, fast winding number: a mesh of overlapping closed parts is
    inside wherever any part is); for a Gaussians-only object, the depth behind the nearest of
    20,000 surface points along its outward normal, for points within 15 cm of it (the sign test
    holds near the surface only; near edges it can read a point above a top as inside)."""
    if len(points) == 0:
        return np.zeros(0)
    if obj.mesh is not None:
        import igl

        d = igl.signed_distance(
            np.asarray(points, np.float64),
            np.asarray(obj.mesh.vertices, np.float64),
            np.asarray(obj.mesh.faces, np.int64),
            sign_type=igl.SIGNED_DISTANCE_TYPE_FAST_WINDING_NUMBER,
        )[0]
        return -d
    pts, nrm = obj.surface_points(20000)
    dist, k = cKDTree(pts).query(points)
    depth = -((points - pts[k]) * nrm[k]).sum(-1)  # > 0: behind the nearest surface point, inside
    return np.where(dist < 0.15, depth, -dist)


def body_penetration(X: torch.Tensor, body, objects, points: int | None = None, every: int = 1) -> dict[str, float]:
    """Penetration over body *vertices* (all of them, or a fixed subset of ``points``; every
    ``every``-th frame): the deepest vertex below the floor (m), the deepest vertex inside any
    object (m, :func:`object_depth`), and per object by name (``object_penetration``: its deepest
    vertex, m, and the share of the frames with a vertex more than 2 cm inside it). Every vertex of
    every frame by default: a 3,000-vertex subset of every second frame read 0 for a foot 3.8 cm
    into a box's edge for one frame."""
    rv = body.rest_vertices()
    n = len(rv) if points is None else min(points, len(rv))
    idx = torch.from_numpy(np.sort(np.random.default_rng(0).choice(len(rv), n, replace=False)))
    frames = torch.arange(0, len(X), max(1, every))
    verts = body.posed_points(*(a[frames] for a in body_inputs(X)), idx)
    verts = verts.numpy()
    out = {"floor_penetration_max": float(np.clip(-verts[..., 1], 0, None).max()), "object_penetration_max": 0.0}
    per = {}
    for obj in objects:
        per[obj.name] = {"max": 0.0, "frames_over_2cm": 0.0}
        lo, hi = obj.aabb
        near = np.all((verts > lo - 0.01) & (verts < hi + 0.01), axis=-1)  # (F,M)
        if not near.any():
            continue
        depth = np.full(near.shape, -1.0)
        depth[near] = object_depth(obj, verts[near])
        deepest = depth.max(1)  # (F,) the deepest vertex of each frame
        per[obj.name] = {"max": float(max(0.0, deepest.max())), "frames_over_2cm": float((deepest > 0.02).mean())}
        out["object_penetration_max"] = max(out["object_penetration_max"], per[obj.name]["max"])
    out["object_penetration"] = per
    return out


@torch.no_grad()
def contact_figures(X: torch.Tensor, body, traj, objects) -> dict[str, float]:
    """How well the end pose (a sit that stands up: its last seated pose) meets the plan's contact on an object: for feet on top, the height of
    the lowest sole vertex above the support surface (m; the target is 0) and whether the feet are
    over the footprint; for sitting, ``pelvis_above_seat`` (the pelvis *joint* above the seat
    surface), ``seat_gap`` (the same less the body's seated pelvis offset,
    :meth:`BodyModel.seat_offset`: 0 when the buttocks rest on the seat, negative when they go
    through it) and, read off the end pose's own vertices over the seat's footprint,
    ``pelvis_surface_above_seat`` (the lowest vertex skinned mostly by the pelvis: the buttocks)
    and ``seated_surface_above_seat`` (the lowest of the pelvis and thighs: what rests on the
    seat; 0 = resting on it, negative = through it).

    The pelvis joint of an SMPL-family body sits about 9 cm above its hip joints (SMPL's rest
    joints: pelvis y −0.223, hips −0.314) and the hips some 8 cm above the seated buttocks' skin,
    so a seated pelvis *joint* is 0.16–0.20 m above the seat (the mannequin: 0.19 m); "the pelvis
    within 10 cm above the seat" is met by the body's pelvis, its surface."""
    c = next((c for c in traj.plan.contacts if c.kind in ("feet_on_top", "pelvis_on_seat")), None)
    obj = next((o for o in objects if c is not None and o.name == c.object), None)
    if obj is None:
        return {}
    support = obj.support_height()
    k = len(X) - 1  # the end pose; for a sit that stands up again, its last seated frame
    if c.kind == "pelvis_on_seat" and traj.plan.stand_up:
        k = int(len(traj.pelvis) - 1 - np.argmin(traj.pelvis[::-1, 1]))
    end = body(*body_inputs(X[k : k + 1])).vertices[0].numpy()
    lo, hi = obj.aabb
    if c.kind == "pelvis_on_seat":
        above = float(X[k, 1] + body.rest_joints()[0, 1] - support)
        parts = body.skin_parts()
        on = np.all((end[:, [0, 2]] >= lo[[0, 2]]) & (end[:, [0, 2]] <= hi[[0, 2]]), axis=1)
        pelvis, seated = on & (parts == 0), on & (parts <= 2)  # joints 0-2: pelvis, left and right thigh
        lowest = lambda m: float(end[m, 1].min() - support) if m.any() else float("nan")  # noqa: E731
        return {
            "pelvis_above_seat": above,
            "seat_gap": above - body.seat_offset(),  # gap: buttocks above the seat
            "pelvis_surface_above_seat": lowest(pelvis),
            "seated_surface_above_seat": lowest(seated),
        }
    feet = end[end[:, 1] < end[:, 1].min() + 0.05]
    over = np.all((feet[:, [0, 2]] >= lo[[0, 2]]) & (feet[:, [0, 2]] <= hi[[0, 2]]), axis=1).mean()
    return {"feet_above_support": float(end[:, 1].min() - support), "feet_over_support": float(over)}


@torch.no_grad()
def gait_figures(X: torch.Tensor, body, J: torch.Tensor | None = None) -> dict[str, float]:
    """Planted fraction, steps per second, speed, frozen legs, and OmniControl's skating ratio."""
    J = joint_positions(X, body) if J is None else J
    out = {k: v for k, v in M.gait(J).items() if k != "moving_frames"}
    sole = float(body.rest_vertices()[:, 1].min())
    out["skating_omnicontrol"] = M.skating_ratio(J, float(body.rest_joints()[10:12, 1].min()) - sole)
    return out


def pass_displacement(before: torch.Tensor, after: torch.Tensor, body) -> dict[str, float]:
    """How far a pass moved the body: the mean and the largest displacement of the 22 body joints
    over all frames, in cm (0 where the pass left the motion as it was)."""
    with torch.no_grad():
        d = (joint_positions(after, body)[:, :22] - joint_positions(before, body)[:, :22]).norm(dim=-1)
    return {"mean_cm": float(d.mean()) * 100, "max_cm": float(d.max()) * 100}


def stage_figures(J: torch.Tensor, traj, min_frames: int = 10) -> list[dict]:
    """:func:`~mi_msdi.metrics.motion.plan_figures` over each stage of a plan of stages
    (``traj.stages``: (first frame, prompt)), from joints J (N,J,3): did each stage happen (the
    walk's speed and facing, the sit's drop and hold, the jump's flight)? One dict per stage of at
    least ``min_frames`` frames, with its prompt and first and last frame; [] for a plan of one prompt."""
    if not traj.stages:
        return []
    ends = [k for k, _ in traj.stages[1:]] + [len(J)]
    return [
        {
            "prompt": p,
            "first_frame": int(a),
            "last_frame": int(b) - 1,
            **M.plan_figures(J[a:b], traj.pelvis[a:b], traj.heading[a:b], traj.fps),
        }
        for (a, p), b in zip(traj.stages, ends)
        if b - a >= min_frames
    ]


def motion_metrics(X: torch.Tensor, body, traj=None, objects=(), prior=None, views=None, judge=None) -> dict:
    J = joint_positions(X, body).detach()
    out = M.summary(J, X)
    depth, frac = penetration(X, body, list(objects))
    out["penetration_max_depth"] = depth
    out["penetration_frames_over_1cm"] = frac
    out.update(body_penetration(X, body, list(objects)))
    out.update(gait_figures(X, body, J))
    if traj is not None:
        r = (X[:, :3] + body.rest_joints()[0]).detach().numpy()
        out["trajectory_error"] = float(np.linalg.norm(r[:, [0, 2]] - traj.pelvis[:, [0, 2]], axis=1).mean())
        out["end_error"] = float(np.linalg.norm(r[-1, [0, 2]] - traj.pelvis[-1, [0, 2]]))
        out["end_error_3d"] = float(np.linalg.norm(r[-1] - traj.pelvis[-1]))
        sp = np.linalg.norm(np.gradient(traj.pelvis[:, [0, 2]], axis=0), axis=1) * traj.fps
        out["heading_error_deg"] = M.heading_error(J, traj.heading, sp > 0.3)
        out.update(M.heading_figures(J, traj.heading))
        out["plan"] = M.plan_figures(J, traj.pelvis, traj.heading, traj.fps)
        out["plan_stages"] = stage_figures(J, traj)
        out.update(contact_figures(X, body, traj, list(objects)))
    if judge is not None:
        out.update(plausibility(X, judge))
    if prior is not None:
        out["prior_denoising_error"] = prior_denoising_error(X, body, prior)
    if views:
        out["optical_flow"] = optical_flow_score(views)
    out["frames"] = int(len(X))
    return out
