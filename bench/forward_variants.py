"""Where the forward pass of ``gaussian_rf`` spends its time: variants measured against
``volprim_rf_basic(srgb_primitives=False)`` on the ``bench/render.py`` scene, same process,
interleaved best-of-N after warm-up.

Variants (ratio = volprim time / variant time, PSNR against volprim's image):

* ``ours``            gaussian_rf (skip_rehits=false: volprim's image), RayFlags.Minimal hits
* ``flags=All``       the same with full surface interactions per hit
* ``preliminary``     the same with preliminary intersections (ellipsoids only: on
                      ``ellipsoidsmesh`` the primitive index would be a triangle's)
* ``coherent``        coherent traversal at every step, not only the first
* ``mesh shells``     the cloud as ``ellipsoidsmesh`` (icosphere triangle shells)
* ``adaptive clamp``  Mitsuba's ``extent_adaptive_clamping`` (shells where opacity·ρ = 0.01)

It also counts, per camera ray, the BVH traversals and how many of them re-find the Gaussian
just composited (the re-hits that ``skip_rehits`` skips).

    python bench/forward_variants.py [--n 200000] [--spp 1] [--repeats 3]
"""

from __future__ import annotations

import argparse
import functools
import os
import sys

import drjit as dr
import mitsuba as mi

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import mi_msdi  # noqa: E402

mi_msdi.init()  # Dr.Jit, Mitsuba and the plugins
import mi_msdi.plugins.gaussian_rf as G  # noqa: E402
from mi_msdi.render.convert import ellipsoids_dict  # noqa: E402
from render import cloud, psnr, scene_for, timed_round_robin  # noqa: E402


def hits_all(scene, ray, coherent, active):
    return scene.ray_intersect(ray, ray_flags=mi.RayFlags.All, coherent=coherent, active=active)


def hits_preliminary(scene, ray, coherent, active):
    pi = scene.ray_intersect_preliminary(ray, coherent=coherent, active=active)
    si = dr.zeros(mi.SurfaceInteraction3f)
    si.t, si.p, si.shape, si.prim_index = pi.t, ray(pi.t), pi.shape, pi.prim_index
    return si


def hits_coherent(scene, ray, coherent, active):
    return scene.ray_intersect(ray, ray_flags=mi.RayFlags.Minimal, coherent=True, active=active)


@dr.syntax
def count_traversals(scene, ray, max_composited: int = 64):
    """Traversals per ray until a miss (no early termination) and how many re-find the last hit."""
    active = mi.Bool(True)
    n, rehits, composited = mi.UInt32(0), mi.UInt32(0), mi.UInt32(0)
    last = mi.UInt32(0xFFFFFFFF)
    while active:
        si = scene.ray_intersect(ray, ray_flags=mi.RayFlags.Minimal, coherent=False, active=active)
        hit = active & si.is_valid()
        again = hit & (si.prim_index == last)
        rehits[again] += 1
        composited[hit & ~again] += 1
        last[hit] = si.prim_index
        ray.o[hit] = si.p + ray.d * 1e-4
        n[active] += 1
        active &= hit & (composited < max_composited)
    return n, rehits


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=200000)
    ap.add_argument("--spp", type=int, default=1)
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()

    scene = scene_for(args.n, args.res)
    sensor = scene.sensors()[0]
    variants = {}
    for key, extra in (
        ("mesh shells", {"type": "ellipsoidsmesh"}),
        ("adaptive clamp", {"extent_adaptive_clamping": True}),
    ):
        d = {**ellipsoids_dict(cloud(args.n), exact=False), **extra}
        variants[key] = mi.load_dict({"type": "scene", "g": d, "sensor": sensor})
    ref = mi.load_dict({"type": "volprim_rf_basic", "srgb_primitives": False})
    ours = mi.load_dict(
        {"type": "gaussian_rf", "srgb_primitives": False, "skip_rehits": False, "volprim_compatible": True}
    )  # the variants below change how volprim's hits are found
    minimal = G.next_candidate

    def with_hits(fn, sc=scene):
        def run():
            G.next_candidate = functools.partial(minimal, intersect=fn) if fn is not None else minimal
            try:
                return ours.render(sc, seed=0, spp=args.spp)
            finally:
                G.next_candidate = minimal

        return run

    fns = {
        "volprim": lambda: ref.render(scene, seed=0, spp=args.spp),
        "ours": with_hits(None),
        "flags=All": with_hits(hits_all),
        "preliminary": with_hits(hits_preliminary),
        "coherent": with_hits(hits_coherent),
        "mesh shells": with_hits(None, variants["mesh shells"]),
        "adaptive clamp": with_hits(None, variants["adaptive clamp"]),
    }
    times, imgs = timed_round_robin(fns, args.repeats)
    print(f"N={args.n} spp={args.spp} {args.res}^2, best of {args.repeats}")
    print("| variant | time (s) | ratio vs volprim | PSNR vs volprim (dB) |")
    print("|---|---:|---:|---:|")
    for k in fns:
        print(f"| {k} | {times[k]:.3f} | {times['volprim'] / times[k]:.2f} | {psnr(imgs[k], imgs['volprim']):.1f} |")

    res = args.res
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(0, res * res)
    idx = dr.arange(mi.UInt32, res * res)
    pos = mi.Vector2f(mi.Float(idx % res), mi.Float(idx // res)) + sampler.next_2d()
    ray, _ = sensor.sample_ray(0.0, 0.5, pos / res, mi.Point2f(0.5))
    n, rehits = count_traversals(scene, mi.Ray3f(ray))
    n, rehits = n.numpy(), rehits.numpy()
    print(
        f"\ntraversals per camera ray (up to 64 composited, no early termination): mean {n.mean():.1f}; "
        f"re-hits of the Gaussian just composited: {rehits.sum() / n.sum():.1%} of all traversals"
    )


if __name__ == "__main__":
    main()
