"""Cost of eq. 10 (the collision term) on "sit on the chair", side by side in one process.

    .venv/bin/python bench/collision.py

1. Skinning the collision vertex subset (3000 vertices, every frame of a captured iteration),
   forward + backward: the gathered-sparse and blended-transform formulas the body used before
   against the fixed-point coefficients it uses now (``lbs.skin_fixed``).
2. On the object points of that iteration: the nearest-neighbour queries unbounded and within
   ``reach``, the pairs found, and the loss they carry (how much of it comes from points far from
   the body).
3. The whole run with either collision term (``MSDIConfig.collision``: eq. 10's object points, or
   the body's points against the chair's signed distance grid, its autograd graph built only for
   the frames x points within the margin): MSDI iterations per second, the
   deepest body vertex inside the chair and how the pelvis sits above the seat.
Prints markdown tables; paste them into bench/RESULTS.md with the command.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time

import numpy as np
import torch
from scipy.spatial import cKDTree

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import mi_msdi.optimise.losses as L  # noqa: E402
from mi_msdi.body import lbs  # noqa: E402
from mi_msdi.body.models import MannequinBody, as_rotmat  # noqa: E402
from mi_msdi.body.motion import body_inputs  # noqa: E402


def capture() -> tuple:
    """The inputs of the last eq. 10 evaluation of a short `generate "sit on the chair"` (collision = points)."""
    from mi_msdi.cli import main

    seen = []
    real = L.collision_loss

    def record(hp, hn, pts, omin, omax, margin=0.01, reach=float("inf")):
        seen.append((hp.detach().clone(), hn.detach().clone(), pts, omin, omax, margin))
        return real(hp, hn, pts, omin, omax, margin, reach)

    L.collision_loss = record
    try:
        with tempfile.TemporaryDirectory() as out:
            main(
                [
                    "generate",
                    "sit on the chair",
                    "--iterations",
                    "12",
                    "--res",
                    "16",
                    "--spp",
                    "1",
                    "--count",
                    "300",
                    "--render-every",
                    "1000",
                    "--out",
                    os.path.join(out, "sit"),
                    "--quiet",
                    "--msdi.collision",
                    "points",
                ]
            )
    finally:
        L.collision_loss = real
    return seen[-1]


def sparse_surface(m: MannequinBody, index, transl, go, bp):
    """The formula before: K joint matrices gathered per vertex."""
    go, bp = as_rotmat(go, 1), as_rotmat(bp, 2)
    R, P = lbs.forward_kinematics(m._local(bp), m.bind, m.parents, root_rot=go, transl=transl)
    A, b = lbs.skinning_transforms(R, P, m.bind)
    idx, w = m.idx[index], m.w[index]
    pts = ((A[:, idx] @ m.v_rest[index][None, :, None, :, None])[..., 0] + b[:, idx]) * w[None, ..., None]
    n = ((A[:, idx] @ m.rest_normals()[index][None, :, None, :, None])[..., 0] * w[None, ..., None]).sum(2)
    return pts.sum(2), torch.nn.functional.normalize(n, dim=-1)


def blended_surface(m: MannequinBody, index, transl, go, bp):
    """The formula of the seventh session: per-vertex blended (B,M,3,3) maps, then a batched
    3x3 product per vertex."""
    go, bp = as_rotmat(go, 1), as_rotmat(bp, 2)
    R, P = lbs.forward_kinematics(m._local(bp), m.bind, m.parents, root_rot=go, transl=transl)
    A, b = lbs.skinning_transforms(R, P, m.bind)
    T, t = lbs.blend_transforms(m.weights[index], A, b)
    pts = (T @ m.v_rest[index][None, :, :, None])[..., 0] + t
    n = (T @ m.rest_normals()[index][None, :, :, None])[..., 0]
    return pts, torch.nn.functional.normalize(n, dim=-1)


def timed(fn, repeat=5) -> float:
    fn()
    t = time.perf_counter()
    for _ in range(repeat):
        fn()
    return (time.perf_counter() - t) / repeat


def main() -> int:
    torch.set_num_threads(2)
    hp, hn, obj, omin, omax, margin = capture()
    frames, M = hp.shape[:2]

    m = MannequinBody()
    rng = np.random.default_rng(0)
    index = torch.from_numpy(np.sort(rng.choice(len(m.rest_vertices()), M, replace=False)))
    from mi_msdi.body.motion import X_from_axis_angle

    X = (
        X_from_axis_angle(
            rng.normal(size=(frames, 3)), rng.normal(size=(frames, 3)), rng.normal(scale=0.4, size=(frames, 63))
        )
        .float()
        .requires_grad_(True)
    )

    def run(f):
        p, n = f(*body_inputs(X))
        (p.sum() + n.sum()).backward()

    sparse = timed(lambda: run(lambda *a: sparse_surface(m, index, *a)))
    blended = timed(lambda: run(lambda *a: blended_surface(m, index, *a)))
    now = timed(lambda: run(lambda *a: m.surface_points(*a, index)))
    print(
        f"## Skinning the collision subset ({frames} frames x {M} vertices, points and normals, forward + backward)\n"
    )
    print("| formula | ms |\n|---|---|")
    print(
        f"| gathered sparse (sixth session) | {sparse * 1e3:.1f} |\n| blended transforms (seventh) | {blended * 1e3:.1f} |\n"
        f"| fixed-point coefficients, one product (now: lbs.skin_fixed) | {now * 1e3:.1f} |"
    )

    hpn, hnn = hp.numpy(), hn.numpy()
    lo = np.maximum(hpn.min(1), omin)
    hi = np.minimum(hpn.max(1), omax)
    inside = np.all(lo < hi, 1)[:, None] & np.all((obj[None] >= lo[:, None]) & (obj[None] <= hi[:, None]), 2)
    frame, k = np.nonzero(inside)
    starts = np.searchsorted(frame, np.arange(frames + 1))
    print(f"\n## Nearest-neighbour queries ({len(k)} object point / frame pairs in the boxes, one thread)\n")
    print("| reach m | ms | pairs found | loss | pairs with cost |\n|---|---|---|---|---|")
    for reach in (np.inf, 0.3, 0.2, 0.15):
        near, dist = np.empty(len(k), np.int64), np.empty(len(k))

        def query():
            for f in np.unique(frame):
                sl = slice(starts[f], starts[f + 1])
                dist[sl], near[sl] = cKDTree(hpn[f]).query(obj[k[sl]], k=1, distance_upper_bound=reach)

        el = timed(query, repeat=2)
        ok = np.isfinite(dist)
        s = (hnn[frame[ok], near[ok]] * (hpn[frame[ok], near[ok]] - obj[k[ok]])).sum(-1)
        pen = np.clip(s, -margin, None) + margin
        print(f"| {reach:g} | {el * 1e3:.0f} | {int(ok.sum())} | {pen.sum():.2f} | {int(np.count_nonzero(pen))} |")
    whole_runs()
    return 0


def whole_runs(iterations: int = 60) -> None:
    import json

    from mi_msdi.optimise.msdi import MSDIConfig, MSDIOptimizer
    from mi_msdi.pipeline.generate import GenerateOptions, generate

    print(f'\n## generate "sit on the chair", {iterations} MSDI iterations, by collision term\n')
    print("| collision | MSDI it/s | deepest body vertex in the chair cm | pelvis above seat cm | collision loss |")
    print("|---|---|---|---|---|")
    real = MSDIOptimizer.run
    for mode in ("points", "sdf"):
        spent = []

        def timed_run(self, *a, **kw):
            t = time.perf_counter()
            out = real(self, *a, **kw)
            spent.append(time.perf_counter() - t)
            return out

        MSDIOptimizer.run = timed_run
        try:
            with tempfile.TemporaryDirectory() as out:
                o = GenerateOptions(
                    "sit on the chair",
                    out=os.path.join(out, mode),
                    res=32,
                    spp=1,
                    count=1000,
                    render_every=1000,
                    progress=False,
                    msdi=MSDIConfig(iterations=iterations, collision=mode),
                )
                generate(o, log=lambda m: None)
                m = json.load(open(os.path.join(out, mode, "metrics.json")))
                hist = json.load(open(os.path.join(out, mode, "history.json")))
        finally:
            MSDIOptimizer.run = real
        print(
            f"| {mode} | {iterations / spent[0]:.1f} | {100 * m['object_penetration_max']:.2f} | "
            f"{100 * m.get('pelvis_above_seat', float('nan')):.1f} | {hist[-1].get('collision', float('nan')):.3g} |"
        )


if __name__ == "__main__":
    sys.exit(main())
