"""An exact reference compositor for the Gaussian integrators (float64 numpy, like gsplat's
pure-torch reference): the test oracle of ``gaussian_rf`` and ``gaussian_lit``'s geometry.

Per ray o + t d (d unit) and Gaussian i (centre c, standard deviations σ, rotation R, opacity a,
SH coefficients, kernel extent k, candidate semi-axes PROXY · k · max(σ, max σ / ASPECT, FLOOR · geometric mean)
along the Gaussian's own axes):

- candidates: the Gaussians whose candidate ellipsoid the ray enters at 0 < t_entry < t_surface,
  taken in the order of t_entry (exact ray–ellipsoid intersection);
- α_i = min(a · max(ρ(t*) − ρ_k, 0) / (1 − ρ_k), 0.9999) with the density at its peak along
  the ray, ρ(t*) = exp(−½ m²), m² = min_t |R^T (o + t d − c) / σ|², ρ_k = exp(−½ k²);
- colour max(SH_3DGS(d) + 0.5, 0), converted sRGB -> linear per primitive when ``srgb``;
- L += β α colour, β *= 1 − α, stopping after the Gaussian that takes β to ``min_throughput``
  or below; then + β · (emitted radiance of the surface the ray hits, if any).

The SH basis is written out from the 3DGS reference (``eval_sh``, degrees 0–3).
"""

from __future__ import annotations

import numpy as np

PROXY = 1.0
ASPECT = 4.0
FLOOR = 0.5
C0 = 0.28209479177387814
C1 = 0.4886025119029199
C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
C3 = (
    -0.5900435899266435,
    2.890611442640554,
    -0.4570457994644658,
    0.3731763325901154,
    -0.4570457994644658,
    1.445305721320277,
    -0.5900435899266435,
)


def sh_basis(d: np.ndarray, degree: int) -> np.ndarray:
    """(M,3) unit directions -> (M,(degree+1)²) the 3DGS real SH basis."""
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    out = [np.full_like(x, C0)]
    if degree > 0:
        out += [-C1 * y, C1 * z, -C1 * x]
    if degree > 1:
        xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
        out += [C2[0] * xy, C2[1] * yz, C2[2] * (2 * zz - xx - yy), C2[3] * xz, C2[4] * (xx - yy)]
    if degree > 2:
        out += [
            C3[0] * y * (3 * xx - yy),
            C3[1] * xy * z,
            C3[2] * y * (4 * zz - xx - yy),
            C3[3] * z * (2 * zz - 3 * xx - 3 * yy),
            C3[4] * x * (4 * zz - xx - yy),
            C3[5] * z * (xx - yy),
            C3[6] * x * (xx - 3 * yy),
        ]
    return np.stack(out, 1)


def quat_wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        -1,
    ).reshape(*q.shape[:-1], 3, 3)


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def composite(
    o,
    d,
    means,
    quats,
    scales,
    opacities,
    sh,
    extent: float = 3.0,
    srgb: bool = True,
    min_throughput: float = 0.01,
    t_surface=None,
    surface_radiance=None,
) -> np.ndarray:
    """Radiance (M,3) of rays o (M,3), d (M,3) unit through N Gaussians: means (N,3), quats (N,4)
    wxyz, scales σ (N,3), opacities (N,), sh (N,K,3); optional opaque surface at t_surface (M,)
    (inf = none) emitting surface_radiance (M,3)."""
    o, d = np.asarray(o, np.float64), np.asarray(d, np.float64)
    M = len(o)
    R = quat_wxyz_to_matrix(np.asarray(quats, np.float64))  # (N,3,3)
    c, s = np.asarray(means, np.float64), np.asarray(scales, np.float64)
    # candidate ellipsoids (mi_msdi.render.convert.proxy_data), times PROXY · k
    sc = np.maximum(s, s.max(1, keepdims=True) / ASPECT)
    sc = PROXY * extent * np.maximum(sc, FLOOR * np.exp(np.log(sc).mean()))
    oc = o[:, None, :] - c[None]  # (M,N,3)
    oe = np.einsum("nji,mnj->mni", R, oc) / sc[None]
    de = np.einsum("nji,mj->mni", R, d) / sc[None]
    a, b = (de * de).sum(-1), (oe * de).sum(-1)
    disc = b * b - a * ((oe * oe).sum(-1) - 1.0)
    t_entry = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / a, np.inf)
    t_surface = np.full(M, np.inf) if t_surface is None else np.asarray(t_surface, np.float64)
    cand = (t_entry > 0) & (t_entry < t_surface[:, None])
    # exact α at the peak
    ow = np.einsum("nji,mnj->mni", R, oc) / s[None]
    dw = np.einsum("nji,mj->mni", R, d) / s[None]
    t_peak = -(ow * dw).sum(-1) / (dw * dw).sum(-1)
    m2 = ((ow + t_peak[..., None] * dw) ** 2).sum(-1)
    rho_k = np.exp(-0.5 * extent**2)
    alpha = np.minimum(
        np.asarray(opacities, np.float64)[None] * np.maximum(np.exp(-0.5 * m2) - rho_k, 0) / (1 - rho_k), 0.9999
    )
    degree = int(round(np.sqrt(sh.shape[1]))) - 1
    color = np.einsum("mk,nkc->mnc", sh_basis(d, degree), np.asarray(sh, np.float64)) + 0.5
    color = np.maximum(color, 0.0)
    if srgb:
        color = srgb_to_linear(color)
    L = np.zeros((M, 3))
    beta = np.ones(M)
    for m in range(M):
        for n in np.argsort(np.where(cand[m], t_entry[m], np.inf)):
            if not cand[m, n]:
                break
            L[m] += beta[m] * alpha[m, n] * color[m, n]
            beta[m] *= 1 - alpha[m, n]
            if beta[m] <= min_throughput:
                break
        else:
            pass
    if surface_radiance is not None:
        hit = np.isfinite(t_surface) & (beta > min_throughput)
        L[hit] += beta[hit, None] * np.asarray(surface_radiance, np.float64)[hit]
    return L
