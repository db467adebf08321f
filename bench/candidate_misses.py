"""Rays through a Gaussian's shell that Mitsuba's BVH never reports, for three candidate designs.

    .venv/bin/python bench/candidate_misses.py [--gaussians 100] [--rays 400] [--bounds ASPECT FLOOR] [--mixed]

Per cloud (log-uniform σ per axis in a range, random rotations, centres within 0.3 m of a point
at a given distance from the camera) and per Gaussian, rays from the camera aimed through its
3σ shell; each ray walks the whole BVH hit by hit (restarting 2 float32 steps past each hit, as
the integrators do) and counts as a miss if its own Gaussian's candidate never comes up. Only rays
that pass inside the shell count (closest Mahalanobis approach ≤ 2.85 of the extent 3, where α
is still at least 0.6 % of the Gaussian's peak α): a ray grazing the shell closer than that would
have gained next to nothing from it. Designs:

- ``candidates`` — what mi_msdi ships (:func:`mi_msdi.render.convert.proxy_data`, rays scaled by
  :func:`mi_msdi.plugins.common.ray_scale`);
- ``spheres 1.1`` — the previous design: a sphere of 1.1× the largest shell semi-axis, same ray
  scaling;
- ``plain, unit rays`` — the Gaussians themselves with unit ray directions (what Mitsuba's own
  ``volprim_rf_basic`` traces).

``--mixed``: the shipped design in scenes of two shapes, small Gaussians (a human's) with a cloud
of large ones beside them (an object's), where one ray scale must serve both.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import torch
from scipy.spatial.transform import Rotation

import mi_msdi

mi_msdi.init()  # Dr.Jit, Mitsuba and the plugins
import drjit as dr
import mitsuba as mi

from mi_msdi.plugins.common import ray_scale, restart_offset
from mi_msdi.render.convert import ellipsoid_data, proxy_data

EXTENT = 3.0
INSIDE = 2.85  # a ray counts if its closest Mahalanobis approach is at most this


def cloud(n: int, sigma: tuple[float, float], dist: float, seed: int):
    g = np.random.default_rng(seed)
    scales = np.exp(g.uniform(np.log(sigma[0]), np.log(sigma[1]), (n, 3)))
    quats_xyzw = Rotation.random(n, random_state=seed).as_quat()
    means = np.array([0.0, 0.0, dist]) + g.uniform(-0.3, 0.3, (n, 3))
    return means, quats_xyzw, scales


def rays_through(means, quats_xyzw, scales, per: int, seed: int):
    """Unit directions from the origin through each Gaussian's shell (closest approach ≤ INSIDE)
    and the index of the Gaussian each ray was aimed at."""
    g = np.random.default_rng(seed + 1)
    dirs, owner = [], []
    for i, (c, q, s) in enumerate(zip(means, quats_xyzw, scales)):
        R = Rotation.from_quat(q).as_matrix()
        tgt = c + (g.uniform(-1, 1, (per, 3)) * EXTENT * s) @ R.T
        d = tgt / np.linalg.norm(tgt, axis=1, keepdims=True)
        cw, dw = (-c @ R) / s, (d @ R) / s  # the origin relative to the centre, whitened
        t = -(dw @ cw) / (dw * dw).sum(1)
        m = np.linalg.norm(cw + t[:, None] * dw, axis=1)
        keep = m <= INSIDE
        dirs.append(d[keep])
        owner.append(np.full(keep.sum(), i))
    return np.concatenate(dirs), np.concatenate(owner)


def missed(data, extent: float, d: np.ndarray, owner: np.ndarray, scaled: bool) -> float:
    """Share of rays (origin 0, unit directions d) whose own primitive the BVH walk never returns;
    ``data`` (N,10) is one ellipsoids shape, or a list of them (the rays' primitives in the first)."""
    datas = data if isinstance(data, list) else [data]
    scene = mi.load_dict(
        {
            "type": "scene",
            **{
                f"s{i}": {"type": "ellipsoids", "extent": extent, "data": mi.TensorXf(x.astype(np.float32))}
                for i, x in enumerate(datas)
            },
        }
    )
    mine = mi.ShapePtr(next(sh for sh in scene.shapes() if sh.id() == "s0"))
    lam = ray_scale(scene) if scaled else mi.Float(1.0)
    dv = mi.Vector3f(*[mi.Float(d[:, k].astype(np.float32)) for k in range(3)])
    ray = mi.Ray3f(mi.Point3f(0.0), dv * lam)
    found = np.zeros(len(d), bool)
    active = mi.Bool(True)
    for _ in range(2000):
        si = scene.ray_intersect(ray, ray_flags=mi.RayFlags.Minimal, coherent=False, active=active)
        hit = np.array(si.is_valid() & active)
        found |= hit & np.array(si.shape == mine) & (np.array(si.prim_index) == owner)
        active = mi.Bool(hit & ~found)
        ray = mi.Ray3f(dr.select(active, si.p + dv * restart_offset(si.p), ray.o), ray.d)
        if not hit.any():
            break
    return 1.0 - found.mean()


def candidates(means, quats_xyzw, scales) -> np.ndarray:
    m, qw, st = (torch.tensor(x, dtype=torch.float64) for x in (means, quats_xyzw, scales))
    return proxy_data(m, torch.cat([qw[:, 3:], qw[:, :3]], 1), st).numpy()


def mixed(rays: int) -> None:
    """Small Gaussians (a human's) with a second shape of large ones beside them (an object cloud
    2 m to the side, off the rays): the rays through the small ones that miss their candidate."""
    print(
        "\n| small σ | distance | rays | alone | + 1,000 of 2–10 cm | + 20,000 of 2–10 cm | the large cloud's own rays |"
        "\n|---|---:|---:|---:|---:|---:|---:|"
    )
    for sigma in ((0.002, 0.008), (0.0005, 0.02)):
        for dist in (3.0, 6.0):
            mA, qA, sA = cloud(100, sigma, dist, seed=1)
            d, owner = rays_through(mA, qA, sA, rays, seed=2)
            row = [missed(candidates(mA, qA, sA), EXTENT, d, owner, True)]
            for nb in (1000, 20000):
                mB, qB, sB = cloud(nb, (0.02, 0.1), dist, seed=3)
                mB[:, 0] += 2.0
                row.append(missed([candidates(mA, qA, sA), candidates(mB, qB, sB)], EXTENT, d, owner, True))
            mB, qB, sB = cloud(100, (0.02, 0.1), dist, seed=3)
            mB[:, 0] += 2.0
            dB, oB = rays_through(mB, qB, sB, rays, seed=4)
            row.append(missed([candidates(mB, qB, sB), candidates(mA, qA, sA)], EXTENT, dB, oB, True))
            print(
                f"| {sigma[0] * 1e3:g}–{sigma[1] * 1e3:g} mm | {dist:g} m | {len(d)} | "
                + " | ".join(f"{x:.2%}" for x in row)
                + " |",
                flush=True,
            )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--gaussians", type=int, default=100)
    ap.add_argument("--rays", type=int, default=400, help="rays aimed at each Gaussian")
    ap.add_argument(
        "--bounds",
        type=float,
        nargs=2,
        metavar=("ASPECT", "FLOOR"),
        default=None,
        help="the candidates' bounds instead of mi_msdi.render.convert's (to measure other choices)",
    )
    ap.add_argument(
        "--mixed", action="store_true", help="only the table of small Gaussians beside a cloud of large ones"
    )
    a = ap.parse_args()
    if a.bounds is not None:
        from mi_msdi.render import convert

        convert.ASPECT, convert.FLOOR = a.bounds
        print(f"candidates with ASPECT {a.bounds[0]:g}, FLOOR {a.bounds[1]:g}")
    if a.mixed:
        mixed(300)
        return 0
    print(f"Rays through a true shell that miss its candidate ({mi.variant()}, {a.gaussians} Gaussians per cloud)\n")
    print(
        "| σ per axis | distance | rays | candidates | spheres 1.1 | plain, unit rays |\n|---|---:|---:|---:|---:|---:|"
    )
    for sigma in ((0.004, 0.05), (0.0005, 0.05), (0.0001, 0.02), (0.001, 0.2)):
        for dist in (1.0, 3.0, 10.0):
            means, q, s = cloud(a.gaussians, sigma, dist, seed=int(dist * 7 + sigma[0] * 1e4))
            d, owner = rays_through(means, q, s, a.rays, seed=int(dist))
            m, qw, st = (torch.tensor(x, dtype=torch.float64) for x in (means, q, s))
            wxyz = torch.cat([qw[:, 3:], qw[:, :3]], 1)
            ours = candidates(means, q, s)
            sphere = np.concatenate(
                [means, np.repeat(1.1 * s.max(1, keepdims=True), 3, 1), np.tile([0.0, 0.0, 0.0, 1.0], (len(s), 1))], 1
            )
            plain = ellipsoid_data(m, wxyz, st).numpy()
            row = [
                missed(ours, EXTENT, d, owner, True),
                missed(sphere, EXTENT, d, owner, True),
                missed(plain, EXTENT, d, owner, False),
            ]
            print(
                f"| {sigma[0] * 1e3:g}–{sigma[1] * 1e3:g} mm | {dist:g} m | {len(d)} | "
                + " | ".join(f"{x:.2%}" for x in row)
                + " |",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
