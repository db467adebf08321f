from __future__ import annotations  # Delayed parsing of type annotations

import drjit as dr
import mitsuba as mi

import numpy as np

from mi_msdi.plugins import tiles as tiling
from mi_msdi.plugins.common import (
    HIT_RECORD_LIMIT,
    MAX_RECORD_DEPTH,
    PRIM_BITS,
    SLOT_BITS,
    VOLPRIM_RESTART,
    gaussian_alpha,
    gaussian_at,
    next_candidate,
    ray_scale,
    restart_offset,
    sh_color,
    shape_extent,
    shape_param,
    step_past,
)

RBIntegrator = mi.ad.integrators.common.RBIntegrator
mis_weight = mi.ad.integrators.common.mis_weight  # the power heuristic, 0 where it is 0/0


class GaussianRFIntegrator(RBIntegrator):
    r"""
    .. _integrator-gaussian_rf:

    Gaussian radiance-field integrator with lit surfaces (:monosp:`gaussian_rf`)
    ----------------------------------------------------------------------------

    .. pluginparameters::

     * - max_depth
       - |int|
       - Maximum number of Gaussians composited along a camera ray (-1: unbounded).
         (Default: 64)

     * - srgb_primitives
       - |bool|
       - Treat the SH colours of the Gaussians as display-referred sRGB (the 3DGS convention)
         and convert each primitive's colour to linear *before* compositing, so that the
         adjoint is exact. With ``false`` the SH colour is used as linear radiance (what
         ``volprim_rf_basic`` does with ``srgb_primitives=false``). (Default: true)

     * - min_throughput
       - |float|
       - A ray stops once its transmittance falls below this value. (Default: 0.01)

     * - shadows
       - |bool|
       - Trace shadow rays from shaded surfaces through the Gaussians (their transmittance
         attenuates the light: Gaussians cast shadows) and against other surfaces. (Default: true)

     * - hide_emitters
       - |bool|
       - Do not show the environment emitter on camera-ray misses. (Default: false)

     * - skip_rehits
       - |bool|
       - Composite each Gaussian once per ray even if the shell intersection finds a shell the
         ray has just entered again (Mitsuba's ellipsoid intersection does for small shells,
         see ``common.py``). (Default: true)

     * - volprim_compatible
       - |bool|
       - Reproduce ``volprim_rf_basic`` exactly (for comparisons): the shape's hits as Mitsuba
         finds them, α = min(opacity·ρ, 0.9999) cut off at the shell, rays restarted 1e-4 m past
         each hit. Use it on scenes in Mitsuba's plain layout (``ellipsoids_dict(exact=False)``
         or a PLY). (Default: false)

     * - camera_rays
       - |string|
       - How camera rays find their Gaussians. ``auto``: through screen-space tile lists
         (``tiles.py``: candidates binned once per render by their exact projected bounds,
         walked front to back with a k-buffer that keeps the candidate-entry order) where the
         rays all start at a ``perspective`` sensor's position (in ``render``, ``render_backward``
         and ``render_forward`` alike); else, and with
         ``walk``, one BVH traversal per composited Gaussian. Both composite the same Gaussians
         in the same order (images agree to > 120 dB, gradients to 1e-5). (Default: auto)

     * - tile_size
       - |int|
       - Tile edge in pixels for ``camera_rays="auto"``; 0: the median projected diameter of the
         candidates in the image, 1–16 px (``tiles.tile_for``: a ray then tests a few list
         entries per candidate it enters). (Default: 0)

     * - k_buffer
       - |int|
       - Entered candidates a camera ray keeps pending to composite them in entry order; more
         pending at once go nearest first. The procedural human's overlapping skin Gaussians need
         32 to be exact (its image 6e-6 from the float64 reference; 8: 0.016, 16: 0.011); on a
         200k cloud 32 costs 20 % over 8. (Default: 32)

     * - aovs
       - |bool|
       - Append two channels: ``alpha`` (1 − transmittance of the Gaussians, 1 on surfaces) and
         ``depth`` (opacity-weighted mean distance along the camera ray). (Default: false)

     * - matte
       - |bool|
       - Append a last channel ``matte``: 1 − the transmittance of the Gaussians alone (their
         coverage, 0 where only a surface is seen), to composite the Gaussians over another
         background. (Default: false)

    The camera ray composites every ellipsoid Gaussian (Mitsuba's ``ellipsoids`` shape, also
    what ``gaussian_human`` creates) front to back with the 3D Gaussian ray tracing model: the
    density is taken at its peak along the ray, continuously truncated at the shell,
    α = min(opacity·(ρ − ρ_e)/(1 − ρ_e), 0.9999) with ρ_e the density at ``extent`` standard
    deviations, and the emitted colour is ``max(SH(d) + 0.5, 0)``. The Gaussians are found
    through candidate shells and evaluated exactly, in candidate-entry order (``common.py``:
    Mitsuba 3.9's own ellipsoid intersection misses many rays through small shells). When the ray meets an ordinary surface
    (any mesh), the Gaussians in front of it occlude it, and the surface is shaded by its BSDF
    under one emitter sample of the scene's emitters (direct illumination) with a shadow ray
    that is attenuated by the Gaussians' transmittance and blocked by other surfaces. Emissive
    surfaces and, on a miss, the environment emitter are added. The result is linear
    radiance.

    Compared with ``volprim_rf_basic``: the same image on Gaussian-only scenes (with
    ``srgb_primitives=false`` there and here), but meshes are shaded instead of ending the
    path in black, emitters are used, and the sRGB conversion happens per primitive, where its
    Jacobian is part of the adjoint (``volprim_rf_basic`` converts the final sum and ignores
    that Jacobian, which makes its gradients about 5x too large).

    The adjoint is PRB-style (radiative backpropagation, O(1) memory in the number of
    Gaussians): ``render_backward()`` and ``render_forward()`` trace a primal pass that records
    which Gaussians each ray composited (4 bytes per Gaussian and ray, up to ``max_depth`` per
    ray, when that fits ``common.HIT_RECORD_LIMIT``; else the adjoint walks the BVH again), and
    the adjoint pass replays that list, evaluated from the camera origin (``gaussian_alpha`` does
    not depend on where along the ray its origin lies). The record travels from one pass to the
    other as the passes' state (``sample``'s ``state_out`` / ``state_in``): the integrator holds
    its configuration only, and a ``render()`` before a ``render_backward()`` changes nothing.
    The render alone is 1.9-2.8x faster than ``volprim_rf_basic``'s, render plus backward
    2.6-2.7x (``bench/RESULTS.md``).
    Gradients reach
    the Gaussians' data (centres, scales, rotations), opacities and SH coefficients, and the BSDF parameters of shaded surfaces. Not differentiated: shadow-ray
    transmittance (shadows are treated as constant in the adjoint), emitters, the camera, and
    the AOVs.

    .. tabs::

        .. code-tab:: xml

            <integrator type="gaussian_rf">
                <integer name="max_depth" value="64"/>
                <boolean name="aovs" value="true"/>
            </integrator>

        .. code-tab:: python

            import mi_msdi  # registers the plugin
            integrator = mi.load_dict({'type': 'gaussian_rf', 'aovs': True})
    """

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        max_depth = int(props.get("max_depth", 64))
        if max_depth < 0 and max_depth != -1:
            raise ValueError('gaussian_rf: "max_depth" must be -1 (unbounded) or >= 0')
        self.max_depth = mi.UInt32(max_depth if max_depth != -1 else 0xFFFFFFFF)
        self.srgb_primitives = bool(props.get("srgb_primitives", True))
        self.min_throughput = float(props.get("min_throughput", 0.01))
        self.shadows = bool(props.get("shadows", True))
        self.hide_emitters = bool(props.get("hide_emitters", False))
        self.with_aovs = bool(props.get("aovs", False))
        self.matte = bool(props.get("matte", False))
        self.skip_rehits = bool(props.get("skip_rehits", True))
        self.volprim = bool(props.get("volprim_compatible", False))
        self.camera_rays = str(props.get("camera_rays", "auto"))
        if self.camera_rays not in ("auto", "walk"):
            raise ValueError(f'gaussian_rf: "camera_rays" must be "auto" or "walk", not "{self.camera_rays}"')
        self.tile_size = int(props.get("tile_size", 0))
        self.k_buffer = int(props.get("k_buffer", 32))
        if self.tile_size < 0 or self.k_buffer < 1:
            raise ValueError('gaussian_rf: "tile_size" must be >= 0 (0: automatic) and "k_buffer" >= 1')

    def _pinhole(self, scene, ray, width: int):
        """(camera position, frame, film size) where camera rays ``ray`` may walk tile lists:
        ``camera_rays="auto"`` and every ray on a line through the position of one of the scene's
        ``perspective`` sensors (its rays start on the near-clip plane) whose film has ``width``
        rays' worth of pixels times samples — the rays of ``render``, ``render_backward`` and
        ``render_forward`` alike; else None (the BVH walk). Found from the call's own arguments:
        the integrator keeps no per-call state. (Were two sensors to match, either frame projects
        every ray exactly: the tile lists are built from the rays' own image-plane coordinates.)"""
        if self.camera_rays != "auto" or self.volprim or width == 0:
            return None
        candidates = []
        for sensor in scene.sensors():
            size = tuple(int(v) for v in sensor.film().crop_size())
            if sensor.class_name() == "PerspectiveCamera" and width % (size[0] * size[1]) == 0:
                m = np.array(sensor.world_transform().matrix, np.float64)  # (4,4,1)
                candidates.append((*tiling.camera_frame(m.reshape(4, 4) if m.size == 16 else m[..., 0]), size))
        if not candidates:
            return None
        d = dr.normalize(ray.d)  # how far the rays' lines pass from each candidate's position, in one kernel
        far = [dr.max(dr.norm(dr.cross(ray.o - mi.Point3f(*(float(x) for x in c[0])), d))) for c in candidates]
        dr.eval(*far)
        for c, f in zip(candidates, far):
            if float(f[0]) <= 1e-5 * (1.0 + float(np.abs(c[0]).max())):
                return c
        return None

    def aov_names(self):
        return (["alpha", "depth"] if self.with_aovs else []) + self.matte_names()

    def matte_names(self):
        return ["matte"] if self.matte else []

    @staticmethod
    def _sh_degree(shape) -> int | None:
        """SH degree of an ellipsoids shape, from its parameter sizes."""
        p = mi.traverse(shape)
        keys = {k.split(".")[-1]: k for k in p.keys()}
        if "sh_coeffs" not in keys or "data" not in keys:
            return None
        n = dr.width(p[keys["data"]]) // 10
        k = dr.width(p[keys["sh_coeffs"]]) // (3 * max(n, 1))
        deg = int(round(k**0.5)) - 1
        return deg if (deg + 1) ** 2 == k else None

    # ------------------------------------------------------------------------------------------
    # Gaussian model
    # ------------------------------------------------------------------------------------------

    def ray_scale(self, scene):
        """Length of the BVH rays' direction (``common.ray_scale``; 1 when volprim-compatible)."""
        return mi.Float(1.0) if self.volprim else ray_scale(scene)

    def offset(self, p):
        """How far past a hit the ray continues."""
        return mi.Float(VOLPRIM_RESTART) if self.volprim else restart_offset(p)

    def surface_hit(self, scene, ray, active, lam=None):
        """Where ``ray`` (unit direction) meets the scene, found with the compositing loop's
        scaled direction (a unit one lets Mitsuba's ellipsoid test report a shell the loop did
        not see), with ``t`` and ``wi`` for the unit direction. ``lam``: the trace's ray scale."""
        lam = self.ray_scale(scene) if lam is None else lam
        scaled = mi.Ray3f(ray)
        scaled.d = ray.d * lam
        scaled.maxt = ray.maxt / lam
        si = scene.ray_intersect(scaled, ray_flags=mi.RayFlags.All, coherent=False, active=active)
        si.t = si.t * lam
        si.wi = si.to_local(-ray.d)
        return si

    @staticmethod
    def miss(d: mi.Vector3f) -> mi.SurfaceInteraction3f:
        """What a ray of direction ``d`` that leaves a scene of Gaussians only ends on: nothing
        (the environment), as ``ray_intersect`` reports a miss."""
        si = dr.zeros(mi.SurfaceInteraction3f)
        si.t = mi.Float(dr.inf)
        si.wi = -d
        return si

    def eval_gaussian(
        self, si: mi.SurfaceInteraction3f, o: mi.Point3f, d: mi.Vector3f, active: mi.Bool, basis=None, only=None
    ):
        """Colour (linear if ``srgb_primitives``), transmittance 1 − α and distance of the density
        peak from ``o`` along the unit direction ``d``, for the hit Gaussians; ``only``: the scene's one
        Gaussian shape, called directly instead of through a virtual call."""
        srgb, hard = self.srgb_primitives, self.volprim

        def gather(shape, si, o, d, active, basis):
            if shape is not None and shape.is_ellipsoids():
                center, scale, rot, opacity, extent = gaussian_at(shape, si, active)
                alpha, t_peak = gaussian_alpha(center, scale, rot, opacity, extent, o, d, hard)
                seen = active & (alpha > 0)  # candidates the ray passes outside of load no colour
                color = dr.maximum(sh_color(shape, si, d, seen, basis), 0.0)
                if srgb:
                    color = mi.Color3f(*(mi.math.srgb_to_linear(color[c]) for c in range(3)))
                return color, 1.0 - alpha, t_peak
            return mi.Color3f(0.0), mi.Float(1.0), mi.Float(0.0)

        if only is not None:  # the scene's one Gaussian shape: no virtual call
            return gather(only, si, o, d, active, basis)
        # (wide values reach a dispatched function only as arguments, so basis is passed)
        return dr.dispatch(si.shape, gather, si, o, d, active, basis)

    @dr.syntax
    def march(self, scene: mi.Scene, ray: mi.Ray3f, active: mi.Bool, lam=None):
        """Walk a ray (unit direction) through the Gaussians up to ``ray.maxt``.

        Returns the Gaussians' transmittance (grey), the ray restarted at its last origin
        (re-intersect it to get what stopped it) and whether a surface stopped it."""
        d = mi.Vector3f(ray.d)
        lam = self.ray_scale(scene) if lam is None else lam
        bvh = mi.Ray3f(ray.o, d * lam, ray.maxt / lam)  # see common.py
        active = mi.Bool(active)
        T = mi.Float(1.0)
        blocked = mi.Bool(False)
        n = mi.UInt32(0)
        last_shape, last_prim = mi.UInt32(0), mi.UInt32(0xFFFFFFFF)
        while active:
            si, valid, gauss, new, last_shape, last_prim = next_candidate(
                scene, bvh, last_shape, last_prim, active, self.skip_rehits
            )
            blocked |= valid & ~gauss
            _, tr, _ = self.eval_gaussian(si, bvh.o, d, new)
            T[new] *= tr
            bvh = step_past(bvh, si, d, self.offset(si.p), lam, gauss)
            n += 1
            active &= gauss & (T > self.min_throughput) & (n < 2 * self.max_depth)
        out = mi.Ray3f(ray)  # the caller's ray (time, wavelengths) restarted at the last origin
        out.o, out.maxt = bvh.o, bvh.maxt * lam
        return T, out, blocked

    def shadow_transmittance(self, scene: mi.Scene, ray: mi.Ray3f, active: mi.Bool, lam=None) -> mi.Float:
        """Visibility along a shadow ray: the Gaussians' transmittance, 0 if a surface blocks."""
        T, _, blocked = self.march(scene, ray, active, lam)
        return dr.select(blocked, 0.0, T)

    def shade_surface(self, scene, sampler, si, active, lam=None):
        """Emission plus direct illumination at a surface hit (or the environment on a miss).

        Direct light: one sample of *every* emitter, combined by the power heuristic with one
        BSDF sample (which also sees environment and area lights through the Gaussians).
        Differentiable in the BSDF parameters; visibility is not differentiated."""
        L = mi.Spectrum(0.0)
        emitter = si.emitter(scene, active)
        on_surface = active & si.is_valid()
        show = on_surface | (active & ~si.is_valid() & (not self.hide_emitters))
        L += dr.select(show, emitter.eval(si, show), 0.0)
        emitters = scene.emitters()
        if not emitters:
            return L
        ctx = mi.BSDFContext()
        bsdf = si.bsdf()
        any_smooth = False
        for em in emitters:
            delta = mi.has_flag(em.flags(), mi.EmitterFlags.Delta)
            any_smooth |= not delta
            ds, w = em.sample_direction(si, sampler.next_2d(on_surface), on_surface)
            lit = on_surface & (ds.pdf != 0)
            f, bsdf_pdf = bsdf.eval_pdf(ctx, si, si.to_local(ds.d), lit)
            mis = 1.0 if delta else mis_weight(ds.pdf, bsdf_pdf)
            vis = mi.Float(1.0)
            if self.shadows:
                with dr.suspend_grad():
                    sray = si.spawn_ray(ds.d)
                    sray.maxt = dr.select(dr.isinf(ds.dist), dr.inf, ds.dist * (1.0 - mi.math.ShadowEpsilon))
                    vis = self.shadow_transmittance(scene, sray, lit, lam)
            L += dr.select(lit, f * w * vis * mis, 0.0)
        if any_smooth:  # BSDF sampling toward environment / area lights
            bs, fw = bsdf.sample(ctx, si, sampler.next_1d(on_surface), sampler.next_2d(on_surface), on_surface)
            ok = on_surface & (bs.pdf > 0)
            with dr.suspend_grad():
                bray = si.spawn_ray(si.to_world(bs.wo))
                T, bray, _ = self.march(scene, bray, ok, lam) if self.shadows else (mi.Float(1.0), bray, mi.Bool(False))
                si_e = self.surface_hit(scene, bray, ok, lam)
                em_hit = si_e.emitter(scene, ok)
                Le = em_hit.eval(si_e, ok)
                ds = mi.DirectionSample3f(scene, si_e, si)
                pdf_e = em_hit.pdf_direction(si, ds, ok & ~mi.has_flag(bs.sampled_type, mi.BSDFFlags.Delta))
                mis = mis_weight(bs.pdf, pdf_e)
            L += dr.select(ok & (em_hit != None), fw * Le * T * mis, 0.0)  # noqa: E711
        return L

    # ------------------------------------------------------------------------------------------
    # Path loop (PRB-style)
    # ------------------------------------------------------------------------------------------

    def sample(self, mode, scene, sampler, ray, δL, state_in, active, **kwargs):
        """One pass of the camera rays (Mitsuba's ``sample`` protocol). The primal pass returns as
        its state the radiance and the hit record (where it fits); the adjoint pass of
        ``render_backward`` / ``render_forward`` receives that state and replays the record. Tiled
        rays without a record (an unbounded ``max_depth``, a record over ``HIT_RECORD_LIMIT``): the
        adjoint pass walks the BVH against the radiance of a primal walk of its own (with the
        tiles' radiance, the candidates a walk loses within a restart offset of another would
        leave a biased residual)."""
        primal = mode == dr.ADMode.Primal
        L_in, replay, redo = (None, None, False) if primal else state_in
        if redo:
            (L_in, _, _, _), _, _ = self._sample(
                dr.ADMode.Primal, scene, sampler.clone(), ray, None, None, active, tile=False
            )
        out, rec, tiled = self._sample(
            mode, scene, sampler, ray, δL, L_in, active, record=primal and not self.volprim, replay=replay, **kwargs
        )
        L, valid, aovs, state = out
        if rec is not None:  # one kernel for the radiance and the record (else the adjoint's gathers walk again)
            dr.schedule(L, aovs, rec)
        return L, valid, aovs, ((state, rec, tiled and rec is None) if primal else state)

    @staticmethod
    def _composite(mode, L, δL, β, color, tr, where):
        """One Gaussian (``color``, transmittance ``tr``) onto the ray's state where ``where``:
        the primal pass adds its emission; the adjoint pass removes it from the primal radiance
        (PRB) and propagates ``δL`` through it. Returns ``L, δL, β``."""
        primal = mode == dr.ADMode.Primal
        with dr.resume_grad(when=not primal):
            Le = (β * (1.0 - tr)) * color
            Le[~dr.isfinite(Le)] = 0.0
        L = dr.select(where, (L + Le) if primal else (L - Le), L)
        β = dr.select(where, β * tr, β)
        if not primal:
            with dr.resume_grad():
                Lo = Le + L * tr / dr.detach(tr)  # this Gaussian's emission and what it attenuates
                Lo = dr.select(where & dr.isfinite(Lo), Lo, 0.0)
                if mode == dr.ADMode.Backward:
                    dr.backward_from(δL * Lo, flags=dr.ADFlag.Default | dr.ADFlag.AllowNoGrad)
                else:
                    δL = δL + dr.forward_to(Lo, flags=dr.ADFlag.Default | dr.ADFlag.AllowNoGrad)
        return L, δL, β

    def _record_slots(self, scene, width: int) -> int | None:
        """Slots per ray of the hit record (``max_depth``), or None where it cannot be kept: an
        unbounded or too deep walk, more Gaussian shapes or Gaussians than the codes hold, or
        more memory than ``HIT_RECORD_LIMIT``."""
        k = int(self.max_depth[0])
        clouds = [shape for shape in scene.shapes() if shape.is_ellipsoids()]
        if (
            not clouds
            or not 0 < k <= MAX_RECORD_DEPTH
            or width * k > HIT_RECORD_LIMIT
            or len(clouds) > 1 << SLOT_BITS
            or max(shape.primitive_count() for shape in clouds) >= 1 << PRIM_BITS
        ):
            return None
        return k

    def _tile_lists(self, clouds, ray, camera):
        """The tile lists of the Gaussian shapes ``clouds`` for camera rays ``ray`` (unit
        directions) of the pinhole ``camera`` (``tiles.bin_candidates``), as Dr.Jit arrays with
        each ray's list range; None where they do not apply (the caller walks the BVH)."""
        position, frame, (width, height) = camera
        axes = [mi.Vector3f(*(dr.opaque(mi.Float, float(x)) for x in frame[i])) for i in range(3)]
        z = dr.dot(ray.d, axes[2])
        u, v = dr.dot(ray.d, axes[0]) / z, dr.dot(ray.d, axes[1]) / z
        extents = [dr.min(z), dr.min(u), dr.max(u), dr.min(v), dr.max(v)]
        dr.eval(u, v, *extents)
        z_min, u0, u1, v0, v1 = (float(x[0]) for x in extents)
        if dr.width(z) == 0 or not z_min > 1e-6:
            return None
        parts = [
            tiling.candidate_geometry(shape_param(shape, "data"), shape_extent(shape), position, frame)
            for shape in clouds
        ]
        geometry = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        size = self.tile_size or tiling.tile_for(geometry, (u1 - u0) / width)
        grid = tiling.grid_for(u0, u1, v0, v1, width, height, size)
        lists = tiling.bin_candidates(geometry, grid)
        if lists is None:
            return None
        codes = np.concatenate(
            [np.arange(len(p["bound"]), dtype=np.uint32) | np.uint32(slot << PRIM_BITS) for slot, p in enumerate(parts)]
        )
        # the grid enters the kernels as opaque values: literals would change with every frame's
        # tile size and camera and recompile the render kernel each time
        f = lambda x: dr.opaque(mi.Float, float(x))  # noqa: E731
        tx = mi.UInt32(dr.clip(dr.floor((u - f(grid.u0)) / f(grid.du)), 0, f(grid.gx - 1)))
        ty = mi.UInt32(dr.clip(dr.floor((v - f(grid.v0)) / f(grid.dv)), 0, f(grid.gy - 1)))
        tile = ty * dr.opaque(mi.UInt32, grid.gx) + tx
        start = mi.UInt32(lists.start)
        w = lists.whiten.reshape(-1, 3, 3)
        return {
            "index": mi.UInt32(lists.index),
            "bound": mi.Float(lists.bound),
            "code": mi.UInt32(codes),
            "center": mi.Float(lists.center.ravel()),
            "rows": [mi.Float(np.ascontiguousarray(w[:, r]).ravel()) for r in range(3)],
            "begin": dr.gather(mi.UInt32, start, tile),
            "end": dr.gather(mi.UInt32, start, tile + 1),
            "position": mi.Point3f(*(f(x) for x in position)),
        }

    @staticmethod
    def _entry(lists, g, o, d, active):
        """Whether the ray o + t d (d unit) enters candidate ``g`` ahead of o, and the entry
        distance (0 where o is inside it), computed from the ray's closest approach to the
        centre as in ``gaussian_alpha`` (float32 keeps a small candidate's entry far from o).
        Returns ``hit, t``."""
        c = dr.gather(mi.Point3f, lists["center"], g, active)
        rows = [dr.gather(mi.Vector3f, r, g, active) for r in lists["rows"]]
        co = c - o
        tc = dr.dot(co, d)
        p = d * tc - co  # the ray's closest point to the centre, relative to it
        q = mi.Vector3f(*(dr.dot(r, p) for r in rows))
        dw = mi.Vector3f(*(dr.dot(r, d) for r in rows))
        a = dr.squared_norm(dw)
        tn = -dr.dot(q, dw) / a
        m2 = dr.squared_norm(dr.fma(dw, tn, q))
        half = dr.safe_sqrt((1.0 - m2) / a)
        t_out = tc + tn + half
        return active & (m2 < 1.0) & (t_out > 0), dr.maximum(tc + tn - half, 0.0)

    @staticmethod
    def first_surface(scene, o, d, active) -> mi.SurfaceInteraction3f:
        """The first non-Gaussian surface along o + t d (d unit), ignoring the Gaussians: traced
        in a scene of the scene's other shapes, built for this call (the shapes are shared, so
        their BSDFs and emitters are the scene's; a few milliseconds for small meshes)."""
        others = {f"shape_{i}": shape for i, shape in enumerate(scene.shapes()) if not shape.is_ellipsoids()}
        return mi.load_dict({"type": "scene", **others}).ray_intersect(
            mi.Ray3f(o, d), ray_flags=mi.RayFlags.All, coherent=True, active=active
        )

    def _tiled_walk(
        self, mode, lists, o0, d0, t_surface, active, L, δL, β, basis, only, cloud_ids, codes, lane, track_depth
    ):
        """The compositing walk of camera rays through their tile lists with a k-buffer
        (``tiles.py``) up to ``t_surface``: per iteration, the nearest pending candidate is
        composited once no later list entry can be entered before it (or the buffer is full),
        then the next list entry is tested and, if entered, inserted. Returns ``L, β, depth,
        z_acc, ended``."""
        K = self.k_buffer
        t0 = dr.dot(o0 - lists["position"], d0)  # the ray's origin past the camera (near clip)
        mask = mi.UInt32((1 << PRIM_BITS) - 1)
        big = mi.Float(dr.inf)

        def cond(j, count, bt, bc, L, β, depth, z, active):
            return active

        def body(j, count, bt, bc, L, β, depth, z, active):
            more = active & (j < lists["end"])
            g = dr.gather(mi.UInt32, lists["index"], j, more)
            s = dr.select(more, dr.gather(mi.Float, lists["bound"], g, more) - t0, big)
            pop = active & (count > 0) & ((count == K) | (bt[0] <= s))
            si = dr.zeros(mi.SurfaceInteraction3f)
            si.prim_index = bc[0] & mask
            si.shape = dr.reinterpret_array(mi.ShapePtr, dr.gather(mi.UInt32, cloud_ids, bc[0] >> PRIM_BITS, pop))
            color, tr, t_peak = self.eval_gaussian(si, o0, d0, pop, basis, only)
            if track_depth:
                z = dr.select(pop, z + β * (1.0 - tr) * t_peak, z)
            L, _, β = self._composite(mode, L, δL, β, color, tr, pop)
            if codes is not None:
                dr.scatter(codes, bc[0], lane + depth, pop)
            depth = dr.select(pop, depth + 1, depth)
            count = dr.select(pop, count - 1, count)
            bt = [dr.select(pop, bt[i + 1] if i + 1 < K else big, bt[i]) for i in range(K)]
            bc = [dr.select(pop, bc[i + 1] if i + 1 < K else mi.UInt32(0), bc[i]) for i in range(K)]
            # the next list entry: entered? then into the buffer, sorted by entry distance
            hit, t = self._entry(lists, g, o0, d0, more)
            ins = hit & (t < t_surface)  # the walk stops at the first surface
            code = dr.gather(mi.UInt32, lists["code"], g, ins)
            before = [ins & (t < bt[i]) for i in range(K)]
            nt = [dr.select(before[i], (bt[i - 1] if i else t), bt[i]) for i in range(K)]
            nc = [dr.select(before[i], (bc[i - 1] if i else code), bc[i]) for i in range(K)]
            for i in range(1, K):  # slot i takes the new entry where it goes between i-1 and i
                first = before[i] & ~before[i - 1]
                nt[i] = dr.select(first, t, nt[i])
                nc[i] = dr.select(first, code, nc[i])
            count = dr.select(ins, count + 1, count)
            j = dr.select(more, j + 1, j)
            active &= (β > self.min_throughput) & (depth < self.max_depth) & ((j < lists["end"]) | (count > 0))
            return j, count, nt, nc, L, β, depth, z, active

        state = (
            mi.UInt32(lists["begin"]),
            mi.UInt32(0),
            [mi.Float(big) for _ in range(K)],
            [mi.UInt32(0) for _ in range(K)],
            L,
            β,
            mi.UInt32(0),
            mi.Float(0.0),
            mi.Bool(active),
        )
        j, count, bt, bc, L, β, depth, z, _ = dr.while_loop(state, cond, body, label="Gaussian compositing (tiles)")
        ended = active & (β > self.min_throughput) & (depth < self.max_depth)
        return L, β, depth, z, ended

    @dr.syntax
    def _sample(self, mode, scene, sampler, ray, δL, state_in, active, record=False, replay=None, tile=True, **kwargs):
        """The compositing walk of ``sample``; returns (its result, the hit record or None, whether
        the rays walked tile lists). ``record``: keep which Gaussians each ray composited (primal
        pass); ``replay``: such a record of the same rays, walked instead of the BVH (adjoint
        pass); ``tile``: camera rays of a perspective sensor may walk tile lists (primal pass)."""
        primal = mode == dr.ADMode.Primal
        ray = mi.Ray3f(dr.detach(ray))
        active = mi.Bool(active)
        if not primal:
            active &= dr.any(δL != 0)
        # What the scene needs beyond Gaussian compositing (decided once, at trace time)
        has_surfaces = any(not shape.is_ellipsoids() for shape in scene.shapes())
        clouds = [shape for shape in scene.shapes() if shape.is_ellipsoids()]
        # one Gaussian shape: call it directly in the primal pass (the adjoint pass is faster
        # through dr.dispatch, measured: 2.28 s vs 2.68 s at 200k Gaussians)
        only = clouds[0] if len(clouds) == 1 and primal else None
        # SH basis of the (fixed) camera-ray direction, once per ray instead of once per hit
        d0 = mi.Vector3f(ray.d)
        o0 = mi.Point3f(ray.o)
        basis = {deg: dr.sh_eval(d0, deg) for deg in {self._sh_degree(c) for c in clouds} if deg is not None}
        lam = self.ray_scale(scene)  # the BVH sees the ray with direction d0 * lam (common.py)
        ray = mi.Ray3f(ray.o, d0 * lam)
        shade_end = has_surfaces or (scene.environment() is not None and not self.hide_emitters)
        track_depth = self.with_aovs

        # the hit record: per ray, the composited Gaussians in order as codes prim | slot << PRIM_BITS
        # (slot: the index among the scene's Gaussian shapes), their number, where the walk ended
        width = dr.width(ray)
        slots = self._record_slots(scene, width) if (record or replay is not None) else None
        if replay is not None and (slots is None or dr.width(replay[0]) != width * slots):
            replay = None  # not these rays (another sensor or spp): walk the BVH
        record = record and slots is not None
        lane = dr.arange(mi.UInt32, width) * (slots or 0)
        ids = [dr.reinterpret_array(mi.UInt32, mi.ShapePtr(c))[0] for c in clouds]  # registry ids
        cloud_ids = mi.UInt32(ids) if ids else None
        codes = dr.zeros(mi.UInt32, width * slots) if record else None

        L = mi.Spectrum(0.0 if primal else state_in)
        δL = mi.Spectrum(δL if δL is not None else 0)
        β = mi.Float(1.0)  # transmittance so far (Gaussians are grey absorbers)
        depth = mi.UInt32(0)  # Gaussians composited
        t_acc = mi.Float(0.0)  # distance travelled by the ray origin
        z_acc = mi.Float(0.0)  # opacity-weighted depth
        ended = mi.Bool(False)  # stopped at a surface or escaped: shade after the loop

        # camera rays of a pinhole camera: tile lists (tiles.py), and the surfaces found apart
        lists, si_end = None, None
        camera = self._pinhole(scene, ray, width) if primal and tile and len(clouds) > 0 else None
        if camera is not None:
            lists = self._tile_lists(clouds, mi.Ray3f(o0, d0), camera)

        if lists is not None:
            if has_surfaces:
                si_end = self.first_surface(scene, o0, d0, active)
            stop = si_end.t if si_end is not None else mi.Float(dr.inf)
            L, β, depth, z_acc, ended = self._tiled_walk(
                mode, lists, o0, d0, stop, active, L, δL, β, basis, only, cloud_ids, codes, lane, track_depth
            )
            ended &= mi.Bool(shade_end)
            rec = (codes, depth, o0, ended, True) if record else None
        elif replay is None:
            last_shape = mi.UInt32(0)  # the primitive composited last (see below)
            last_prim = mi.UInt32(0xFFFFFFFF)
            steps = mi.UInt32(0)
            while dr.hint(active, label=f"Gaussian compositing ({mode.name})"):
                si, _, hit, gauss, last_shape, last_prim = next_candidate(
                    scene, ray, last_shape, last_prim, active, self.skip_rehits, coherent=steps == 0
                )
                if shade_end:
                    ended |= active & ~hit
                if record:
                    slot = mi.UInt32(0)
                    shape_id = dr.reinterpret_array(mi.UInt32, si.shape)
                    for k in range(1, len(clouds)):
                        slot = dr.select(shape_id == ids[k], k, slot)
                    dr.scatter(codes, si.prim_index | (slot << PRIM_BITS), lane + depth, gauss)

                with dr.resume_grad(when=not primal):
                    color, tr, t_peak = self.eval_gaussian(si, ray.o, d0, gauss, basis, only)
                off = self.offset(si.p)
                if track_depth:
                    z_acc[gauss] += dr.detach(β * (1.0 - tr) * (t_acc + t_peak))
                    t_acc[hit] += si.t * lam + off
                L, δL, β = self._composite(mode, L, δL, β, color, tr, gauss)
                ray = step_past(ray, si, d0, off, lam, hit)
                depth[gauss] += 1
                steps += 1
                active &= hit & (β > self.min_throughput) & (depth < self.max_depth)
                if self.skip_rehits:
                    active &= steps < 2 * self.max_depth
            rec = (codes, depth, ray.o, ended, False) if record else None
        else:  # the adjoint pass replays the primal pass's walk: no BVH traversal
            codes, count, end_o, end_flag, tiled = replay
            ended = active & end_flag
            if tiled and has_surfaces:  # found apart from the Gaussians, as the tiled primal pass did
                si_end = self.first_surface(scene, o0, d0, ended)
            ray.o = mi.Point3f(end_o)
            active &= count > 0
            while dr.hint(active, label=f"Gaussian compositing, replayed ({mode.name})"):
                code = dr.gather(mi.UInt32, codes, lane + depth, active)
                si = dr.zeros(mi.SurfaceInteraction3f)
                si.prim_index = code & ((1 << PRIM_BITS) - 1)
                si.shape = dr.reinterpret_array(mi.ShapePtr, dr.gather(mi.UInt32, cloud_ids, code >> PRIM_BITS, active))
                with dr.resume_grad():
                    color, tr, _ = self.eval_gaussian(si, o0, d0, active, basis)
                L, δL, β = self._composite(mode, L, δL, β, color, tr, active)
                depth[active] += 1
                active &= depth < count
            rec = None

        # Shade what the rays ended on: a surface (re-intersected from the last origin) or the
        # environment. The Gaussians in front scale it by β.
        surface = mi.Bool(False)
        t_surface = mi.Float(0.0)
        if shade_end:
            if si_end is not None:
                si = si_end
            elif has_surfaces:
                si = self.surface_hit(scene, mi.Ray3f(ray.o, d0, ray.time, ray.wavelengths), ended, lam)
            else:
                si = self.miss(d0)
            surface = ended & si.is_valid()
            t_surface = si.t
            with dr.resume_grad(when=not primal):
                Ls = β * self.shade_surface(scene, sampler, si, ended, lam)
                Ls = dr.select(ended & dr.isfinite(Ls), Ls, 0.0)
                if primal:
                    L += Ls
                elif mode == dr.ADMode.Backward:
                    dr.backward_from(δL * Ls, flags=dr.ADFlag.Default | dr.ADFlag.AllowNoGrad)
                else:
                    δL += dr.forward_to(Ls, flags=dr.ADFlag.Default | dr.ADFlag.AllowNoGrad)

        aovs = []
        if self.with_aovs:
            gauss_alpha = 1.0 - β
            alpha = dr.select(surface, 1.0, gauss_alpha)
            z = z_acc + dr.select(surface, β * (t_acc + t_surface), 0.0)
            aovs = [alpha, dr.select(alpha > 0, z / alpha, 0.0)]
        if self.matte:
            aovs.append(1.0 - β)
        return ((L if primal else δL), mi.Bool(True), aovs, L), rec, lists is not None

    def to_string(self):
        return (
            f"GaussianRFIntegrator[max_depth={self.max_depth}, srgb_primitives={self.srgb_primitives}, "
            f"skip_rehits={self.skip_rehits}, volprim_compatible={self.volprim}, "
            f"shadows={self.shadows}, aovs={self.with_aovs}]"
        )


def register():
    mi.register_integrator("gaussian_rf", lambda props: GaussianRFIntegrator(props))


register()
