"""Benchmark: our ``gaussian_rf`` vs Mitsuba's ``volprim_rf_basic(srgb_primitives=False)``.

Same process, same scene, after warm-up, interleaved, best of N runs; forward and forward+backward at 256x256, 1 and 4 spp,
for 10k / 50k / 200k Gaussians. Prints, per case, the time of each, the ratio
(volprim time / ours: > 1 means ours is faster) and the PSNR between the two images.

Three configurations of ours are timed: ``compat`` (``volprim_compatible``, skip_rehits=false, on
Mitsuba's plain layout: volprim's image exactly), ``exact`` (the default: candidate ellipsoids and
exact Gaussians, ``mi_msdi/plugins/common.py``, camera rays through tile lists,
``mi_msdi/plugins/tiles.py``) and ``exact walk`` (the same with ``camera_rays="walk"``: a BVH
traversal per composited Gaussian). The exact image differs from volprim's by design — volprim's is
35–40 dB from exact geometry — so its PSNR column is against volprim only for orientation; the
accuracy against the exact reference is in ``tests/test_exact_gaussians.py`` and ``tests/test_tiles.py``.

    python bench/render.py [--sizes 10000 50000 200000] [--spp 1 4] [--repeats 3] [--markdown]
                           [--bounds ASPECT FLOOR ...] [--tiles TILE K ...]
    python bench/render.py --scene out/demo/scene.xml [--repeats 5]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

import mi_msdi

mi_msdi.init()  # Dr.Jit, Mitsuba and the plugins
import drjit as dr
import mitsuba as mi

from mi_msdi.assets.gaussians import GaussianCloud
from mi_msdi.render import convert
from mi_msdi.render.convert import ellipsoids_dict


def cloud(n: int, seed: int = 0) -> GaussianCloud:
    """A dense blob of n Gaussians (SH degree 1) in front of the camera."""
    g = torch.Generator().manual_seed(seed)
    return GaussianCloud(
        means=torch.randn(n, 3, generator=g) * 0.35,
        quats=torch.nn.functional.normalize(torch.randn(n, 4, generator=g), dim=-1),
        scales=torch.exp(torch.empty(n, 3).uniform_(np.log(0.004), np.log(0.03), generator=g)),
        opacities=torch.rand(n, generator=g) * 0.8 + 0.1,
        sh=torch.randn(n, 4, 3, generator=g) * 0.3,
    )


def scene_for(n: int, res: int, exact: bool = False, bounds: tuple[float, float] | None = None):
    """The benchmark scene; ``bounds`` (ASPECT, FLOOR): the exact layout's candidates built with
    other bounds than ``mi_msdi.render.convert``'s (to measure what they cost)."""
    if bounds is not None:
        saved = convert.ASPECT, convert.FLOOR
        convert.ASPECT, convert.FLOOR = bounds
        try:
            return scene_for(n, res, exact)
        finally:
            convert.ASPECT, convert.FLOOR = saved
    return mi.load_dict(
        {
            "type": "scene",
            "g": ellipsoids_dict(cloud(n), exact=exact),
            "sensor": {
                "type": "perspective",
                "fov": 45,
                "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 2.5], target=[0, 0, 0], up=[0, 1, 0]),
                "sampler": {"type": "independent", "sample_count": 1},
                "film": {
                    "type": "hdrfilm",
                    "width": res,
                    "height": res,
                    "pixel_format": "rgb",
                    "rfilter": {"type": "box"},
                },
            },
        }
    )


def timed_round_robin(fns: dict, repeats: int) -> tuple[dict, dict]:
    """Best-of-``repeats`` wall time of each function, interleaving them so that machine noise
    hits all alike; each is warmed up (JIT-compiled) first. Returns (times, last outputs)."""
    outs = {}
    for k, fn in fns.items():
        outs[k] = fn()
        dr.eval(outs[k])
        dr.sync_thread()
    times = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            t = time.perf_counter()
            outs[k] = fn()
            dr.eval(outs[k])
            dr.sync_thread()
            times[k].append(time.perf_counter() - t)
    return {k: min(v) for k, v in times.items()}, outs


def forward(integrator, scene, spp):
    return lambda: integrator.render(scene, seed=0, spp=spp)


def forward_backward(integrator, scene, params, keys, spp):
    def run():
        img = integrator.render(scene, seed=0, spp=spp)
        for k in keys:
            dr.enable_grad(params[k])
        integrator.render_backward(scene, params, dr.ones(mi.TensorXf, img.shape), seed=0, spp=spp)
        grads = [dr.grad(params[k]) for k in keys]
        for k in keys:
            dr.disable_grad(params[k])
        return grads

    return run


