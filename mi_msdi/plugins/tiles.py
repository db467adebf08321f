"""Screen-space tiles for the camera rays of a pinhole camera (``gaussian_rf``'s
``camera_rays="tiles"``): which Gaussians each ray may enter, in an order that bounds their
entry distance, without a BVH traversal per Gaussian.

The BVH walk (``common.next_candidate``) restarts a traversal from the root for every Gaussian
it composites (about 50 per camera ray in a dense cloud); Mitsuba's Python API has no k-buffer
of hits per traversal. Camera rays of a pinhole camera all leave one point, so, as a rasteriser
does, the candidates can be binned once per render: each candidate ellipsoid's exact projected
bounding box (in u = x/z, v = y/z of the camera frame) is split into tiles of the image plane,
and each tile keeps its candidates sorted by a lower bound of their distance from the camera
(``s = |c − P| − longest semi-axis``). A ray walks its tile's list front to back and computes
the exact entry of each candidate; a small per-ray buffer (a k-buffer) releases the entered
candidates in entry order once the next candidate's bound ``s`` lies beyond them, so the
compositing order is the BVH walk's (candidate-entry order) unless more than ``k`` entered
candidates are pending at once (then the nearest pending one goes first).

This module is the numpy part (the binning, once per render); the per-ray walk is in
``gaussian_rf``. Shapes are given in comments: N candidates, E list entries, T tiles.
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


def quat_xyzw_to_matrix(q: np.ndarray) -> np.ndarray:
    """(N,4) xyzw (normalised here) -> (N,3,3) rotation matrices (float64)."""
    q = np.asarray(q, np.float64)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    return np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                     2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                     2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], 1).reshape(-1, 3, 3)


def projected_bounds(center: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact image-plane bounds of ellipsoids {x : (x − c)ᵀ M⁻¹ (x − c) ≤ 1} seen from the origin
    along +z: center (N,3), cov = M (N,3,3), both in the camera frame. Returns lo, hi (N,2) in
    (u, v) = (x/z, y/z); lo = −inf, hi = +inf where the ellipsoid reaches the plane z = 0
    (it covers every direction in front), and lo > hi where it lies wholly behind the camera.

    The plane through the origin x − u z = 0 touches the ellipsoid where the support function
    equals the centre's offset: (c_x − u c_z)² = M_xx − 2u M_xz + u² M_zz, a quadratic in u."""
    cz, mzz = center[:, 2], cov[:, 2, 2]
    a = cz * cz - mzz
    lo, hi = np.full((len(center), 2), -np.inf), np.full((len(center), 2), np.inf)
    ok = a > 0
    for k in (0, 1):
        ck, mkk, mkz = center[:, k], cov[:, k, k], cov[:, k, 2]
        b = ck * cz - mkz
        c = ck * ck - mkk
        root = np.sqrt(np.maximum(b * b - a * c, 0.0))
        with np.errstate(divide="ignore", invalid="ignore"):
            u1, u2 = (b - root) / a, (b + root) / a
        lo[ok, k], hi[ok, k] = u1[ok], u2[ok]
    behind = cz + np.sqrt(np.maximum(mzz, 0.0)) <= 0
    lo[behind], hi[behind] = np.inf, -np.inf
    return lo, hi


def grid_for(u: np.ndarray, v: np.ndarray, width: int, height: int, tile: int) -> Grid:
    """Tiles of about ``tile`` pixels over the image-plane extent of the rays (u, v: (R,))."""
    gx, gy = max(1, -(-width // tile)), max(1, -(-height // tile))
    u0, u1, v0, v1 = float(u.min()), float(u.max()), float(v.min()), float(v.max())
    du, dv = max(u1 - u0, 1e-12) / gx * (1 + 1e-6), max(v1 - v0, 1e-12) / gy * (1 + 1e-6)
    return Grid(u0, v0, du, dv, gx, gy)


def bin_candidates(center: np.ndarray, semi_axes: np.ndarray, quat_xyzw: np.ndarray, position: np.ndarray,
                   frame: np.ndarray, grid: Grid) -> TileLists | None:
    """Bin candidate ellipsoids (centre (N,3), semi-axes (N,3), rotation xyzw (N,4), world
    space) into the tiles of ``grid`` for a camera at ``position`` (3,) with ``frame`` (3,3);
    None where the lists would exceed ``ENTRY_LIMIT`` entries (the caller walks the BVH)."""
    c = np.asarray(center, np.float64)
    a = np.maximum(np.asarray(semi_axes, np.float64), 1e-30)
    rot = quat_xyzw_to_matrix(quat_xyzw)
    rel = c - position
    cov = np.einsum("nij,nj,nkj->nik", rot, a * a, rot)  # R diag(a²) Rᵀ
    lo, hi = projected_bounds(rel @ frame.T, frame @ cov @ frame.T)
    pad = PAD * (hi - lo) + 1e-6
    lo, hi = lo - pad, hi + pad
    g = grid
    with np.errstate(invalid="ignore"):
        x0 = np.floor((lo[:, 0] - g.u0) / g.du)
        x1 = np.floor((hi[:, 0] - g.u0) / g.du)
        y0 = np.floor((lo[:, 1] - g.v0) / g.dv)
        y1 = np.floor((hi[:, 1] - g.v0) / g.dv)
    seen = (x1 >= 0) & (x0 <= g.gx - 1) & (y1 >= 0) & (y0 <= g.gy - 1) & (lo[:, 0] <= hi[:, 0])
    x0, x1 = np.clip(x0, 0, g.gx - 1), np.clip(x1, 0, g.gx - 1)
    y0, y1 = np.clip(y0, 0, g.gy - 1), np.clip(y1, 0, g.gy - 1)
    ids = np.nonzero(seen)[0]
    x0, x1, y0, y1 = (v[ids].astype(np.int64) for v in (x0, x1, y0, y1))
    wx = x1 - x0 + 1
    counts = wx * (y1 - y0 + 1)
    total = int(counts.sum())
    if total > ENTRY_LIMIT:
        return None
    bound = np.linalg.norm(rel, axis=1) - a.max(1)
    rank = np.empty(len(c), np.int64)
    rank[np.argsort(bound, kind="stable")] = np.arange(len(c))
    owner = np.repeat(np.arange(len(ids)), counts)  # (E,) which seen candidate
    k = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)  # index within its rectangle
    tile = (y0[owner] + k // wx[owner]) * g.gx + x0[owner] + k % wx[owner]
    cand = ids[owner]
    order = np.argsort(tile * len(c) + rank[cand], kind="stable")
    start = np.zeros(g.count + 1, np.int64)
    np.cumsum(np.bincount(tile, minlength=g.count), out=start[1:])
    whiten = (rot.transpose(0, 2, 1) / a[:, :, None]).reshape(-1, 9)  # diag(1/a) Rᵀ
    return TileLists(grid, cand[order].astype(np.uint32), start.astype(np.uint32), bound.astype(np.float32),
                     c.astype(np.float32), whiten.astype(np.float32))
