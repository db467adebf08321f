"""The MSDI losses (paper eqs. 8-11; eq. 7 is :class:`mi_msdi.prior.guidance.MSDS`), pure torch.

Shapes: N frames; r (N,3) root (pelvis) positions; J (N,22,3) joints; V (N,V,3) vertices.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import torch
from scipy.spatial import cKDTree

from ..body.features import heading_angle


def trajectory_loss(
    r: torch.Tensor,
    r_plan: torch.Tensor,
    w_middle: float = 1.0,
    w_end: float = 10.0,
    axis_weight: torch.Tensor | None = None,
) -> torch.Tensor:
    """Eq. 8: λ_middle Σ_{i=2..N-1} ||r^i − r^i_LLM||² + λ_end Σ_{i∈{1,N}} ||r^i − r^i_LLM||².

    ``axis_weight`` (N,3) optionally weights the axes per frame (e.g. the height only where the
    plan prescribes it)."""
    d = (r - r_plan) ** 2
    if axis_weight is not None:
        d = d * axis_weight
    per = d.sum(-1)
    return w_middle * per[1:-1].sum() + w_end * (per[0] + per[-1])


def smoothness_loss(r: torch.Tensor, fps: float = 20.0) -> torch.Tensor:
    """Eq. 9: Σ_i ||d³r/dt³||² by third finite differences (r (N,D) or (N,K,3))."""
    if r.shape[0] < 4:
        return r.new_zeros(())
    d3 = (r[3:] - 3 * r[2:-1] + 3 * r[1:-2] - r[:-3]) * fps**3
    return (d3**2).sum() / fps**6  # in (metres per frame³)² so that weights stay O(1)


def collision_loss(
    human_pts: torch.Tensor,
    human_normals: torch.Tensor,
    obj_pts: np.ndarray,
    obj_min: np.ndarray,
    obj_max: np.ndarray,
    margin: float = 0.01,
    reach: float = float("inf"),
) -> tuple[torch.Tensor, dict]:
    """Eq. 10, two-stage, for every frame at once.

    1. per frame, intersect the human's 3D bounding box with the object's; if empty, no cost;
    2. take the object points o inside the intersection C, their nearest human points h (posed
       vertices or bound Gaussian means) of that frame with outward normals n, and penalise
       max(n·(h − o), −ε_c) (shifted by +ε_c so that a clear pose costs 0).

    human_pts, human_normals (F,M,3) (or (M,3): one frame) carry gradients; obj_pts (K,3) numpy.
    Returns the sum over frames and {"points": (frame, object point) pairs tested, "depth": the
    deepest n·(h − o)}. The boxes and the penalty are computed for all frames at once (one graph
    node each, whatever the number of frames); only the nearest-neighbour queries run per frame,
    on a KD-tree of that frame's points (faster, measured, than one tree over all frames), in
    threads (the same neighbours, ~1.9x faster on 2 cores). The boxes are compared in the human
    points' precision (float32): object points lying exactly on the object's own box planes are in
    or out by rounding (known; comparing in float64 includes every face of a box and leaves the
    collision test at 2.8 cm instead of 0: the sign test then fights itself on a face that slices
    through the body — to be redesigned).

    ``reach``: object points farther than this from every human point are outside the body (no
    body point is that deep inside it) and are not paired. Without the bound such far points can
    still cost through the nearest-point sign test, whose normal is then nearly perpendicular to
    h − o (bench/collision.py, "sit on the chair": 84 % of the loss came from points more than
    0.3 m from the body), and the bounded queries are cheaper."""
    if human_pts.dim() == 2:
        human_pts, human_normals = human_pts[None], human_normals[None]
    zero = human_pts.sum() * 0.0
    hp = human_pts.detach()
    lo = torch.maximum(hp.min(1).values, torch.as_tensor(obj_min, dtype=hp.dtype)).cpu().numpy()  # (F,3)
    hi = torch.minimum(hp.max(1).values, torch.as_tensor(obj_max, dtype=hp.dtype)).cpu().numpy()
    obj = np.asarray(obj_pts)
    inside = np.all(lo < hi, axis=1)[:, None] & np.all((obj[None] >= lo[:, None]) & (obj[None] <= hi[:, None]), axis=2)
    frame, k = np.nonzero(inside)  # (P,) pairs, frame-major
    if len(k) == 0:
        return zero, {"points": 0, "depth": 0.0}
    hp_np = hp.cpu().numpy()
    nearest = np.empty(len(k), np.int64)
    starts = np.searchsorted(frame, np.arange(len(hp_np) + 1))

    M = hp_np.shape[1]

    def query(f):  # scipy releases the GIL in the tree: frames run on every core
        sl = slice(starts[f], starts[f + 1])
        nearest[sl] = cKDTree(hp_np[f]).query(obj[k[sl]], k=1, distance_upper_bound=reach)[1] + f * M

    todo = np.unique(frame)
    with ThreadPoolExecutor(max_workers=max(1, min(len(todo), os.cpu_count() or 1))) as pool:
        list(pool.map(query, todo))
    found = nearest - frame * M < M  # scipy returns index M where nothing lies within reach
    if not found.all():
        frame, k, nearest = frame[found], k[found], nearest[found]
        if len(k) == 0:
            return zero, {"points": 0, "depth": 0.0}
    nearest = torch.from_numpy(nearest)
    h = human_pts.reshape(-1, 3)[nearest]
    n = human_normals.reshape(-1, 3)[nearest]
    o = torch.from_numpy(obj[k]).to(h.dtype)
    s = (n * (h - o)).sum(-1)  # > 0: the object point is behind the human surface (inside)
    pen = torch.clamp(s, min=-margin) + margin
    return pen.sum(), {"points": int(len(k)), "depth": float(s.detach().clamp(min=0).max())}


class SignedDistanceGrid:
    """An object's signed distance (m; < 0 inside) sampled once on a regular grid over its box
    grown by ``pad``, read back by trilinear interpolation (``grid_sample``): differentiable in the
    query points and one vectorised lookup for every frame and point. Beyond the grid a point is
    at least ``pad`` from the object and reads the border value (> 0: outside).

    Built from a triangle mesh with libigl's winding-number signed distance, so a mesh made of
    overlapping closed parts (our procedural furniture) is inside wherever any part is."""

    def __init__(self, values: np.ndarray, origin: np.ndarray, spacing: float):
        self.values = torch.as_tensor(values, dtype=torch.float32)  # (X,Y,Z)
        self.origin = torch.as_tensor(np.asarray(origin), dtype=torch.float32)  # (3,) the grid's first corner
        self.spacing = float(spacing)
        self.extent = self.spacing * (torch.tensor(self.values.shape, dtype=torch.float32) - 1)
        self._volume = self.values.permute(2, 1, 0)[None, None].contiguous()  # (1,1,Z,Y,X): grid_sample's layout

    @classmethod
    def of_mesh(
        cls, vertices: np.ndarray, faces: np.ndarray, spacing: float = 0.01, pad: float = 0.1
    ) -> "SignedDistanceGrid":
        import igl

        V, Fc = np.asarray(vertices, np.float64), np.asarray(faces, np.int64)
        lo, hi = V.min(0) - pad, V.max(0) + pad
        n = np.maximum(np.ceil((hi - lo) / spacing).astype(int) + 1, 2)
        axes = [lo[i] + spacing * np.arange(n[i]) for i in range(3)]
        P = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        d = igl.signed_distance(P, V, Fc, sign_type=igl.SIGNED_DISTANCE_TYPE_FAST_WINDING_NUMBER)[0]
        return cls(d.reshape(n).astype(np.float32), lo, spacing)

    def __call__(self, points: torch.Tensor) -> torch.Tensor:
        """Signed distance (...) at ``points`` (...,3)."""
        u = (points - self.origin.to(points.dtype)) / self.extent.to(points.dtype) * 2 - 1  # [-1,1] on the grid
        g = u.reshape(1, 1, 1, -1, 3)  # grid_sample takes (x, y, z) = our (X, Y, Z) indices
        d = torch.nn.functional.grid_sample(
            self._volume.to(points.dtype), g, mode="bilinear", padding_mode="border", align_corners=True
        )
        return d.reshape(points.shape[:-1])


def sdf_collision_loss(
    points: torch.Tensor, sdf: SignedDistanceGrid, margin: float = 0.01
) -> tuple[torch.Tensor, dict]:
    """Body points (F,M,3) inside an object or closer than ``margin`` to it: Σ max(margin − d, 0)
    over the signed distances d of the object's :class:`SignedDistanceGrid` (the same hinge as
    eq. 10 with the roles swapped: the body's points against the object's inside). Returns the
    sum and {"points": the points within the margin, "depth": the deepest −d}."""
    d = sdf(points)
    pen = torch.clamp(margin - d, min=0)
    return pen.sum(), {
        "points": int((pen > 0).sum()),
        "depth": float((-d.detach()).clamp(min=0).max()) if d.numel() else 0.0,
    }


def foot_contact_loss(J: torch.Tensor, height: torch.Tensor, active: torch.Tensor, rest_foot: float) -> torch.Tensor:
    """Feet on a support of height ``height`` (N,) where ``active`` (N,): the lower foot joint sits
    at its rest height above the support (no floating, no sinking)."""
    low = torch.minimum(J[:, 10, 1], J[:, 11, 1])
    return (((low - height - rest_foot) ** 2) * active).sum()


def foot_skate_loss(J: torch.Tensor, contact: torch.Tensor) -> torch.Tensor:
    """Horizontal velocity (m per frame, squared) of the foot joints (left ankle, left toe, right
    ankle, right toe: 7, 10, 8, 11) weighted by their contact probability ``contact`` (N,4) in
    [0,1] (e.g. the foot-contact channels of the prior's x̂0)."""
    f = J[:, [7, 10, 8, 11]]
    v = f[1:, :, [0, 2]] - f[:-1, :, [0, 2]]
    w = 0.5 * (contact[1:] + contact[:-1])
    return (w * (v**2).sum(-1)).sum()


def footstep_loss(J: torch.Tensor, ankle: torch.Tensor, toe: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Σ weight · (|ankle − planned|² + |toe − planned|²) over frames and feet: the ankle and toe
    joints (7, 10 left; 8, 11 right) of J against a footstep plan's paths ``ankle``, ``toe``
    (N,2,3), ``weight`` (N,2) (:class:`mi_msdi.planning.footsteps.Footsteps`)."""
    d = ((J[:, [7, 8]] - ankle) ** 2).sum(-1) + ((J[:, [10, 11]] - toe) ** 2).sum(-1)
    return (weight * d).sum()


def heading_loss(J: torch.Tensor, heading: torch.Tensor, weight: torch.Tensor | None = None) -> torch.Tensor:
    """1 − cos(θ − θ_plan) per frame, θ the body's facing from hips and shoulders (HumanML3D's
    face joints, unsmoothed), summed with ``weight`` (N,) (e.g. only where the root moves)."""
    theta = heading_angle(J, sigma=0.0)
    per = 1.0 - torch.cos(theta - heading)
    return (per * weight).sum() if weight is not None else per.sum()
