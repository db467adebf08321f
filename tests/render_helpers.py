"""Small scenes for rendering tests."""

import numpy as np
import torch

from mi_msdi.assets.gaussians import GaussianCloud


def random_cloud(n, seed=0, spread=0.6, scale=(0.04, 0.12), degree=0, opacity=(0.3, 0.8)):
    g = torch.Generator().manual_seed(seed)
    k = (degree + 1) ** 2
    return GaussianCloud(
        means=torch.randn(n, 3, generator=g) * spread,
        quats=torch.nn.functional.normalize(torch.randn(n, 4, generator=g), dim=-1),
        scales=torch.rand(n, 3, generator=g) * (scale[1] - scale[0]) + scale[0],
        opacities=torch.rand(n, generator=g) * (opacity[1] - opacity[0]) + opacity[0],
        sh=torch.randn(n, k, 3, generator=g) * 0.4,
    )


def sensor_dict(origin=(0, 0, 3), target=(0, 0, 0), res=64, spp=4, fov=45):
    import mitsuba as mi

    return {
        "type": "perspective",
        "fov": fov,
        "to_world": mi.ScalarTransform4f().look_at(origin=list(origin), target=list(target), up=[0, 1, 0]),
        "sampler": {"type": "independent", "sample_count": spp},
        "film": {"type": "hdrfilm", "width": res, "height": res, "pixel_format": "rgb", "rfilter": {"type": "box"}},
    }


def emitting_wall(z, emit):
    """A black 6 m square at depth z facing -z (toward a camera in front) that emits ``emit``."""
    import mitsuba as mi

    return {
        "type": "rectangle",
        "to_world": mi.ScalarTransform4f().translate([0, 1, z]).rotate([0, 1, 0], 180).scale(3.0),
        "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.0}},
        "emitter": {"type": "area", "radiance": {"type": "rgb", "value": list(emit)}},
    }


