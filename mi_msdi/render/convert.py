"""The Mitsuba boundary for Gaussians: our convention -> Mitsuba's ``ellipsoids`` arrays.

Mitsuba's ``ellipsoids`` wants ``data`` (N,10) = centre(3), scale(3), quaternion **xyzw**(4),
``opacities`` (N,1) and ``sh_coeffs`` (N,3K) interleaved per coefficient (c0r c0g c0b c1r ...).
These functions are torch and differentiable; the bridge uses them to reach the renderer.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from ..assets.gaussians import GaussianCloud


def ellipsoid_data(means: torch.Tensor, quats_wxyz: torch.Tensor, scales: torch.Tensor) -> torch.Tensor:
    """(N,3), (N,4) wxyz (normalised here), (N,3) -> (N,10) Mitsuba layout with xyzw quaternions."""
    q = F.normalize(quats_wxyz, dim=-1)
    return torch.cat([means, scales, q[:, 1:], q[:, :1]], 1)


def sh_coeffs(sh: torch.Tensor) -> torch.Tensor:
    """(N,K,3) -> (N,3K) interleaved per coefficient."""
    return sh.reshape(sh.shape[0], -1)


def cloud_arrays(cloud: GaussianCloud) -> dict[str, torch.Tensor]:
    """A cloud as the three Mitsuba arrays (torch, differentiable)."""
    return {"data": ellipsoid_data(cloud.means, cloud.quats, cloud.scales),
            "opacities": cloud.opacities.reshape(-1, 1), "sh_coeffs": sh_coeffs(cloud.sh)}


def albedo_coefficients(cloud: GaussianCloud) -> np.ndarray:
    """(N,3) coefficients of Mitsuba's RGB->spectrum model (Jakob & Hanika 2019) for each
    Gaussian's DC colour taken as a linear albedo in [0,1] (spectral final renders)."""
    import mitsuba as mi

    from .images import srgb_to_linear

    rgb = np.clip(srgb_to_linear(cloud.colors.detach().cpu().numpy()), 0.0, 1.0)
    cache: dict = {}
    out = np.empty((len(rgb), 3), np.float32)
    for i, c in enumerate(np.round(rgb, 3)):  # quantised: nearby colours share a table lookup
        key = tuple(c)
        if key not in cache:
            cache[key] = np.array(mi.srgb_model_fetch(mi.ScalarColor3f(*map(float, key))))
        out[i] = cache[key]
    return out


def ellipsoids_dict(cloud: GaussianCloud, extent: float = 3.0, spectral: bool = False, **extra) -> dict:
    """A ``mi.load_dict`` description of an ``ellipsoids`` shape holding ``cloud``; with
    ``spectral``, also the per-primitive attribute ``albedo_coeffs`` used by ``gaussian_lit`` in
    spectral variants."""
    import mitsuba as mi

    arr = {k: np.ascontiguousarray(v.detach().cpu().numpy().astype(np.float32)) for k, v in cloud_arrays(cloud).items()}
    d = {"type": "ellipsoids", "data": mi.TensorXf(arr["data"]), "opacities": mi.TensorXf(arr["opacities"]),
         "sh_coeffs": mi.TensorXf(arr["sh_coeffs"]), "extent": float(extent), **extra}
    if spectral:
        d["albedo_coeffs"] = mi.TensorXf(albedo_coefficients(cloud))
    return d
