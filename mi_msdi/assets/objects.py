"""Static objects: procedural metric furniture, user meshes and user 3DGS PLYs.

Every :class:`SceneObject` exposes what rendering and collision need: Gaussians for the
radiance-field renderer, the mesh (when there is one), surface points with normals and an
axis-aligned bounding box. Procedural furniture rests on y = 0, centred on the origin in x/z
before ``position`` is applied. Units are metres.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field

import numpy as np
import torch
import trimesh

from ..body.rotations import matrix_to_quaternion
from .gaussians import GaussianCloud, read_ply, rgb_to_sh_dc, transform_cloud
from ..errors import UserError


class ObjectError(UserError):
    """An object file does not load or an object name/parameter is unknown."""


@dataclass
class SceneObject:
    name: str
    gaussians: GaussianCloud
    mesh: trimesh.Trimesh | None = None
    color: tuple[float, float, float] = (0.6, 0.45, 0.3)
    kind: str | None = None  # the procedural kind ("chair"), None for a user's file
    top_height: float = field(init=False)

    def __post_init__(self):
        self.top_height = float(self.aabb[1][1])

    @property
    def aabb(self) -> tuple[np.ndarray, np.ndarray]:
        if self.mesh is not None:
            return self.mesh.bounds[0].copy(), self.mesh.bounds[1].copy()
        m = self.gaussians.means.detach().numpy()
        return m.min(0), m.max(0)

    def surface_points(self, count: int = 10000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Points (M,3) and outward unit normals (M,3) on the surface."""
        if self.mesh is not None:
            log = logging.getLogger("trimesh")
            level = log.level
            log.setLevel(logging.ERROR)  # its "only got N/M samples!" warning is expected: we top up
            try:
                pts, fidx = trimesh.sample.sample_surface_even(self.mesh, count, seed=seed)
            finally:
                log.setLevel(level)
            if len(pts) < count // 2:  # sample_surface_even may reject many; top up
                extra, fx = trimesh.sample.sample_surface(self.mesh, count - len(pts), seed=seed)
                pts, fidx = np.concatenate([pts, extra]), np.concatenate([fidx, fx])
            return np.asarray(pts), np.asarray(self.mesh.face_normals[fidx])
        g = self.gaussians
        from ..body.rotations import quaternion_to_matrix

        R = quaternion_to_matrix(g.quats).numpy()
        axis = np.argmin(g.scales.numpy(), 1)  # the flat axis of each Gaussian is its normal
        n = R[np.arange(len(g)), :, axis]
        centre = g.means.numpy().mean(0)
        n *= np.sign(((g.means.numpy() - centre) * n).sum(1, keepdims=True) + 1e-12)
        return g.means.numpy().copy(), n

    def support_height(self, grid: int = 8, inner: float = 0.6, seed: int = 0) -> float:
        """Height of the surface one sits or stands on: over a grid of columns covering the inner
        ``inner`` fraction of the footprint, the highest upward-facing surface point of each
        column, then the median over columns. A chair gives its seat (the backrest covers few
        columns), a sofa its cushions, a table or box its top."""
        pts, nrm = self.surface_points(20000, seed=seed)
        up = nrm[:, 1] > 0.7
        pts = pts[up] if up.any() else pts
        lo, hi = self.aabb
        c, h = (lo + hi) / 2, (hi - lo) / 2 * inner
        tops = []
        for i in range(grid):
            for k in range(grid):
                x0 = c[0] - h[0] + 2 * h[0] * i / grid
                z0 = c[2] - h[2] + 2 * h[2] * k / grid
                m = (
                    (pts[:, 0] >= x0)
                    & (pts[:, 0] < x0 + 2 * h[0] / grid)
                    & (pts[:, 2] >= z0)
                    & (pts[:, 2] < z0 + 2 * h[2] / grid)
                )
                if m.any():
                    tops.append(pts[m, 1].max())
        return float(np.median(tops)) if tops else float(hi[1])

    def seat_front(self, seed: int = 0, support: float | None = None) -> tuple[float, float] | None:
        """The floor direction (x, z) a seat opens toward: away from its backrest (the surface
        rising more than 15 cm above the seat, when it sits to one side of the footprint); None
        for objects without one (a box, a stool, a table). ``support``: the seat height when the
        caller has it (else :meth:`support_height`)."""
        pts, _ = self.surface_points(20000, seed=seed)
        seat = self.support_height(seed=seed) if support is None else support
        high = pts[pts[:, 1] > seat + 0.15]
        lo, hi = self.aabb
        if len(high) < 0.02 * len(pts):
            return None
        off = (high[:, [0, 2]].mean(0) - (lo + hi)[[0, 2]] / 2) / np.maximum((hi - lo)[[0, 2]] / 2, 1e-6)
        if np.linalg.norm(off) < 0.4:  # spread over the whole top: not a backrest
            return None
        d = -off * (hi - lo)[[0, 2]] / 2
        d /= np.linalg.norm(d)
        return float(d[0]), float(d[1])

    def footprint(self) -> np.ndarray:
        """(4,2) x/z rectangle of the bounding box, counter-clockwise."""
        lo, hi = self.aabb
        return np.array([[lo[0], lo[2]], [hi[0], lo[2]], [hi[0], hi[2]], [lo[0], hi[2]]])


