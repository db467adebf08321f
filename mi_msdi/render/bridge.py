"""The torch <-> Dr.Jit bridge: render a Mitsuba scene from torch tensors, differentiably.

:class:`GaussianRenderer` owns one Mitsuba scene with named Gaussian clouds (``ellipsoids``
shapes), meshes, emitters and sensors. :meth:`GaussianRenderer.render` takes torch tensors
(Gaussian parameters of any clouds, any other Mitsuba parameter such as a mesh albedo) and
returns a torch image (H,W,C) whose ``grad_fn`` reaches every input, through
``dr.wrap(source='torch', target='drjit')`` and a Dr.Jit custom op.

Why a custom op instead of ``mi.render``: ``mi.render``'s backward pass re-renders with
whatever scene state exists when ``backward()`` runs, so rendering two poses before one
``backward()`` silently gives wrong gradients. Our op remembers the parameter values each image
was rendered with and restores them (only when they changed) before its adjoint pass; it also
uses the same seed for the primal and the adjoint pass, so finite differences agree.
"""

from __future__ import annotations

import numpy as np
import torch

from .._mitsuba import dr, mi
from ..assets.gaussians import GaussianCloud
from .cameras import PREVIEW_SPP, Camera
from .convert import ellipsoids_dict, gaussian_attribute, proxy_data, sh_coeffs


class _RenderOp(dr.CustomOp):
    """Renders with given parameter values; its adjoint restores those values first."""

    def eval(self, renderer, values, sensor, seed, spp):
        self.renderer, self.sensor, self.seed, self.spp = renderer, sensor, seed, spp
        self.values = {k: dr.detach(v) for k, v in values.items()}
        self.token = renderer._apply(self.values)
        with dr.suspend_grad():
            return renderer.integrator.render(
                renderer.scene, sensor=sensor, seed=seed, spp=spp, develop=True, evaluate=False
            )

    def backward(self):
        r = self.renderer
        if r._token != self.token:
            self.token = r._apply(self.values)
        leaves = {k: r.params[k] for k in self.values}
        for v in leaves.values():
            dr.clear_grad(v)
        grad = self.grad_out()
        if r.grad_integrator is not r.integrator:  # AOVs carry no gradient: adjoint of RGB only
            grad = mi.TensorXf(np.ascontiguousarray(np.array(grad)[..., :3]))
        r.grad_integrator.render_backward(r.scene, leaves, grad, sensor=self.sensor, seed=self.seed, spp=self.spp)
        self.set_grad_in("values", {k: dr.grad(v) for k, v in leaves.items()})

    def forward(self):
        raise NotImplementedError("gaussian bridge: forward-mode AD is not supported; use backward()")

    def name(self):
        return "GaussianRenderOp"