def psnr(a, b, peak=None):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    peak = peak or max(a.max(), b.max(), 1e-8)
    mse = np.mean((a - b) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(peak**2 / mse)


def camera_rays(integrator, scene, sensor=0, seed=0, spp=None):
    """The primary rays ``integrator.render(scene, sensor, seed, spp)`` traces (Mitsuba's
    ``prepare`` + ``sample_rays`` with the same seed): origins (M,3), unit directions (M,3) and
    the flat pixel index (M,) each ray's radiance is averaged into (box filter)."""
    import drjit as dr

    sensor = scene.sensors()[sensor] if isinstance(sensor, int) else sensor
    sampler, spp = integrator.prepare(sensor, seed, spp or 0, [])
    ray, _, pos = integrator.sample_rays(scene, sensor, sampler)
    dr.eval(ray, pos)
    o = np.stack([np.array(ray.o[i]) for i in range(3)], 1).astype(np.float64)
    d = np.stack([np.array(ray.d[i]) for i in range(3)], 1).astype(np.float64)
    width = sensor.film().crop_size()[0]
    pixel = np.array(pos.y).astype(np.int64) * width + np.array(pos.x).astype(np.int64)
    return o, d / np.linalg.norm(d, axis=1, keepdims=True), pixel


def pixel_mean(L, pixel, count):
    """Per-ray radiance (M,C) -> (count,C) box-filtered pixels (the mean of each pixel's rays)."""
    out = np.zeros((count, L.shape[1]))
    np.add.at(out, pixel, L)
    return out / np.maximum(np.bincount(pixel, minlength=count), 1)[:, None]


def float64_human(human):
    """A float64 twin of a GaussianHuman (body buffers and binding), for finite differences that
    float32 round-off does not swamp."""
    import copy

    from mi_msdi.assets.binding import Binding
    from mi_msdi.assets.human import GaussianHuman

    binding = Binding(**{k: v.double() if v.is_floating_point() else v for k, v in vars(human.binding).items()})
    return GaussianHuman(copy.deepcopy(human.body).double(), human.cloud, binding)


def reference_radiance(human64, X, o, d, chunk=256):
    """(M,3) float64 radiance of ``human64`` posed by X (1,135), composited exactly
    (tests/gaussian_reference.py, default extent and throughput) along rays o, d (M,3)."""
    from gaussian_reference import composite

    with torch.no_grad():
        m, q, s = (a[0].numpy() for a in human64.pose(X.double()))
    opac, sh = human64.cloud.opacities.double().numpy(), human64.cloud.sh.double().numpy()
    return np.concatenate(
        [composite(o[i : i + chunk], d[i : i + chunk], m, q, s, opac, sh) for i in range(0, len(o), chunk)]
    )


def ray_losses(L, pixel, weights):
    """Each ray's share (M,) of the loss sum(weights * box-filtered image): weights (count,3)."""
    n = np.bincount(pixel, minlength=len(weights))
    return (L * weights[pixel]).sum(1) / n[pixel]


def covered_pixels(image, width, grow=1):
    """Pixels (count,) bool whose radiance (count,C) is non-zero, grown by ``grow`` pixels: the
    rays that can reach a cloud moved by much less than a pixel's footprint."""
    hit = (np.abs(image).sum(1) > 0).reshape(-1, width)
    out = hit.copy()
    for dy in range(-grow, grow + 1):
        for dx in range(-grow, grow + 1):
            out |= np.roll(np.roll(hit, dy, 0), dx, 1)
    return out.reshape(-1)


def smooth_differences(ray_loss, X0, i, h, rtol=1e-3):
    """Central differences of a per-ray loss ``ray_loss(X)`` -> (M,) float64 in entry ``i`` of X0,
    at steps h and h/10. Returns (the differences at h/10 (M,), ``smooth`` (M,) bool: the rays on
    which both steps agree, i.e. no compositing-order swap or throughput cut-off lies within h of X0,
    and the central difference of the whole loss at h/10)."""

    def central(step):
        xp, xm = X0.double().clone().reshape(-1), X0.double().clone().reshape(-1)
        xp[i] += step
        xm[i] -= step
        return (ray_loss(xp.reshape(X0.shape)) - ray_loss(xm.reshape(X0.shape))) / (2 * step)

    coarse, fine = central(h), central(h / 10)
    smooth = np.abs(coarse - fine) <= rtol * np.maximum(np.abs(fine), 1e-3)
    return fine, smooth, float(fine.sum())


class HumanFD:
    """Finite differences through the procedural human at the default settings, against the float64
    pipeline on the renderer's own rays (``tests/test_gradients.py``, ``bench/exact_gaussians.py``).

    The loss is a random-weighted sum of a res² image of ``count`` Gaussians in the rest pose seen
    from 3.2 m; ``gaussian_rf`` (float32, AD through the bridge) and the exact compositor (float64,
    :func:`reference_radiance`) see the same rays, restricted to those within a pixel of the body."""

    def __init__(self, body, count: int, res: int, spp: int, seed: int = 3):
        from mi_msdi.assets.gaussians import GaussianCloud
        from mi_msdi.assets.human import GaussianHuman
        from mi_msdi.body.motion import Motion
        from mi_msdi.render.bridge import GaussianRenderer
        from mi_msdi.render.cameras import Camera

        self.res, self.seed = res, seed
        self.human = GaussianHuman.create("procedural", body, count=count, seed=0)
        self.human64 = float64_human(self.human)
        self.X0 = Motion.rest(1, transl=(0.0, body.floor_offset(), 0.0)).X
        m, q, s = self.human.pose(self.X0)
        cam = Camera((0.0, 1.0, 3.2), (0.0, 0.9, 0.0), fov=40, width=res, height=res)
        cloud = GaussianCloud(m[0], q[0], s[0], self.human.cloud.opacities, self.human.cloud.sh)
        self.renderer = GaussianRenderer(
            {"human": cloud}, [cam], spp=spp, integrator={"type": "gaussian_rf", "max_depth": -1}
        )
        self.w = torch.rand(res, res, 3, generator=torch.Generator().manual_seed(5))
        o, d, pixel = camera_rays(self.renderer.integrator, self.renderer.scene, 0, seed=seed)
        self.reference = pixel_mean(reference_radiance(self.human64, self.X0, o, d), pixel, res * res)
        near = covered_pixels(self.reference, res)[pixel]  # the others miss the body by a pixel or more
        self.o, self.d, self.pixel = o[near], d[near], pixel[near]

    def image(self, X):
        """(res,res,3) float32 render of the human posed by X, differentiable in X."""
        r = self.renderer
        m, q, s = self.human.pose(X)
        return r.render(r.cloud_inputs("human", means=m[0], quats=q[0], scales=s[0]), seed=self.seed)[..., :3]

    def loss(self, X, keep=None):
        """Ours: sum(w · image), the pixels where ``keep`` (res²,) is 0 left out."""
        w = self.w if keep is None else self.w * torch.from_numpy(keep).float().reshape(self.res, self.res, 1)
        return (self.image(X) * w).sum()

    def ad(self, keep=None):
        x = self.X0.clone().requires_grad_()
        self.loss(x, keep).backward()
        return x.grad.reshape(-1)

    def ray_loss(self, X):
        """The reference's loss (M,) per ray, float64."""
        L = reference_radiance(self.human64, X, self.o, self.d)
        return ray_losses(L, self.pixel, self.w.double().numpy().reshape(-1, 3))

    def smooth(self, i: int, h: float = 1e-5) -> dict:
        """Entry ``i`` of X: the float64 difference of the whole loss (at h/10), the share of rays
        with no jump within h, and AD and the float64 difference over the pixels of those rays."""
        fine, smooth, whole = smooth_differences(self.ray_loss, self.X0, i, h)
        keep = np.ones(self.res * self.res)
        keep[self.pixel[~smooth]] = 0.0
        return {
            "fd_all": whole,
            "smooth": float(smooth.mean()),
            "ad": self.ad(keep)[i].item(),
            "fd": float(fine[keep[self.pixel] > 0].sum()),
        }