# ---------------------------------------------------------------------------------------------
# procedural furniture
# ---------------------------------------------------------------------------------------------


def _box(extents, center) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=extents, transform=trimesh.transformations.translation_matrix(center))


def _table(w=1.2, d=0.7, h=0.75, top=0.04, leg=0.06):
    parts = [_box((w, top, d), (0, h - top / 2, 0))]
    for sx in (-1, 1):
        for sz in (-1, 1):
            parts.append(_box((leg, h - top, leg), (sx * (w / 2 - leg), (h - top) / 2, sz * (d / 2 - leg))))
    return parts


def _chair(w=0.45, d=0.45, seat=0.45, back=0.45, t=0.04, leg=0.04):
    parts = [_box((w, t, d), (0, seat - t / 2, 0)), _box((w, back, t), (0, seat + back / 2, -d / 2 + t / 2))]
    for sx in (-1, 1):
        for sz in (-1, 1):
            parts.append(_box((leg, seat - t, leg), (sx * (w / 2 - leg), (seat - t) / 2, sz * (d / 2 - leg))))
    return parts


def _stool(r=0.18, h=0.5):
    seat = trimesh.creation.cylinder(radius=r, height=0.05, sections=24)
    seat.apply_translation((0, 0, h - 0.025))
    seat.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, (1, 0, 0)))
    post = trimesh.creation.cylinder(radius=0.03, height=h - 0.05, sections=12)
    post.apply_translation((0, 0, (h - 0.05) / 2))
    post.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, (1, 0, 0)))
    return [seat, post]


def _sofa(w=1.8, d=0.85, seat=0.42, back=0.8, arm=0.6):
    return [
        _box((w, seat, d), (0, seat / 2, 0)),
        _box((w, back, 0.2), (0, back / 2, -d / 2 + 0.1)),
        _box((0.18, arm, d), (-w / 2 + 0.09, arm / 2, 0)),
        _box((0.18, arm, d), (w / 2 - 0.09, arm / 2, 0)),
    ]


FURNITURE = {
    "table": (_table, (0.55, 0.38, 0.22)),
    "chair": (_chair, (0.45, 0.30, 0.18)),
    "stool": (_stool, (0.30, 0.30, 0.32)),
    "box": (lambda s=0.5: [_box((s, s, s), (0, s / 2, 0))], (0.70, 0.55, 0.35)),
    "sofa": (_sofa, (0.35, 0.42, 0.30)),
    "step": (lambda w=1.0, d=0.6, h=0.2: [_box((w, h, d), (0, h / 2, 0))], (0.60, 0.60, 0.62)),
    "platform": (lambda w=1.5, d=1.5, h=0.4: [_box((w, h, d), (0, h / 2, 0))], (0.55, 0.55, 0.58)),
}


def furniture_mesh(kind: str, **dims) -> trimesh.Trimesh:
    if kind not in FURNITURE:
        raise ObjectError(f"unknown object {kind!r}; choose one of {sorted(FURNITURE)} or pass a mesh/PLY file")
    return trimesh.util.concatenate(FURNITURE[kind][0](**dims))