class GaussianRenderer:
    """One Mitsuba scene driven from torch.

    clouds:    name -> GaussianCloud (becomes an ``ellipsoids`` shape with that id)
    shapes:    name -> any Mitsuba shape dict (meshes, with BSDFs) and emitters
    cameras:   list of :class:`Camera`
    integrator: a Mitsuba integrator dict (default ``gaussian_rf``)
    """

    def __init__(
        self,
        clouds: dict[str, GaussianCloud],
        cameras: list[Camera],
        shapes: dict | None = None,
        integrator: dict | None = None,
        spp: int = PREVIEW_SPP,
        extent: float = 3.0,
        aovs: bool = False,
    ):
        self.spp = int(spp)
        self.cameras = list(cameras)
        self.cloud_names = list(clouds)
        desc = {"type": "scene"}
        for name, cloud in clouds.items():
            desc[name] = ellipsoids_dict(cloud, extent)
        for name, d in (shapes or {}).items():
            desc[name] = d
        for i, cam in enumerate(self.cameras):
            desc[f"camera_{i}"] = cam.to_dict(self.spp)
        self.scene = mi.load_dict(desc)
        integrator = dict(integrator or {"type": "gaussian_rf", "aovs": aovs})
        self.integrator = mi.load_dict(integrator)
        # Mitsuba 3.9's RB adjoint fails to splat AOV channels ("put(): incompatible function
        # arguments"); the adjoint runs on a twin without AOVs (they are not differentiated).
        self.grad_integrator = (
            mi.load_dict({**integrator, "aovs": False}) if integrator.get("aovs") else self.integrator
        )
        self.params = mi.traverse(self.scene)
        self._token = 0
        self._degrees = {n: c.sh.shape[1] for n, c in clouds.items()}
        self._counts = {n: len(c) for n, c in clouds.items()}
        self._extent = float(extent)

        @dr.wrap(source="torch", target="drjit")
        def _render(values, sensor, seed, spp):
            vals = {k: self._to_param_type(k, v) for k, v in values.items()}
            return dr.custom(_RenderOp, self, vals, sensor, seed, spp)

        self._render = _render

    # -- parameter plumbing ----------------------------------------------------------------------

    def _to_param_type(self, key: str, t: mi.TensorXf):
        target = type(self.params[key])
        flat = t.array if isinstance(t, mi.TensorXf) else t
        if target is mi.Float:
            return mi.Float(flat)
        return dr.unravel(target, flat)

    def _apply(self, values: dict) -> int:
        """Put values into the scene as fresh AD leaves (so adjoints land in them)."""
        for k, v in values.items():
            leaf = type(v)(v)
            dr.enable_grad(leaf)
            self.params[k] = leaf
        self.params.update()
        self._token += 1
        return self._token

    def keys(self) -> list[str]:
        return list(self.params.keys())

    def cloud_inputs(
        self,
        name: str,
        means=None,
        quats=None,
        scales=None,
        opacities=None,
        sh=None,
    ) -> dict[str, torch.Tensor]:
        """Torch tensors for cloud ``name`` in Mitsuba's layout; missing fields keep the current
        values (``means``, ``quats`` wxyz, ``scales`` go together into ``<name>.gaussians``, the
        exact Gaussians the integrators differentiate, and ``<name>.data``, the BVH's candidate
        ellipsoids, which carry no gradient)."""
        if name not in self.cloud_names:
            raise KeyError(f"no Gaussian cloud named {name!r}; clouds: {self.cloud_names}")
        out = {}
        n = self._counts[name]
        if means is not None or quats is not None or scales is not None:
            cur = torch.from_numpy(np.array(self.params[f"{name}.gaussians"])).reshape(n, 11)
            m = cur[:, :3] if means is None else means
            q = torch.cat([cur[:, 9:10], cur[:, 6:9]], 1) if quats is None else quats
            s = cur[:, 3:6] if scales is None else scales
            out[f"{name}.gaussians"] = gaussian_attribute(m, q, s, self._extent).reshape(-1)
            out[f"{name}.data"] = proxy_data(m, q, s).reshape(-1)
        if opacities is not None:
            out[f"{name}.opacities"] = opacities.reshape(-1)
        if sh is not None:
            if sh.shape[1] != self._degrees[name]:
                raise ValueError(
                    f"cloud {name!r} was built with {self._degrees[name]} SH coefficients per "
                    f"channel, got {sh.shape[1]}"
                )
            out[f"{name}.sh_coeffs"] = sh_coeffs(sh).reshape(-1)
        return out

    def motion_inputs(self, name: str, human, X_frame: torch.Tensor) -> dict[str, torch.Tensor]:
        """Inputs that pose cloud ``name`` with ``human`` (a GaussianHuman) at motion frame
        ``X_frame`` (135,), differentiably: an image loss on the render reaches X."""
        means, quats, scales = human.pose(X_frame.reshape(1, -1))
        return self.cloud_inputs(name, means=means[0], quats=quats[0], scales=scales[0])

    # -- rendering -------------------------------------------------------------------------------

    def render(
        self, inputs: dict[str, torch.Tensor] | None = None, sensor: int = 0, seed: int = 0, spp: int | None = None
    ) -> torch.Tensor:
        """Render camera ``sensor``; ``inputs`` maps Mitsuba parameter keys (e.g. from
        :meth:`cloud_inputs`, or ``'floor.bsdf.reflectance.value'``) to torch tensors.
        Returns (H,W,C) float32 linear radiance (+ alpha, depth with ``aovs``)."""
        s = self.scene.sensors()[sensor]
        return self._render(self._checked(inputs), s, int(seed), int(spp or self.spp))

    def _checked(self, inputs: dict[str, torch.Tensor] | None) -> dict[str, torch.Tensor]:
        """``inputs`` as flat float32 tensors, each a known scene parameter with finite values."""
        out = {}
        for k, v in (inputs or {}).items():
            if k not in self.params:
                raise KeyError(f"unknown scene parameter {k!r}; see GaussianRenderer.keys()")
            if not torch.is_tensor(v):
                raise TypeError(f"input {k!r} must be a torch tensor")
            if not torch.isfinite(v.detach()).all():
                raise ValueError(f"input {k!r} holds NaN/inf; refusing to render it")
            out[k] = v.float().reshape(-1).contiguous()
        return out

    def render_views(
        self, inputs: dict[str, torch.Tensor] | None = None, sensors=None, seed: int = 0, spp: int | None = None
    ) -> list[np.ndarray]:
        """Primal images of ``sensors`` (indices; default all) for one set of ``inputs`` (as
        :meth:`render`), without autodiff: the values go into the scene once, so all views share
        one update of the scene (the ellipsoids' acceleration structure), and no custom op or AD
        leaf is made. The same pixels as :meth:`render` per sensor (the previews' path).
        Returns (H,W,C) float32 arrays."""
        sensors = range(len(self.cameras)) if sensors is None else sensors
        for k, v in self._checked(inputs).items():
            self.params[k] = self._to_param_type(k, mi.TensorXf(v.detach().numpy()))
        self.params.update()
        self._token += 1  # a pending adjoint restores its own values first
        out = []
        with dr.suspend_grad():
            for i in sensors:
                img = self.integrator.render(
                    self.scene, sensor=self.scene.sensors()[i], seed=int(seed), spp=int(spp or self.spp)
                )
                out.append(np.array(img, dtype=np.float32))
        return out
