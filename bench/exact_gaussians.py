"""Exact Gaussians, side by side in one process: per-ray PSNR against the float64 reference
compositor (tests/gaussian_reference.py) for the default path and the volprim-compatible one (Mitsuba's
own hits) and, through a camera, for the tiled camera rays, flicker under 1-ULP data changes, and finite differences against AD for entries of a
motion X through the procedural human at the default settings (float32 FD of our renderer, and
float64 FD of the same pipeline on the same rays, per ray, where no jump lies within the step).

    python bench/exact_gaussians.py [--rays 6000] [--skip-fd | --fd-only]
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np
import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests"))
sys.path.insert(0, ROOT)

import mitsuba as mi  # noqa: E402

import mi_msdi  # noqa: E402

mi_msdi.init()  # Dr.Jit, Mitsuba and the plugins
from gaussian_reference import composite  # noqa: E402
from mi_msdi.plugins.common import ray_scale, restart_offset  # noqa: E402
from mi_msdi.render.convert import ellipsoids_dict  # noqa: E402
from test_exact_gaussians import as_cloud, make_cloud, psnr, rays_toward, trace  # noqa: E402


def camera_image(arrays, cam: np.ndarray, res: int = 48, spp: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """``gaussian_rf``'s render through a perspective camera at ``cam`` aimed at the cloud (the
    tiled camera rays, ``camera_rays="auto"``) and the reference on the very rays it traced, both
    (res², 3) box-filtered pixels."""
    from render_helpers import camera_rays, pixel_mean, sensor_dict

    centre = arrays[0].mean(0)
    fov = float(np.degrees(2.2 * np.arctan(0.25 / np.linalg.norm(centre - cam))))
    scene = mi.load_dict(
        {
            "type": "scene",
            "g": ellipsoids_dict(as_cloud(arrays)),
            "sensor": sensor_dict(origin=tuple(cam), target=tuple(centre), res=res, spp=spp, fov=fov),
        }
    )
    integ = mi.load_dict({"type": "gaussian_rf", "max_depth": -1})
    img = np.array(mi.render(scene, integrator=integ, seed=0)).reshape(-1, 3)
    o, d, pixel = camera_rays(integ, scene, seed=0)
    return img, pixel_mean(composite(o, d, *arrays), pixel, len(img))


def accuracy(rays: int) -> None:
    print(
        "| σ range | distance | SH degree | Gaussians | exact path (dB) | volprim-compatible (dB) "
        "| tiled camera rays, 48² pixels (dB) |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|")
    for sigma in ((0.004, 0.01), (0.004, 0.05), (0.01, 0.05)):
        for dist, degree in ((1.0, 0), (3.0, 3), (5.0, 1)):
            arrays = make_cloud(150, sigma=sigma, degree=degree, seed=int(10 * dist))
            cam = np.array([0.1, 1.1, -dist])
            o, d = rays_toward(cam, arrays[0], arrays[2], rays)
            ref = composite(o, d, *arrays)
            new = trace(
                mi.load_dict({"type": "scene", "g": ellipsoids_dict(as_cloud(arrays))}),
                mi.load_dict({"type": "gaussian_rf", "max_depth": -1}),
                o,
                d,
            )
            old = trace(
                mi.load_dict({"type": "scene", "g": ellipsoids_dict(as_cloud(arrays), exact=False)}),
                mi.load_dict({"type": "gaussian_rf", "max_depth": -1, "volprim_compatible": True}),
                o,
                d,
            )
            img, img_ref = camera_image(arrays, cam)
            print(
                f"| {sigma[0] * 1000:g}–{sigma[1] * 1000:g} mm | {dist:g} m | {degree} | 150 | "
                f"{psnr(new, ref):.1f} | {psnr(old, ref):.1f} | {psnr(img, img_ref):.1f} |",
                flush=True,
            )


def flicker(rays: int) -> None:
    print("\n| path | rays changing by > 1e-3 after a 1-ULP change of every centre and scale |\n|---|---:|")
    arrays = make_cloud(150, sigma=(0.004, 0.02), degree=0, seed=3)
    o, d = rays_toward(np.array([0.0, 1.0, -3.0]), arrays[0], arrays[2], rays)
    bumped = [
        np.nextafter(x.astype(np.float32), np.float32(np.inf)).astype(np.float64) if i in (0, 2) else x
        for i, x in enumerate(arrays)
    ]
    for name, exact, integ in (("exact", True, {}), ("volprim-compatible", False, {"volprim_compatible": True})):
        it = mi.load_dict({"type": "gaussian_rf", "max_depth": -1, **integ})
        a = trace(mi.load_dict({"type": "scene", "g": ellipsoids_dict(as_cloud(arrays), exact=exact)}), it, o, d)
        b = trace(mi.load_dict({"type": "scene", "g": ellipsoids_dict(as_cloud(bumped), exact=exact)}), it, o, d)
        print(f"| {name} | {(np.abs(a - b).max(1) > 1e-3).mean():.3%} |", flush=True)
    a, _ = camera_image(arrays, np.array([0.0, 1.0, -3.0]), res=64, spp=1)
    b, _ = camera_image(bumped, np.array([0.0, 1.0, -3.0]), res=64, spp=1)
    print(f"| exact, tiled camera rays (64² pixels) | {(np.abs(a - b).max(1) > 1e-3).mean():.3%} |", flush=True)


def human_fd(res: int = 48, spp: int = 1) -> None:
    """AD of our renderer against finite differences of the float64 pipeline, same rays.

    The loss (a random-weighted sum of a res² image of the procedural human) is piecewise smooth:
    overlapping Gaussians swap compositing order and rays stop at ``min_throughput``, so it jumps
    where that happens, and AD is the derivative of the smooth pieces. A central difference of
    step h sees every jump within h; in float32 no h is both small enough to avoid them and large
    enough to beat round-off (the FD32 columns). In float64 (X -> body -> binding -> Gaussians and
    the exact compositor on the very rays ``gaussian_rf`` traces) each ray's difference is taken at
    h and h/10; the rays on which the two agree carry no jump within h, and AD restricted to them
    (the other rays' pixels weighted 0) must equal the sum of their differences."""
    from mi_msdi.body.models import MannequinBody
    from render_helpers import HumanFD

    fd = HumanFD(MannequinBody(), count=5000, res=res, spp=spp)
    X0 = fd.X0

    def fd32(i, h):
        xp, xm = X0.clone().reshape(-1), X0.clone().reshape(-1)
        xp[i] += h
        xm[i] -= h
        with torch.no_grad():
            return ((fd.loss(xp.reshape(X0.shape)) - fd.loss(xm.reshape(X0.shape))) / (2 * h)).item()

    with torch.no_grad():
        value = fd.loss(X0).item()
    print(
        f"\nloss: ours {value:.6f}, reference {fd.ray_loss(X0).sum():.6f} ({res}², {spp} spp, the {len(fd.o)} rays "
        "within a pixel of the body)"
    )
    names = {
        0: "root x",
        1: "root y",
        2: "root z",
        4: "orient 6D[1]",
        9 + 15 * 6 + 1: "l_shoulder 6D[1]",
        9 + 15 * 6 + 2: "l_shoulder 6D[2]",
        9 + 1: "l_hip 6D[1]",
        9 + 3 * 6 + 1: "l_knee 6D[1]",
        9 + 17 * 6 + 5: "l_elbow 6D[5]",
        9 + 0 * 6 + 5: "l_hip 6D[5]",
    }
    full = fd.ad()
    print(
        "\n| X entry | AD, all rays | FD64 all rays h=1e-6 | FD32 h=0.01 | FD32 h=0.001 | rays without a jump within "
        "1e-5 | AD, those rays | FD64 those rays h=1e-6 | AD / FD64 |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|"
    )
    for i, name in names.items():
        r = fd.smooth(i)
        print(
            f"| {name} | {full[i].item():.3f} | {r['fd_all']:.3f} | {fd32(i, 1e-2):.2f} | {fd32(i, 1e-3):.2f} | "
            f"{r['smooth']:.1%} | {r['ad']:.3f} | {r['fd']:.3f} | {r['ad'] / r['fd'] if r['fd'] else float('nan'):.4f} |",
            flush=True,
        )


def candidate_hits() -> None:
    """BVH hits per ray through the procedural human (rest pose from 3 m, 128² parallel rays, every
    hit counted, no early stop): our candidates against Mitsuba's plain ellipsoids."""
    import drjit as dr

    from mi_msdi.assets.gaussians import GaussianCloud
    from mi_msdi.assets.human import GaussianHuman
    from mi_msdi.body.models import MannequinBody
    from mi_msdi.body.motion import Motion

    body = MannequinBody()
    human = GaussianHuman.create("procedural", body, count=20000, seed=0)
    m, q, s = human.pose(Motion.rest(1, transl=(0.0, body.floor_offset(), 0.0)).X)
    cloud = GaussianCloud(m[0], q[0], s[0], human.cloud.opacities, human.cloud.sh)

    @dr.syntax
    def count(scene, ray, lam, exact):
        d = mi.Vector3f(ray.d)
        ray = mi.Ray3f(ray.o, d * lam)
        active, n = mi.Bool(True), mi.UInt32(0)
        while active:
            si = scene.ray_intersect(ray, ray_flags=mi.RayFlags.Minimal, coherent=False, active=active)
            hit = active & si.is_valid()
            n[hit] += 1
            ray.o[hit] = si.p + d * (restart_offset(si.p) if exact else mi.Float(1e-4))
            active &= hit & (n < 400)
        return n

    W = 128
    xs, ys = np.meshgrid(np.linspace(-0.5, 0.5, W), np.linspace(0.1, 1.9, W))
    f = lambda a: mi.Float(np.ascontiguousarray(a, np.float32).ravel())  # noqa: E731
    ray = mi.Ray3f(mi.Point3f(f(xs), f(ys), f(np.full(W * W, 3.0))), mi.Vector3f(0.0, 0.0, -1.0))
    print(f"\nσ per axis (median, sorted): {np.round(np.median(np.sort(s[0].numpy(), 1), 0) * 1000, 1)} mm")
    print("| BVH | hits per ray through the body |\n|---|---:|")
    for name, exact in (("candidate ellipsoids (exact path)", True), ("plain ellipsoids", False)):
        scene = mi.load_dict({"type": "scene", "g": ellipsoids_dict(cloud, exact=exact)})
        n = np.array(count(scene, ray, ray_scale(scene) if exact else mi.Float(1.0), exact))
        print(f"| {name} | {n[n > 0].mean():.1f} |", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rays", type=int, default=6000)
    ap.add_argument("--skip-fd", action="store_true")
    ap.add_argument("--fd-only", action="store_true", help="only the finite differences through the human")
    args = ap.parse_args(argv)
    if not args.fd_only:
        accuracy(args.rays)
        flicker(args.rays)
    if not args.skip_fd:
        human_fd()
    if not args.fd_only:
        candidate_hits()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
