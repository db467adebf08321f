"""What the Gaussian integrators share (as Mitsuba's ``common.py`` for its Python integrators).

**Exact Gaussians despite Mitsuba's ellipsoid intersection.** Mitsuba 3.9's ``ellipsoids``
intersection computes its closest-approach reference point with ``dot(-o, d) / norm(d)`` where
``squared_norm(d)`` is meant (``docs/mitsuba_ellipsoid_bug.md``): for small Gaussians far from the
ray origin the reference lands far off and float32 cancellation follows (half the rays through a
σ = 5 mm shell at 3 m miss it, entries are centimetres off). The integrators therefore never rely
on the shape's hit for anything but *which* Gaussian comes next:

- Scenes built by mi_msdi (:func:`mi_msdi.render.convert.ellipsoids_dict`, ``gaussian_human``)
  give the BVH a **candidate** per Gaussian: an ellipsoid on the Gaussian's own centre and axes
  whose semi-axes are the shell's (``extent · σ``), the short ones raised to at least a quarter
  of the longest and every one to at least half the cloud's geometric-mean semi-axis; the
  Gaussian itself goes in the per-primitive attribute ``gaussians`` (centre, σ, quaternion xyzw,
  extent: 11 floats). Rays are traced with their direction scaled to a geometric-mean candidate
  semi-axis (:func:`ray_scale`: per shape, the smallest of them): the whitened direction Mitsuba's
  routine works with then has a length near 1, where its wrong division is harmless, or below 1
  for a shape of larger Gaussians, which is harmless too. The two bounds keep that length
  within a factor of about 4 of 1 for every candidate (a thin disc or a Gaussian much smaller than
  the rest would push it far from 1 again). ``bench/candidate_misses.py`` measures the rays that
  cross a true shell and miss its candidate: none for σ 4 mm–5 cm and 1 mm–20 cm at 1–10 m,
  ≤ 0.05 % for σ 0.1–20 mm at 1–3 m and 6 % at 10 m (Mitsuba's own hits: 2–50 %; spheres of 1.1×
  the largest shell semi-axis, the previous design: about the same misses for twice the
  traversal work). The bounds cost few extra hits: through the body 44.8 BVH hits per ray against
  40.0 for Mitsuba's plain ellipsoids (which include its re-hits) and 73.9 for the spheres.
- The contribution is then evaluated exactly from the attribute (:func:`gaussian_alpha`):
  the density peak along the ray and a kernel that reaches 0 at the shell, so a candidate the ray
  crosses outside the true shell contributes nothing, continuously (and a ray that grazes a
  shell and is missed would have gained nearly nothing from it).

Candidates are composited in the order the ray enters them. Shapes without the
``gaussians`` attribute (an ``ellipsoids`` shape a user loads from a PLY in XML) are evaluated
with the same exact kernel from the shape's own data but found by Mitsuba's intersection as is.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

ATTRIBUTE = "gaussians"  # per-primitive (N,11): centre 3, sigma 3, quaternion xyzw 4, extent 1
ALPHA_MAX = 0.9999
RESTART_ULPS = 2.0  # a ray continues this many float32 steps past a candidate's entry


VOLPRIM_RESTART = 1e-4  # m: volprim_rf_basic's fixed restart distance

# The hit record (``gaussian_rf``'s adjoint pass replays it): a ray's composited Gaussians as one code
# each, prim | slot << PRIM_BITS (slot: index among the scene's Gaussian shapes)
PRIM_BITS, SLOT_BITS = 27, 5  # up to 134 M Gaussians per shape, 32 Gaussian shapes
MAX_RECORD_DEPTH = 1024  # slots per ray (max_depth) beyond which the adjoint walks the BVH again
HIT_RECORD_LIMIT = 1 << 26  # codes (256 MiB) per render: 512 x 512 at 4 spp with max_depth 64


def restart_offset(p: mi.Point3f) -> mi.Float:
    """How far past the entry point p a ray continues: ``RESTART_ULPS`` float32 steps of p's
    largest coordinate (at least of 1 m). Candidates the ray enters within that distance after
    another are lost, so it is kept as small as float32 allows (1e-4 lost ~6 % of the rays of a
    dense cloud; this, ~0.2 %)."""
    return dr.maximum(dr.max(dr.abs(p)), 1.0) * (RESTART_ULPS * 2.0**-23)


def next_candidate(
    scene,
    ray,
    last_shape,
    last_prim,
    active,
    skip_rehits: bool,
    coherent=False,
    flags=mi.RayFlags.Minimal,
    intersect=None,
):
    """One step of the compositing walk every integrator here shares (camera rays, shadow rays,
    ``gaussian_lit``): the closest hit along the BVH ray (``RayFlags.Minimal`` by default: t, p,
    shape and primitive only), whether it is a Gaussian candidate (``gauss``), and whether it is
    one to composite (``new``: with ``skip_rehits``, not the primitive composited last, which
    Mitsuba's ellipsoid test can report again just past its entry). Returns
    ``si, valid, gauss, new, last_shape, last_prim`` with the last-composited ids updated.
    ``intersect(scene, ray, coherent, active)``: another way to find the hit (benchmarks)."""
    si = (
        intersect(scene, ray, coherent, active)
        if intersect is not None
        else scene.ray_intersect(ray, ray_flags=flags, coherent=coherent, active=active)
    )
    valid = active & si.is_valid()
    gauss = valid & si.shape.is_ellipsoids()
    new = mi.Bool(gauss)
    if skip_rehits:
        shape_id = dr.reinterpret_array(mi.UInt32, si.shape)
        new &= ~((shape_id == last_shape) & (si.prim_index == last_prim))
        last_shape = dr.select(new, shape_id, last_shape)
        last_prim = dr.select(new, si.prim_index, last_prim)
    return si, valid, gauss, new, last_shape, last_prim


def step_past(ray: mi.Ray3f, si, d: mi.Vector3f, off, lam, where) -> mi.Ray3f:
    """The BVH ray (direction ``d·lam``) restarted ``off`` past the hit ``si`` where ``where``,
    its ``maxt`` shortened by the distance covered."""
    out = mi.Ray3f(ray)
    out.o = dr.select(where, si.p + d * off, ray.o)
    out.maxt = dr.select(where, ray.maxt - si.t - off / lam, ray.maxt)
    return out


def shape_param(shape, name: str):
    """A shape parameter by its last name (``None`` if absent); pure Python, no evaluation."""
    p = mi.traverse(shape)
    keys = [k for k in p.keys() if k.split(".")[-1] == name]
    return p[keys[0]] if keys else None


def has_gaussians(shape) -> bool:
    """Whether an ellipsoids shape carries the exact ``gaussians`` attribute (mi_msdi's layout)."""
    return shape_param(shape, ATTRIBUTE) is not None


def shape_extent(shape) -> float:
    e = shape_param(shape, "extent")
    return float(e) if e is not None else 3.0


def gaussian_at(shape, si, active):
    """Centre, σ, rotation matrix, opacity and kernel extent of the hit primitives: from the
    ``gaussians`` attribute when the shape has it, else from the shape's own ellipsoid data with
    the shape's ``extent``."""
    if has_gaussians(shape):
        g = shape.eval_attribute_x(ATTRIBUTE, si, active)
        quat, extent = mi.Quaternion4f(g[6], g[7], g[8], g[9]), g[10]
    else:
        g = shape.eval_attribute_x("ellipsoid", si, active)
        quat, extent = mi.Quaternion4f(g[6], g[7], g[8], g[9]), mi.Float(shape_extent(shape))
    center = mi.Point3f(g[0], g[1], g[2])
    scale = mi.Vector3f(g[3], g[4], g[5])
    rot = dr.quat_to_matrix(mi.Matrix3f, quat)
    return center, scale, rot, shape.eval_attribute_1("opacities", si, active), extent


def gaussian_alpha(center, scale, rot, opacity, extent, o, d, hard: bool = False):
    """α and the distance t* of the density peak along the ray o + t d (d a unit vector) for a
    Gaussian truncated continuously at ``extent`` standard deviations:

        ρ(t*) = exp(−½ m²),  m = Mahalanobis distance of the ray's closest approach,
        α = min(opacity · max(ρ − ρ_e, 0) / (1 − ρ_e), 0.9999),  ρ_e = exp(−½ extent²).

    α is 0 on and outside the shell and continuous everywhere, so automatic differentiation needs
    no boundary term. ``hard``: α = min(opacity · ρ(t*), 0.9999) with no truncation (3DGRT's and
    ``volprim_rf_basic``'s; the shell then cuts it off, discontinuously: computed from ``o`` as
    volprim does).

    The ray is first moved to its point nearest the centre (t_c = (c − o)·d), so that the whitened
    quantities are O(extent) wherever ``o`` lies on the ray: the result does not depend on how far
    along the ray its origin is (float32 would lose the whitened closest approach of a 4 mm
    Gaussian seen from 3 m), which lets the adjoint pass start every step at the camera."""
    dw = (rot.T @ d) / scale
    if hard:
        ow = (rot.T @ (o - center)) / scale
        t_peak = -dr.dot(ow, dw) / dr.dot(dw, dw)
        m2 = dr.squared_norm(ow + t_peak * dw)
        return dr.minimum(opacity * dr.exp(-0.5 * m2), ALPHA_MAX), t_peak
    t_c = dr.dot(center - o, d)
    ow = (rot.T @ (o + t_c * d - center)) / scale
    t_near = -dr.dot(ow, dw) / dr.dot(dw, dw)
    m2 = dr.squared_norm(ow + t_near * dw)
    t_peak = t_c + t_near
    rho_e = dr.exp(-0.5 * dr.square(extent))
    alpha = opacity * dr.maximum(dr.exp(-0.5 * m2) - rho_e, 0.0) / (1.0 - rho_e)
    return dr.minimum(alpha, ALPHA_MAX), t_peak


def sh_color(shape, si, d, active, basis=None):
    """Σ_k Y_k(d) c_k + 0.5 (display-referred, unclamped) of the hit primitives for direction d;
    ``basis`` maps an SH degree to the basis of the (fixed) ray direction, precomputed once."""
    coeffs = shape.eval_attribute_x("sh_coeffs", si, active)
    degree = int(round((coeffs.shape[0] // 3) ** 0.5)) - 1
    ys = basis[degree] if basis is not None and degree in basis else dr.sh_eval(d, degree)
    color = mi.Color3f(0.0)
    for i, y in enumerate(ys):
        color += y * mi.Color3f(coeffs[3 * i], coeffs[3 * i + 1], coeffs[3 * i + 2])
    return color + 0.5


def ray_scale(scene) -> mi.Float:
    """Length to give ray directions for the BVH: per Gaussian shape, the geometric mean over every
    axis of every Gaussian of its candidate semi-axis (the shape's ``extent`` times its BVH scale),
    and of those the smallest, so that the whitened direction Mitsuba's intersection works with
    has a length near 1 for the shape of the smallest Gaussians and below 1 for the others (1
    without Gaussians). A shorter whitened direction is harmless where the Gaussians are large
    (few whitened units away); a longer one is what loses small Gaussians: with one mean over a
    human of 2-8 mm Gaussians and a cloud of 2-10 cm ones beside it, 18-40 % of the rays through
    the human missed their Gaussian (``bench/candidate_misses.py --mixed``)."""
    out = None
    for shape in scene.shapes():
        if not shape.is_ellipsoids():
            continue
        data = dr.detach(shape_param(shape, "data"))
        n = dr.width(data) // 10
        if n == 0:
            continue
        idx = dr.arange(mi.UInt32, n) * 10
        total = mi.Float(0.0)
        for axis in (3, 4, 5):
            s = dr.gather(mi.Float, data, idx + axis)
            total += dr.sum(dr.log(dr.maximum(s * shape_extent(shape), 1e-12)))
        g = dr.exp(total / (3 * n))
        out = g if out is None else dr.minimum(out, g)
    return out if out is not None else mi.Float(1.0)