def psnr(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    mse = np.mean((a - b) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(max(a.max(), b.max()) ** 2 / mse)


def scene_file(path: str, repeats: int) -> None:
    """``--scene``: the tiled camera rays against the BVH walk on a scene file (e.g. a run's
    ``scene.xml``: meshes, the human), forward only (volprim cannot shade meshes)."""
    scene = mi.load_file(path, aovs="false")
    integs = {k: mi.load_dict({"type": "gaussian_rf", "camera_rays": k}) for k in ("auto", "walk")}
    times, imgs = timed_round_robin({k: forward(i, scene, 0) for k, i in integs.items()}, repeats)
    a, b = np.asarray(imgs["auto"]), np.asarray(imgs["walk"])
    differ = (np.abs(a - b).max(-1) > 1e-3).mean()
    film = scene.sensors()[0].film().crop_size()
    print(
        f"{path} ({film[0]}x{film[1]}, {scene.sensors()[0].sampler().sample_count()} spp): forward tiles "
        f"{times['auto']:.3f}s vs walk {times['walk']:.3f}s (x{times['walk'] / times['auto']:.2f}); "
        f"pixels differing by > 1e-3: {differ:.2%}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[10000, 50000, 200000])
    ap.add_argument("--spp", type=int, nargs="+", default=[1, 4])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--markdown", action="store_true", help="print a markdown table for bench/RESULTS.md")
    ap.add_argument(
        "--bounds",
        type=float,
        nargs=2,
        action="append",
        default=[],
        metavar=("ASPECT", "FLOOR"),
        help="also time the exact path with candidates of these bounds (repeatable; shipped: "
        f"{convert.ASPECT:g} {convert.FLOOR:g})",
    )
    ap.add_argument(
        "--tiles",
        type=int,
        nargs=2,
        action="append",
        default=[],
        metavar=("TILE", "K"),
        help="also time the tiled camera rays with this tile size (pixels) and k-buffer (repeatable; defaults: 8 8)",
    )
    ap.add_argument("--scene", help="instead: time the tiled camera rays against the walk on this scene file")
    args = ap.parse_args()
    if args.scene:
        return scene_file(args.scene, args.repeats)

    ref = mi.load_dict({"type": "volprim_rf_basic", "srgb_primitives": False})
    ours = {
        "compat": mi.load_dict(
            {"type": "gaussian_rf", "srgb_primitives": False, "skip_rehits": False, "volprim_compatible": True}
        ),
        "exact": mi.load_dict({"type": "gaussian_rf", "srgb_primitives": False}),
        "exact walk": mi.load_dict({"type": "gaussian_rf", "srgb_primitives": False, "camera_rays": "walk"}),
        **{
            f"exact tiles {t}/{k}": mi.load_dict(
                {"type": "gaussian_rf", "srgb_primitives": False, "tile_size": t, "k_buffer": k}
            )
            for t, k in args.tiles
        },
    }
    variants = {f"exact {a:g}/{f:g}": (a, f) for a, f in args.bounds}
    ours.update({k: ours["exact"] for k in variants})
    rows = []
    for n in args.sizes:
        plain, exact = scene_for(n, args.res), scene_for(n, args.res, exact=True)
        scenes = {
            "volprim": plain,
            "compat": plain,
            **{k: exact for k in ours if k.startswith("exact")},
            **{k: scene_for(n, args.res, True, b) for k, b in variants.items()},
        }
        keys = {
            "volprim": ["g.data", "g.opacities", "g.sh_coeffs"],
            "compat": ["g.data", "g.opacities", "g.sh_coeffs"],
            **{k: ["g.gaussians", "g.opacities", "g.sh_coeffs"] for k in scenes if k.startswith("exact")},
        }
        params = {k: mi.traverse(sc) for k, sc in scenes.items()}
        for spp in args.spp:
            integs = {"volprim": ref, **ours}
            fwd, imgs = timed_round_robin({k: forward(i, scenes[k], spp) for k, i in integs.items()}, args.repeats)
            fb, _ = timed_round_robin(
                {k: forward_backward(i, scenes[k], params[k], keys[k], spp) for k, i in integs.items()}, args.repeats
            )
            for name in ours:
                r = dict(
                    n=n,
                    spp=spp,
                    config=name,
                    fwd=fwd[name],
                    fwd_ref=fwd["volprim"],
                    fb=fb[name],
                    fb_ref=fb["volprim"],
                    psnr=psnr(imgs[name], imgs["volprim"]),
                )
                rows.append(r)
                print(
                    f"N={n:>7} spp={spp} {name:>12}: forward {r['fwd']:.3f}s vs {r['fwd_ref']:.3f}s "
                    f"(x{r['fwd_ref'] / r['fwd']:.2f}), fwd+bwd {r['fb']:.3f}s vs {r['fb_ref']:.3f}s "
                    f"(x{r['fb_ref'] / r['fb']:.2f}), PSNR {r['psnr']:.1f} dB",
                    flush=True,
                )
    if args.markdown:
        print(
            "\n| Gaussians | spp | ours | forward ours / volprim (s) | ratio | fwd+bwd ours / volprim (s) | ratio | PSNR (dB) |"
        )
        print("|---:|---:|---|---:|---:|---:|---:|---:|")
        for r in rows:
            print(
                f"| {r['n']:,} | {r['spp']} | {r['config']} | {r['fwd']:.3f} / {r['fwd_ref']:.3f} | "
                f"{r['fwd_ref'] / r['fwd']:.2f} | {r['fb']:.3f} / {r['fb_ref']:.3f} | {r['fb_ref'] / r['fb']:.2f} | "
                f"{r['psnr']:.1f} |"
            )


if __name__ == "__main__":
    main()