def gaussians_on_mesh(
    mesh: trimesh.Trimesh, color, count: int | None = None, seed: int = 0, spacing: float = 0.02, opacity: float = 0.98
) -> GaussianCloud:
    """Flat Gaussians on a mesh surface (area-weighted), oriented with the face normals."""
    count = count or int(np.clip(mesh.area / spacing**2, 500, 60000))
    rng = np.random.default_rng(seed)
    pts, fidx = trimesh.sample.sample_surface(mesh, count, seed=seed)
    n = np.asarray(mesh.face_normals[fidx], np.float64)
    helper = np.where(np.abs(n[:, 1:2]) < 0.9, np.array([[0.0, 1, 0]]), np.array([[1.0, 0, 0]]))
    t = np.cross(helper, n)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    b = np.cross(n, t)
    R = torch.tensor(np.stack([t, b, n], -1))
    r = np.sqrt(mesh.area / count)
    scales = np.stack([np.full(count, r * 0.8), np.full(count, r * 0.8), np.full(count, 0.003)], 1)
    col = np.clip(np.asarray(color)[None] * (1 + rng.normal(scale=0.04, size=(count, 1))), 0, 1)
    shade = 0.75 + 0.25 * np.clip(n[:, 1:2], 0, 1)  # baked top light so flat colours read as 3D
    return GaussianCloud(
        means=torch.tensor(pts + n * 0.0015, dtype=torch.float32),
        quats=matrix_to_quaternion(R).float(),
        scales=torch.tensor(scales, dtype=torch.float32),
        opacities=torch.full((count,), opacity),
        sh=torch.tensor(rgb_to_sh_dc(col * shade), dtype=torch.float32)[:, None],
    )


def procedural_object(
    kind: str,
    position=(0.0, 0.0, 0.0),
    yaw: float = 0.0,
    count: int | None = None,
    seed: int = 0,
    color: tuple[float, float, float] | None = None,
    **dims,
) -> SceneObject:
    """A procedural piece of furniture standing on y = 0 at ``position`` (x, y, z), turned by
    ``yaw`` radians about +Y, in ``color`` (linear RGB; default: the kind's own)."""
    mesh = furniture_mesh(kind, **dims)
    T = trimesh.transformations.rotation_matrix(yaw, (0, 1, 0))
    T[:3, 3] = position
    mesh.apply_transform(T)
    color = FURNITURE[kind][1] if color is None else tuple(color)
    return SceneObject(kind, gaussians_on_mesh(mesh, color, count, seed), mesh, color, kind)


def _check_transform(to_world, where: str) -> np.ndarray:
    T = np.eye(4) if to_world is None else np.asarray(to_world, np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ObjectError(f"{where}: to_world must be a finite 4x4 matrix")
    return T


def load_mesh_object(
    path: str, to_world=None, name: str | None = None, color=(0.6, 0.6, 0.6), count: int | None = None
) -> SceneObject:
    """A user mesh (OBJ/GLB/PLY/STL, anything trimesh reads), with an optional 4x4 ``to_world``."""
    if not os.path.isfile(path):
        raise ObjectError(f"{path}: object mesh not found")
    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as e:  # noqa: BLE001
        raise ObjectError(f"{path}: trimesh cannot load this mesh ({e}); use OBJ, GLB, PLY or STL") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ObjectError(f"{path}: no triangles found in this file")
    mesh.apply_transform(_check_transform(to_world, path))
    return SceneObject(
        name or os.path.splitext(os.path.basename(path))[0], gaussians_on_mesh(mesh, color, count), mesh, color
    )


def load_gaussian_object(path: str, to_world=None, name: str | None = None) -> SceneObject:
    """A user 3DGS PLY (e.g. DreamGaussian output) with an optional similarity ``to_world``."""
    cloud = read_ply(path)
    try:
        cloud = transform_cloud(cloud, _check_transform(to_world, path))
    except ValueError as e:
        raise ObjectError(f"{path}: {e}") from None
    return SceneObject(name or os.path.splitext(os.path.basename(path))[0], cloud, None)
