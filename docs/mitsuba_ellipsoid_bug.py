"""Minimal reproduction of Mitsuba 3.9's ellipsoid intersection error (docs/mitsuba_ellipsoid_bug.md).

Part 1 traces rays through the 3-sigma shell of one Gaussian with Mitsuba's own ``ellipsoids`` shape
and counts the rays that miss it and the error of the entry distance against an exact float64
ray-ellipsoid intersection. Part 2 repeats Mitsuba's routine in float32 numpy, as written in
``src/shapes/ellipsoids.cpp`` and with the one-line fix (``/ squared_norm(d)``).

    python docs/mitsuba_ellipsoid_bug.py
"""

import numpy as np

import mitsuba as mi

mi.set_variant("llvm_ad_rgb" if "llvm_ad_rgb" in mi.variants() else "scalar_rgb")
f32 = np.float32


def exact_entry(o, d, c, r):
    """Float64 entry distance of rays o + t d into the sphere |x - c| = r (inf: no hit)."""
    oc = o - c
    b = (oc * d).sum(-1)
    disc = b * b - ((oc * oc).sum(-1) - r * r)
    return np.where(disc >= 0, -b - np.sqrt(np.maximum(disc, 0)), np.inf)


def mitsuba_routine(o, d, c, r, fixed=False):
    """ellipsoids.cpp's intersection for an isotropic ellipsoid of radius r, in float32."""
    o = ((o - c) / r).astype(f32)
    d = (d / r).astype(f32)
    n2 = (d * d).sum(-1, dtype=f32)
    plane_t = -(o * d).sum(-1, dtype=f32) / (n2 if fixed else np.sqrt(n2))  # the bug: norm(d)
    p = o + plane_t[:, None] * d
    A, B, C = n2, f32(2) * (p * d).sum(-1, dtype=f32), (p * p).sum(-1, dtype=f32) - f32(1)
    disc = B * B - f32(4) * A * C
    q = f32(-0.5) * (B + np.copysign(np.sqrt(np.maximum(disc, 0)), B))
    near = np.minimum(q / A, C / q) + plane_t
    return np.where(disc >= 0, near, np.inf)


def main():
    np.seterr(all="ignore")  # misses are infinities
    rng = np.random.default_rng(0)
    print("sigma  distance | Mitsuba 3.9: misses  median |entry error| | float32 routine: as is / fixed misses, "
          "fixed max error")
    for sigma in (0.005, 0.01, 0.03):
        for dist in (1.0, 3.0):
            c = np.array([0.0, 0.0, dist])
            r = 3.0 * sigma  # the shell at extent 3
            n = 20000
            tgt = c + rng.uniform(-r, r, (n, 3))
            o = np.zeros((n, 3))
            d = tgt / np.linalg.norm(tgt, axis=1, keepdims=True)
            t_ex = exact_entry(o, d, c, r)
            through = np.isfinite(t_ex)
            shape = mi.load_dict({"type": "ellipsoids", "extent": 3.0,
                                  "data": mi.TensorXf(np.array([[0, 0, dist, sigma, sigma, sigma, 0, 0, 0, 1]], f32))})
            scene = mi.load_dict({"type": "scene", "s": shape})
            ray = mi.Ray3f(mi.Point3f(0.0), mi.Vector3f(*[mi.Float(d[:, i].astype(f32)) for i in range(3)]))
            si = scene.ray_intersect(ray)
            hit, t = np.array(si.is_valid()), np.array(si.t)
            miss = (through & ~hit).sum() / through.sum()
            err = np.median(np.abs(t - t_ex)[through & hit])
            bug = np.isfinite(mitsuba_routine(o, d, c, r))
            fix_t = mitsuba_routine(o, d, c, r, fixed=True)
            fix = np.isfinite(fix_t)
            print(f"{sigma:.3f}  {dist:4.1f} m   | {miss:6.1%}  {err:9.2e} m            | "
                  f"{(through & ~bug).sum() / through.sum():6.1%} / {(through & ~fix).sum() / through.sum():6.1%}, "
                  f"{np.abs(fix_t - t_ex)[through & fix].max():.1e} m")


if __name__ == "__main__":
    main()
