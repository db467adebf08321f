"""Exact Gaussians: the integrators against the float64 reference compositor
(tests/gaussian_reference.py), stability under 1-ULP data changes, the continuous kernel, and
finite differences at the default extent."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import drjit as dr
import mitsuba as mi
import mi_msdi

mi_msdi.init()  # Dr.Jit, Mitsuba and the plugins
from gaussian_reference import composite, sh_basis
from render_helpers import emitting_wall
from mi_msdi.assets.gaussians import GaussianCloud
from mi_msdi.render.convert import ellipsoids_dict


def make_cloud(n, sigma=(0.004, 0.05), spread=0.2, degree=1, seed=0, center=(0.0, 1.0, 0.0)):
    g = np.random.default_rng(seed)
    means = np.asarray(center) + g.uniform(-spread, spread, (n, 3))
    scales = np.exp(g.uniform(np.log(sigma[0]), np.log(sigma[1]), (n, 3)))
    quats = g.normal(size=(n, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    arrays = (means, quats, scales, g.uniform(0.3, 1.0, n), g.normal(0, 0.3, (n, (degree + 1) ** 2, 3)))
    return [a.astype(np.float32).astype(np.float64) for a in arrays]  # what float32 can hold


def as_cloud(arrays) -> GaussianCloud:
    return GaussianCloud(*(torch.tensor(a, dtype=torch.float32) for a in arrays))


def rays_toward(cam, means, scales, m, seed=1):
    g = np.random.default_rng(seed)
    idx = g.integers(0, len(means), m)
    d = means[idx] + g.normal(0, 1, (m, 3)) * scales[idx] * 2.0 - cam
    d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32).astype(np.float64)
    return np.broadcast_to(cam, d.shape).astype(np.float32).astype(np.float64), d


def trace(scene, integrator, o, d):
    """Per-ray radiance (M,3) of ``integrator`` for rays o + t d (no camera, no pixel filter)."""
    f = lambda a: [mi.Float(a[:, i].astype(np.float32)) for i in range(3)]  # noqa: E731
    ray = mi.Ray3f(mi.Point3f(*f(o)), mi.Vector3f(*f(d)))
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(0, len(o))
    L = integrator.sample(dr.ADMode.Primal, scene, sampler, ray, None, None, mi.Bool(True))[0]
    return np.stack([np.array(L[i]) for i in range(3)], 1)


def psnr(a, b):
    return 10 * np.log10(1.0 / np.mean((a - b) ** 2))


def test_reference_sh_basis_is_mitsubas():
    d = np.random.default_rng(0).normal(size=(50, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    v = mi.Vector3f(*[mi.Float(d[:, i].astype(np.float32)) for i in range(3)])
    ours = np.stack([np.broadcast_to(np.array(y), (50,)) for y in dr.sh_eval(v, 3)], 1)
    assert np.abs(ours - sh_basis(d, 3)).max() < 1e-6


@pytest.mark.parametrize("dist,degree", [(1.0, 0), (3.0, 3), (5.0, 1)])
def test_gaussian_rf_matches_the_exact_reference(dist, degree):
    """sigma 4 mm - 5 cm, 150 overlapping Gaussians, at 1-5 m: >= 50 dB per ray."""
    arrays = make_cloud(150, degree=degree, seed=int(dist))
    scene = mi.load_dict({"type": "scene", "g": ellipsoids_dict(as_cloud(arrays))})
    cam = np.array([0.1, 1.1, -dist])
    o, d = rays_toward(cam, arrays[0], arrays[2], 6000)
    L = trace(scene, mi.load_dict({"type": "gaussian_rf", "max_depth": -1}), o, d)
    ref = composite(o, d, *arrays)
    assert ref.mean() > 0.05
    assert psnr(L, ref) >= 50


@pytest.mark.integration
def test_small_gaussians_beside_a_cloud_of_large_ones_are_not_missed():
    """A human's 2-8 mm Gaussians with an object cloud of 2-10 cm ones beside it (two shapes): the
    rays through the small ones must still find them. With one ray scale averaged over both
    clouds 18-40 % of those rays lost their Gaussian (bench/candidate_misses.py --mixed); the
    scale now follows the shape of the smallest Gaussians."""
    small = make_cloud(120, sigma=(0.002, 0.008), degree=0, seed=11)
    large = make_cloud(1000, sigma=(0.02, 0.1), degree=0, seed=12, center=(1.5, 1.0, 0.0))
    cam = np.array([0.0, 1.0, -3.0])
    o, d = rays_toward(cam, small[0], small[2], 6000)
    integrator = mi.load_dict({"type": "gaussian_rf", "max_depth": -1})
    both = mi.load_dict(
        {"type": "scene", "human": ellipsoids_dict(as_cloud(small)), "object": ellipsoids_dict(as_cloud(large))}
    )
    ref = composite(o, d, *small)
    assert np.all(composite(o, d, *large) == 0)  # the object is off these rays
    assert (ref.sum(1) > 0).mean() > 0.5
    assert psnr(trace(both, integrator, o, d), ref) >= 50


def test_matches_the_reference_with_a_surface_behind():
    arrays = make_cloud(100, degree=2, seed=5)
    emit = np.array([0.2, 0.5, 0.8])
    wall = emitting_wall(0.5, emit.tolist())
    scene = mi.load_dict({"type": "scene", "g": ellipsoids_dict(as_cloud(arrays)), "wall": wall})
    cam = np.array([0.0, 1.0, -3.0])
    o, d = rays_toward(cam, arrays[0], arrays[2], 4000)
    t_wall = (0.5 - o[:, 2]) / d[:, 2]
    L = trace(scene, mi.load_dict({"type": "gaussian_rf", "max_depth": -1}), o, d)
    ref = composite(o, d, *arrays, t_surface=t_wall, surface_radiance=np.broadcast_to(emit, o.shape))
    assert psnr(L, ref) >= 50


def test_volprim_model_is_far_from_exact_for_small_gaussians():
    """What the exact path fixes: Mitsuba's own hits (volprim-compatible mode, plain layout)."""
    arrays = make_cloud(150, sigma=(0.004, 0.01), degree=0, seed=7)
    cam = np.array([0.0, 1.0, -3.0])
    o, d = rays_toward(cam, arrays[0], arrays[2], 6000)
    plain = mi.load_dict({"type": "scene", "g": ellipsoids_dict(as_cloud(arrays), exact=False)})
    old = trace(plain, mi.load_dict({"type": "gaussian_rf", "max_depth": -1, "volprim_compatible": True}), o, d)
    exact = mi.load_dict({"type": "scene", "g": ellipsoids_dict(as_cloud(arrays))})
    new = trace(exact, mi.load_dict({"type": "gaussian_rf", "max_depth": -1}), o, d)
    ref = composite(o, d, *arrays)
    assert psnr(new, ref) >= 50 and psnr(old, ref) < 45


