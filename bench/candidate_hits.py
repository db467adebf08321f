"""BVH hits per ray and cost per hit of three candidate geometries for the same Gaussian cloud.

    .venv/bin/python bench/candidate_hits.py [--gaussians 10000] [--res 128]

Parallel rays (res x res, along +Z from z = -3) walk through the blob of ``bench/render.py``
hit by hit (each hit restarts the ray 1e-5 m past it, every hit counted, no early stop), in the
BVH of: Mitsuba's ``ellipsoids`` on the plain layout (what ``volprim_rf_basic`` traces), our
candidate ellipsoids (``ellipsoids_dict(exact=True)``: what ``gaussian_rf`` traces), and Mitsuba's
``ellipsoidsmesh`` (a triangle shell per Gaussian, robust triangle tests: no intersection bug to
work around). Prints the BVH build time, the time of an update of the Gaussians' data (what every frame of an
animated human costs), mean hits per ray, the time of the walk and per hit.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import mi_msdi  # noqa: E402

mi_msdi.init()  # Dr.Jit, Mitsuba and the plugins
import drjit as dr  # noqa: E402
import mitsuba as mi  # noqa: E402

from mi_msdi.render.convert import ellipsoids_dict  # noqa: E402
from render import cloud  # noqa: E402


def walk(shape: dict, res: int, max_hits: int = 2000) -> tuple[float, float, float, np.ndarray]:
    """(build s, update s, walk s, hits per ray (res*res,)) of parallel rays through ``shape``."""
    t0 = time.perf_counter()
    scene = mi.load_dict({"type": "scene", "e": shape})
    build = time.perf_counter() - t0
    u = ((np.arange(res) + 0.5) / res * 1.4 - 0.7).astype(np.float32)
    X, Y = np.meshgrid(u, u)
    d = mi.Vector3f(0, 0, 1)
    ray = mi.Ray3f(
        mi.Point3f(mi.Float(X.ravel()), mi.Float(Y.ravel()), mi.Float(np.full(res * res, -3.0, np.float32))), d
    )
    hits, active = mi.UInt32(0), mi.Bool(True)
    t0 = time.perf_counter()
    for _ in range(max_hits):
        si = scene.ray_intersect(ray, ray_flags=mi.RayFlags.Minimal, coherent=False, active=active)
        active &= si.is_valid()
        hits += dr.select(active, 1, 0)
        ray = mi.Ray3f(dr.select(active, si.p + d * 1e-5, ray.o), d)
        dr.eval(hits, active, ray.o)  # keep the graph one step deep
        if not dr.any(active):
            break
    walked = time.perf_counter() - t0
    params = mi.traverse(scene)  # an update of the Gaussians (every frame of an animated human)
    key = next(k for k in params.keys() if k.endswith(".data"))
    params[key] = params[key] + 1e-4
    t0 = time.perf_counter()
    params.update()
    dr.eval()
    return build, time.perf_counter() - t0, walked, hits.numpy()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--gaussians", type=int, default=10000)
    ap.add_argument("--res", type=int, default=128)
    a = ap.parse_args()
    c = cloud(a.gaussians)
    plain = ellipsoids_dict(c, exact=False)
    shapes = {
        "ellipsoids, plain layout (volprim)": plain,
        "candidate ellipsoids (ours)": ellipsoids_dict(c, exact=True),
        "ellipsoidsmesh": {**plain, "type": "ellipsoidsmesh"},
    }
    print(f"## {a.gaussians} Gaussians, {a.res}x{a.res} parallel rays, every hit counted ({mi.variant()})\n")
    print("| BVH | build s | update s | hits per ray | walk s | ns per hit |\n|---|---:|---:|---:|---:|---:|")
    for name, shape in shapes.items():
        build, update, el, h = walk(shape, a.res)
        print(f"| {name} | {build:.2f} | {update:.2f} | {h.mean():.1f} | {el:.2f} | {el / max(1, h.sum()) * 1e9:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
