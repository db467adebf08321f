from __future__ import annotations  # Delayed parsing of type annotations

import drjit as dr
import mitsuba as mi

from mi_msdi.plugins.common import gaussian_alpha, gaussian_at, next_candidate, sh_color, step_past
from mi_msdi.plugins.gaussian_rf import GaussianRFIntegrator


class GaussianLitIntegrator(GaussianRFIntegrator):
    r"""
    .. _integrator-gaussian_lit:

    Lit Gaussians for final renders (:monosp:`gaussian_lit`)
    --------------------------------------------------------

    .. pluginparameters::

     * - max_depth, min_throughput, skip_rehits, srgb_primitives, hide_emitters, aovs, matte, volprim_compatible
       - |int|, |float|, |bool|
       - As for ``gaussian_rf``.

     * - shadow_offset
       - |float|
       - Distance (m) along the Gaussian surface normal at which shadow rays start, so that
         the surface does not shadow itself. (Default: 0.02)

     * - ambient_samples
       - |int|
       - Cosine-weighted hemisphere samples of the environment per camera ray, traced through
         the Gaussians (ambient occlusion by their transmittance). (Default: 1)

     * - aux
       - |bool|
       - Append six channels for a denoiser (after ``alpha``, ``depth`` when ``aovs`` is set):
         ``albedo.R/G/B`` (the composited Gaussian albedo plus the remaining transmittance times
         the diffuse reflectance of the surface behind) and ``normal.X/Y/Z`` (world space, the
         same composite). RGB variants only. (Default: false)

    The Gaussians are *lit* by the scene instead of emitting light. Along each camera ray they
    are composited as in ``gaussian_rf``, but what is accumulated (weights βᵢαᵢ) is their SH
    colour taken as **albedo** (sRGB converted to linear), the normal of their flattest axis
    (turned toward the camera) and their depth. The composite is shaded once, as a Lambertian
    surface at the opacity-weighted depth with the composited normal (a deferred-shading model
    of the Gaussian surface): direct light from one sample of every emitter with a shadow ray
    that is attenuated by the Gaussians' transmittance and blocked by surfaces (so the human
    casts *and receives* shadows, self-shadowing included), plus environment light from
    cosine-weighted samples traced the same way. Surfaces behind (floor, objects) are shaded by
    their BSDFs as in ``gaussian_rf`` and scaled by the remaining transmittance.

    Spectral variants (``llvm_ad_spectral``): the albedo is each Gaussian's DC colour upsampled
    with Mitsuba's RGB-to-spectrum model, from the per-primitive attribute ``albedo_coeffs``
    (``mi_msdi.render.convert.ellipsoids_dict(cloud, spectral=True)``); view-dependent SH colour
    is then ignored.

    Limits: one shading point per ray (no light transport inside the cloud, no subsurface
    scattering); Gaussians do not interreflect or reflect light onto surfaces (surfaces see
    them only as occluders); primal only (no adjoint: use ``gaussian_rf`` to optimise).

    .. tabs::

        .. code-tab:: xml

            <integrator type="gaussian_lit">
                <integer name="ambient_samples" value="2"/>
            </integrator>
    """

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        self.shadow_offset = float(props.get("shadow_offset", 0.02))
        self.ambient_samples = int(props.get("ambient_samples", 1))
        self.aux = bool(props.get("aux", False))
        if self.aux and mi.is_spectral:
            raise ValueError("gaussian_lit: 'aux' (albedo/normal channels) needs an RGB variant")

    def aov_names(self):
        plain = ["alpha", "depth"] if self.with_aovs else []
        return (
            plain
            + (["albedo.R", "albedo.G", "albedo.B", "normal.X", "normal.Y", "normal.Z"] if self.aux else [])
            + self.matte_names()
        )

    def gaussian_surface(self, si, ray, active):
        """Albedo (linear), transmittance, peak distance and camera-facing flat-axis normal
        (``ray`` with a unit direction)."""
        srgb, hard = self.srgb_primitives, self.volprim

        def gather(shape, si, ray, active):
            if shape is not None and shape.is_ellipsoids():
                center, scale, rot, opacity, extent = gaussian_at(shape, si, active)
                if mi.is_spectral:  # the DC colour's RGB->spectrum coefficients, at the ray's wavelengths
                    k = shape.eval_attribute_x("albedo_coeffs", si, active)
                    color = mi.Spectrum(mi.srgb_model_eval(mi.Vector3f(k[0], k[1], k[2]), ray.wavelengths))
                else:
                    color = dr.clip(sh_color(shape, si, ray.d, active), 0.0, 1.0)  # an albedo
                    if srgb:
                        color = mi.Color3f(*(mi.math.srgb_to_linear(color[c]) for c in range(3)))
                alpha, t_peak = gaussian_alpha(center, scale, rot, opacity, extent, ray.o, ray.d, hard)
                tr = 1.0 - alpha
                c0 = mi.Vector3f(rot[0][0], rot[1][0], rot[2][0])
                c1 = mi.Vector3f(rot[0][1], rot[1][1], rot[2][1])
                c2 = mi.Vector3f(rot[0][2], rot[1][2], rot[2][2])
                n = dr.select((scale.x <= scale.y) & (scale.x <= scale.z), c0, dr.select(scale.y <= scale.z, c1, c2))
                n = dr.select(dr.dot(n, ray.d) > 0, -n, n)
                return color, tr, t_peak, n
            return mi.Spectrum(0.0), mi.Float(1.0), mi.Float(0.0), mi.Vector3f(0.0)

        return dr.dispatch(si.shape, gather, si, ray, active)

    def lambert(self, scene, sampler, p, n, albedo, wavelengths, active, lam=None):
        """Direct + environment light on a Lambertian point p with normal n, through Gaussians."""
        it = dr.zeros(mi.SurfaceInteraction3f)
        it.wavelengths = wavelengths  # emitters are evaluated at the camera ray's wavelengths
        it.p = p + n * self.shadow_offset
        it.n = n
        it.sh_frame = mi.Frame3f(n)
        it.wi = mi.Vector3f(0, 0, 1)
        L = mi.Spectrum(0.0)
        for em in scene.emitters():
            if em.is_environment() and self.ambient_samples > 0:
                continue  # handled by the cosine samples below (no double counting)
            ds, w = em.sample_direction(it, sampler.next_2d(active), active)
            lit = active & (ds.pdf != 0)
            cos = dr.maximum(dr.dot(n, ds.d), 0.0)
            ray = mi.Ray3f(it.p, ds.d)
            ray.maxt = dr.select(dr.isinf(ds.dist), dr.inf, ds.dist * (1.0 - mi.math.ShadowEpsilon))
            vis = self.shadow_transmittance(scene, ray, lit & (cos > 0), lam)
            L += dr.select(lit, albedo * dr.inv_pi * cos * w * vis, 0.0)
        env = scene.environment()
        if env is not None and self.ambient_samples > 0:
            for _ in range(self.ambient_samples):
                local = mi.warp.square_to_cosine_hemisphere(sampler.next_2d(active))
                d = mi.Frame3f(n).to_world(local)
                T, last, blocked = self.march(scene, mi.Ray3f(it.p, d), active, lam)
                si_e = dr.zeros(mi.SurfaceInteraction3f)
                si_e.wi = -d
                si_e.wavelengths = wavelengths
                Le = env.eval(si_e, active)
                # cosine-weighted sampling: albedo/pi * cos / pdf = albedo
                L += dr.select(active & ~blocked, albedo * Le * T, 0.0) / self.ambient_samples
        return L

    @dr.syntax
    def sample(self, mode, scene, sampler, ray, δL, state_in, active, **kwargs):
        if mode != dr.ADMode.Primal:
            raise RuntimeError("gaussian_lit renders final images only (no adjoint); optimise with gaussian_rf")
        d = mi.Vector3f(ray.d)
        lam = self.ray_scale(scene)
        ray = mi.Ray3f(ray.o, d * lam, ray.time, ray.wavelengths)  # the BVH's ray (common.py)
        active = mi.Bool(active)
        β = mi.Float(1.0)
        albedo = mi.Spectrum(0.0)
        normal = mi.Vector3f(0.0)
        z = mi.Float(0.0)
        t_acc = mi.Float(0.0)
        depth = mi.UInt32(0)
        steps = mi.UInt32(0)
        ended = mi.Bool(False)
        last_shape, last_prim = mi.UInt32(0), mi.UInt32(0xFFFFFFFF)
        while dr.hint(active, label="Lit Gaussian compositing"):
            si, _, hit, gauss, last_shape, last_prim = next_candidate(
                scene, ray, last_shape, last_prim, active, self.skip_rehits, coherent=steps == 0, flags=mi.RayFlags.All
            )
            ended |= active & ~hit
            color, tr, t_peak, n = self.gaussian_surface(si, mi.Ray3f(ray.o, d, ray.time, ray.wavelengths), gauss)
            w = β * (1.0 - tr)
            albedo[gauss] += w * color
            normal[gauss] += w * n
            z[gauss] += w * (t_acc + t_peak)
            β[gauss] *= tr
            off = self.offset(si.p)
            ray = step_past(ray, si, d, off, lam, hit)
            t_acc[hit] += si.t * lam + off
            depth[gauss] += 1
            steps += 1
            active &= hit & (β > self.min_throughput) & (depth < self.max_depth)
            if self.skip_rehits:
                active &= steps < 2 * self.max_depth

        ray = mi.Ray3f(ray.o, d, ray.time, ray.wavelengths)  # unit direction again
        alpha = 1.0 - β
        has = alpha > 1e-3
        o = ray.o - ray.d * t_acc  # the camera-ray origin
        p = o + ray.d * (z / dr.maximum(alpha, 1e-6))
        n = dr.normalize(normal)
        L = dr.select(
            has,
            self.lambert(scene, sampler, p, n, albedo / dr.maximum(alpha, 1e-6), ray.wavelengths, has, lam) * alpha,
            0.0,
        )
        si = self.surface_hit(scene, ray, ended, lam)
        L += β * self.shade_surface(scene, sampler, si, ended, lam)
        L = dr.select(dr.isfinite(L), L, 0.0)
        aovs = []
        surface = ended & si.is_valid()
        if self.with_aovs:
            a = dr.select(surface, 1.0, alpha)
            zz = z + dr.select(surface, β * (t_acc + si.t), 0.0)
            aovs = [a, dr.select(a > 0, zz / a, 0.0)]
        if self.aux:  # what a denoiser needs: the first-hit albedo and normal, composited like the colour
            rho = si.bsdf().eval_diffuse_reflectance(si, surface)
            al = albedo + dr.select(surface, β * rho, 0.0)
            nn = normal + dr.select(surface, β * si.n, 0.0)
            aovs += [al[0], al[1], al[2], nn[0], nn[1], nn[2]]
        if self.matte:
            aovs.append(alpha)
        return L, mi.Bool(True), aovs, L

    def to_string(self):
        return f"GaussianLitIntegrator[ambient_samples={self.ambient_samples}, shadow_offset={self.shadow_offset}]"


def register():
    mi.register_integrator("gaussian_lit", lambda props: GaussianLitIntegrator(props))


register()