def test_one_ulp_changes_of_the_data_do_not_flicker():
    arrays = make_cloud(150, sigma=(0.004, 0.02), degree=0, seed=3)
    cam = np.array([0.0, 1.0, -3.0])
    o, d = rays_toward(cam, arrays[0], arrays[2], 8000)
    integ = mi.load_dict({"type": "gaussian_rf", "max_depth": -1})
    a = trace(mi.load_dict({"type": "scene", "g": ellipsoids_dict(as_cloud(arrays))}), integ, o, d)
    bumped = [
        np.nextafter(x.astype(np.float32), np.float32(np.inf)).astype(np.float64) if i in (0, 2) else x
        for i, x in enumerate(arrays)
    ]  # every centre and scale one float32 step up
    b = trace(mi.load_dict({"type": "scene", "g": ellipsoids_dict(as_cloud(bumped))}), integ, o, d)
    assert (np.abs(a - b).max(1) > 1e-3).mean() < 1e-3


def test_kernel_reaches_zero_continuously_at_the_shell():
    """One Gaussian, rays at Mahalanobis distance m of its centre: α falls to 0 at m = extent."""
    arrays = [
        np.array([[0.0, 1.0, 0.0]]),
        np.array([[1.0, 0.0, 0.0, 0.0]]),
        np.array([[0.02, 0.02, 0.02]]),
        np.array([0.9]),
        np.full((1, 1, 3), 1.0),
    ]
    scene = mi.load_dict({"type": "scene", "g": ellipsoids_dict(as_cloud(arrays))})
    m = np.array([0.0, 1.0, 2.0, 2.9, 2.99, 3.0, 3.01, 3.5])
    o = np.stack([m * 0.02, np.full_like(m, 1.0), np.full_like(m, -2.0)], 1)
    d = np.tile([0.0, 0.0, 1.0], (len(m), 1))
    L = trace(scene, mi.load_dict({"type": "gaussian_rf", "srgb_primitives": False}), o, d)[:, 0]
    ref = composite(o, d, *arrays, srgb=False)[:, 0]
    assert np.abs(L - ref).max() < 1e-5
    assert L[5] < 1e-6 and L[6] == 0 and L[7] == 0 and 0 < L[4] < 1e-3  # continuous at m = 3
    assert np.all(np.diff(L) <= 1e-7)
