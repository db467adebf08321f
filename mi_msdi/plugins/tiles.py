"""Screen-space tiles for the camera rays of a pinhole camera (``gaussian_rf``'s
``camera_rays="auto"``): which Gaussians each ray may enter, in an order that bounds their
entry distance, without a BVH traversal per Gaussian.

The BVH walk (``common.next_candidate``) restarts a traversal from the root for every Gaussian
it composites (about 50 per camera ray in a dense cloud); Mitsuba's Python API has no k-buffer
of hits per traversal. Camera rays of a pinhole camera all leave one point, so, as a rasteriser
does, the candidates can be binned once per render: each candidate ellipsoid's exact projected
bounding box (in u = x/z, v = y/z of the camera frame) is split into tiles of the image plane,
and each tile keeps its candidates sorted by a lower bound of their distance from the camera
(``s = |c − P|`` minus the half-depth along the line of sight). A ray walks its tile's list
front to back and computes the exact entry of each candidate; a small per-ray buffer (a k-buffer) releases the entered
candidates in entry order once the next candidate's bound ``s`` lies beyond them, so the
compositing order is the BVH walk's (candidate-entry order) unless more than ``k`` entered
candidates are pending at once (then the nearest pending one goes first).

This module holds the binning, once per render (the candidates' geometry in one Dr.Jit kernel,
the lists in numpy); the per-ray walk is in ``gaussian_rf``. Shapes are given in comments: N
candidates, E list entries, T tiles. Measured in ``bench/RESULTS.md`` ("Renderer, current").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ENTRY_LIMIT = 1 << 24  # list entries per render (64 MiB of indices) beyond which the BVH walk is used
PAD = 1e-4  # relative widening of the projected bounds (float32 ray directions)


@dataclass(frozen=True)
class Grid:
    """The image-plane tiles: ``gx × gy`` cells of ``du × dv`` from (``u0``, ``v0``)."""

    u0: float
    v0: float
    du: float
    dv: float
    gx: int
    gy: int

    @property
    def count(self) -> int:
        return self.gx * self.gy


@dataclass(frozen=True)
class TileLists:
    """Per tile, its candidates front to back: tile t's are ``index[start[t]:start[t + 1]]``.

    index (E,) uint32: the candidate (row of the tables below) of each list entry;
    start (T+1,) uint32; bound (N,) float32: s, the lower bound of the entry distance from the
    camera; center (N,3) float32; whiten (N,9) float32: diag(1/a) Rᵀ row-major (a: semi-axes)."""

    grid: Grid
    index: np.ndarray
    start: np.ndarray
    bound: np.ndarray
    center: np.ndarray
    whiten: np.ndarray


def camera_frame(to_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(4,4) camera-to-world matrix -> position P (3,) and frame F (3,3), rows = the camera's
    x, y and viewing (z) axes in world space (Mitsuba's cameras look along their +z)."""
    m = np.asarray(to_world, np.float64)
    axes = m[:3, :3].T
    return m[:3, 3].copy(), axes / np.linalg.norm(axes, axis=1, keepdims=True)


