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
        sh=torch.randn(n, k, 3, generator=g) * 0.4)


def sensor_dict(origin=(0, 0, 3), target=(0, 0, 0), res=64, spp=4, fov=45):
    import mitsuba as mi

    return {"type": "perspective", "fov": fov,
            "to_world": mi.ScalarTransform4f().look_at(origin=list(origin), target=list(target), up=[0, 1, 0]),
            "sampler": {"type": "independent", "sample_count": spp},
            "film": {"type": "hdrfilm", "width": res, "height": res, "pixel_format": "rgb",
                     "rfilter": {"type": "box"}}}


def psnr(a, b, peak=None):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    peak = peak or max(a.max(), b.max(), 1e-8)
    mse = np.mean((a - b) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(peak ** 2 / mse)
