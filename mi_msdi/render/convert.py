"""The Mitsuba boundary for Gaussians: our convention -> Mitsuba's ``ellipsoids`` arrays.

Mitsuba's ``ellipsoids`` wants ``data`` (N,10) = centre(3), scale(3), quaternion **xyzw**(4),
``opacities`` (N,1) and ``sh_coeffs`` (N,3K) interleaved per coefficient (c0r c0g c0b c1r ...).
Because Mitsuba 3.9's ellipsoid intersection is unreliable for small shells
(``docs/mitsuba_ellipsoid_bug.md``), mi_msdi gives the shape's ``data`` a *candidate ellipsoid*
per Gaussian (:func:`proxy_data`: its own shell with bounded thinness and smallness, shape
``extent`` = ``PROXY · extent``) and the Gaussian itself in the attribute ``gaussians`` (N,11) = centre, σ, quaternion xyzw, extent, which
the integrators evaluate exactly (``mi_msdi/plugins/common.py``). These functions are torch and
differentiable; the bridge uses them to reach the renderer.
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


PROXY = 1.0  # candidate semi-axes over the Gaussian's shell semi-axes
ASPECT = 4.0  # a candidate's longest semi-axis over its shortest, at most
FLOOR = 0.5  # a candidate's semi-axes over the cloud's geometric-mean one, at least


def proxy_data(means: torch.Tensor, quats_wxyz: torch.Tensor, scales: torch.Tensor) -> torch.Tensor:
    """(N,3), (N,4) wxyz, (N,3) -> (N,10) candidate ellipsoids for the BVH: the Gaussian's centre
    and rotation and its σ, with the short axes raised to at least ``max σ / ASPECT`` and every
    axis to at least ``FLOOR`` times the cloud's geometric-mean axis (with the shape's extent
    ``PROXY · extent`` the candidate contains the true shell; why these bounds:
    ``mi_msdi/plugins/common.py``). No gradient flows through."""
    s = scales.detach()
    s = torch.maximum(s, s.amax(1, keepdim=True) / ASPECT)
    s = torch.maximum(s, FLOOR * s.clamp_min(1e-12).log().mean().exp())
    return ellipsoid_data(means.detach(), quats_wxyz.detach(), s)


def gaussian_attribute(
    means: torch.Tensor, quats_wxyz: torch.Tensor, scales: torch.Tensor, extent: float
) -> torch.Tensor:
    """(N,11): the ``gaussians`` attribute = :func:`ellipsoid_data` and the kernel extent."""
    return torch.cat(
        [ellipsoid_data(means, quats_wxyz, scales), torch.full((len(means), 1), float(extent), dtype=means.dtype)], 1
    )


def sh_coeffs(sh: torch.Tensor) -> torch.Tensor:
    """(N,K,3) -> (N,3K) interleaved per coefficient."""
    return sh.reshape(sh.shape[0], -1)


def cloud_arrays(cloud: GaussianCloud, extent: float = 3.0, exact: bool = True) -> dict[str, torch.Tensor]:
    """A cloud as mi_msdi's ``ellipsoids`` arrays (torch; differentiable except the BVH's
    ``data``): candidate ellipsoids, the exact ``gaussians``, opacities, SH. ``exact=False``: the
    plain Mitsuba layout (``data`` = the ellipsoids themselves), as a 3DGS PLY loads."""
    out = {"opacities": cloud.opacities.reshape(-1, 1), "sh_coeffs": sh_coeffs(cloud.sh)}
    if not exact:
        return {"data": ellipsoid_data(cloud.means, cloud.quats, cloud.scales), **out}
    return {
        "data": proxy_data(cloud.means, cloud.quats, cloud.scales),
        "gaussians": gaussian_attribute(cloud.means, cloud.quats, cloud.scales, extent),
        **out,
    }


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


def ellipsoids_dict(
    cloud: GaussianCloud, extent: float = 3.0, spectral: bool = False, exact: bool = True, **extra
) -> dict:
    """A ``mi.load_dict`` description of an ``ellipsoids`` shape holding ``cloud`` (candidate
    ellipsoids + exact ``gaussians``; ``exact=False``: Mitsuba's plain layout, for comparisons with
    Mitsuba's own integrators); with ``spectral``, also the per-primitive attribute
    ``albedo_coeffs`` used by ``gaussian_lit`` in spectral variants."""
    import mitsuba as mi

    arr = {
        k: np.ascontiguousarray(v.detach().cpu().numpy().astype(np.float32))
        for k, v in cloud_arrays(cloud, extent, exact).items()
    }
    d = {
        "type": "ellipsoids",
        **{k: mi.TensorXf(v) for k, v in arr.items()},
        "extent": (PROXY if exact else 1.0) * float(extent),
        **extra,
    }
    if spectral:
        d["albedo_coeffs"] = mi.TensorXf(albedo_coefficients(cloud))
    return d