def candidate_geometry(data, extent: float, position: np.ndarray, frame: np.ndarray) -> dict[str, np.ndarray]:
    """What binning and the per-ray walk need of a shape's candidate ellipsoids, computed in one
    Dr.Jit kernel (float32) and returned as numpy arrays: ``data`` is the shape's Mitsuba array
    (N·10: centre, scale, quaternion xyzw; semi-axes a = scale · ``extent``), the camera sits at
    ``position`` (3,) with ``frame`` (3,3) (rows: its x, y, viewing axes).

    - ``lo``, ``hi`` (N,2): exact image-plane bounds in (u, v) = (x/z, y/z) of the camera frame:
      the plane x − u z = 0 touches the ellipsoid (centre c, M = A Aᵀ with A = F R diag(a)) where
      (c_x − u c_z)² = M_xx − 2u M_xz + u² M_zz, a quadratic in u whose discriminant is expanded
      (c_z² M_xx + c_x² M_zz − 2 c_x c_z M_xz + M_xz² − M_xx M_zz) so that float32 does not cancel
      it; −inf/+inf where the ellipsoid reaches the camera plane (every direction in front), and
      lo > hi where it lies wholly behind the camera;
    - ``bound`` (N,): |c − P| − |Aᵀ u| with u = (c − P)/|c − P|, a lower bound of the distance at
      which a camera ray enters it (every point x = c + A s, |s| ≤ 1, has |x − P| ≥ u·(x − P) ≥
      |c − P| − |Aᵀ u|): the ellipsoid's half-depth along the line of sight, so that a thin
      Gaussian seen face on is bounded by its thickness rather than its width;
    - ``center`` (N,3) and ``whiten`` (N,9): diag(1/a) Rᵀ row-major, for the exact entry test."""
    import drjit as dr
    import mitsuba as mi

    n = dr.width(data) // 10
    idx = dr.arange(mi.UInt32, n) * 10
    f = [dr.gather(mi.Float, dr.detach(data), idx + k) for k in range(10)]
    c = mi.Vector3f(f[0], f[1], f[2])
    a = dr.maximum(mi.Vector3f(f[3], f[4], f[5]) * extent, 1e-30)
    rot = dr.quat_to_matrix(mi.Matrix3f, dr.normalize(mi.Quaternion4f(f[6], f[7], f[8], f[9])))
    fm = mi.Matrix3f(*(dr.opaque(mi.Float, float(x)) for x in np.asarray(frame).ravel()))  # opaque: one
    rel = c - mi.Vector3f(*(dr.opaque(mi.Float, float(x)) for x in position))  # kernel for every camera
    cam = fm @ rel
    fr = fm @ rot
    axes = [[fr[i][j] * a[j] for j in range(3)] for i in range(3)]  # F R diag(a)

    def m(i, k):
        return axes[i][0] * axes[k][0] + axes[i][1] * axes[k][1] + axes[i][2] * axes[k][2]

    cz, mzz = cam[2], m(2, 2)
    az = cz * cz - mzz
    reaches = az <= 0
    behind = cz + dr.safe_sqrt(mzz) <= 0
    lo, hi = [], []
    for k in (0, 1):
        ck, mkk, mkz = cam[k], m(k, k), m(k, 2)
        b = ck * cz - mkz
        disc = cz * cz * mkk + ck * ck * mzz - 2.0 * ck * cz * mkz + mkz * mkz - mkk * mzz
        root = dr.safe_sqrt(disc)
        lo.append(dr.select(behind, dr.inf, dr.select(reaches, -dr.inf, (b - root) / az)))
        hi.append(dr.select(behind, -dr.inf, dr.select(reaches, dr.inf, (b + root) / az)))
    dist = dr.norm(rel)
    view = rel / dr.maximum(dist, 1e-30)  # from the camera to the centre
    bound = dist - dr.norm(mi.Vector3f(*(a[j] * sum(rot[k][j] * view[k] for k in range(3)) for j in range(3))))
    whiten = [rot[k][r] / a[r] for r in range(3) for k in range(3)]  # row r of diag(1/a) Rᵀ
    out = [*lo, *hi, bound, c[0], c[1], c[2], *whiten]
    dr.eval(out)
    arr = [np.array(x, np.float32) for x in out]
    return {
        "lo": np.stack(arr[0:2], 1),
        "hi": np.stack(arr[2:4], 1),
        "bound": arr[4],
        "center": np.stack(arr[5:8], 1),
        "whiten": np.stack(arr[8:17], 1),
    }


def grid_for(u0: float, u1: float, v0: float, v1: float, width: int, height: int, tile: int) -> Grid:
    """Tiles of about ``tile`` pixels over the image-plane extent [u0, u1] × [v0, v1] of the rays
    of a ``width`` × ``height`` film."""
    gx, gy = max(1, -(-width // tile)), max(1, -(-height // tile))
    du, dv = max(u1 - u0, 1e-12) / gx * (1 + 1e-6), max(v1 - v0, 1e-12) / gy * (1 + 1e-6)
    return Grid(u0, v0, du, dv, gx, gy)


TILE_PER_DIAMETER = 0.6  # tile edge over the candidates' median projected diameter


def tile_for(geometry: dict[str, np.ndarray], pixel: float, largest: int = 16) -> int:
    """A tile edge (pixels, 1..``largest``): ``TILE_PER_DIAMETER`` times the median projected
    diameter of the candidates, ``pixel`` the width of a pixel in u. A ray tests every entry of
    its tile's list, about ((tile + diameter) / diameter)² per candidate it enters, and each
    candidate is listed in about ((diameter + tile) / tile)² tiles: 8-px tiles suit a cloud of
    10-px Gaussians (``bench/render.py``: 4 px and 16 px slower) and cost a far human of 1-px
    ones 81 tests per hit (slower than the BVH walk)."""
    width = geometry["hi"][:, 0] - geometry["lo"][:, 0]
    width = width[np.isfinite(width) & (width > 0)]
    if len(width) == 0:
        return largest
    return int(np.clip(np.round(TILE_PER_DIAMETER * np.median(width) / pixel), 1, largest))


def bin_candidates(geometry: dict[str, np.ndarray], grid: Grid) -> TileLists | None:
    """Bin candidates (:func:`candidate_geometry`, possibly of several shapes concatenated) into
    the tiles of ``grid``; None where the lists would exceed ``ENTRY_LIMIT`` entries (the caller
    walks the BVH). The candidates are put in order of their bound first and the entries then
    sorted by tile only, stably (a radix sort of 16-bit keys where the tiles fit)."""
    lo, hi = geometry["lo"].astype(np.float64), geometry["hi"].astype(np.float64)
    with np.errstate(invalid="ignore"):
        pad = np.nan_to_num(PAD * (hi - lo), posinf=0.0) + 1e-6
        lo, hi = lo - pad, hi + pad
        g = grid
        x0 = np.floor((lo[:, 0] - g.u0) / g.du)
        x1 = np.floor((hi[:, 0] - g.u0) / g.du)
        y0 = np.floor((lo[:, 1] - g.v0) / g.dv)
        y1 = np.floor((hi[:, 1] - g.v0) / g.dv)
    seen = (x1 >= 0) & (x0 <= g.gx - 1) & (y1 >= 0) & (y0 <= g.gy - 1) & (lo[:, 0] <= hi[:, 0])
    by_bound = np.argsort(geometry["bound"])
    ids = by_bound[seen[by_bound]]  # (S,) the seen candidates, nearest bound first
    x0, x1 = (np.clip(v[ids], 0, g.gx - 1).astype(np.int32) for v in (x0, x1))
    y0, y1 = (np.clip(v[ids], 0, g.gy - 1).astype(np.int32) for v in (y0, y1))
    wx = x1 - x0 + 1
    counts = wx * (y1 - y0 + 1)
    total = int(counts.sum(dtype=np.int64))
    if total > ENTRY_LIMIT:
        return None
    owner = np.repeat(np.arange(len(ids), dtype=np.int32), counts)  # (E,) which seen candidate
    k = np.arange(total, dtype=np.int32) - np.repeat((np.cumsum(counts) - counts).astype(np.int32), counts)
    w = wx[owner]
    tile = (y0[owner] + k // w) * g.gx + x0[owner] + k % w
    order = np.argsort(tile.astype(np.uint16 if g.count <= 1 << 16 else np.uint32), kind="stable")
    start = np.zeros(g.count + 1, np.int64)
    np.cumsum(np.bincount(tile, minlength=g.count), out=start[1:])
    return TileLists(
        grid,
        ids[owner[order]].astype(np.uint32),
        start.astype(np.uint32),
        geometry["bound"],
        geometry["center"],
        geometry["whiten"],
    )
