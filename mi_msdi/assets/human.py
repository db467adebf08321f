"""The embedded Gaussian human: Gaussians sampled on a body's rest surface, coloured by region.

What the demo shows when the user has no HumanGaussian output. Appearance by the dominant
skinning joint: skin (head, forearms, hands), shirt (torso, upper arms), trousers (legs), shoes
(feet). A HumanGaussian / 3DGS PLY in canonical SMPL-X pose binds the same way
(:func:`load_human`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .binding import Binding, bind, binding_from_extras
from ..body.models import BodyModel
from ..body.rotations import matrix_to_quaternion
from .gaussians import GaussianCloud, read_ply, rgb_to_sh_dc
from .ply import PLYError

# SMPL-X joint index -> region
_REGIONS = {
    "skin": [12, 15, 18, 19, 20, 21, 22, 23] + list(range(24, 55)),
    "shirt": [3, 6, 9, 13, 14, 16, 17],
    "trousers": [0, 1, 2, 4, 5],
    "shoes": [7, 8, 10, 11],
}


@dataclass
class Appearance:
    """Display-referred sRGB colours of the procedural human's regions."""

    skin: tuple[float, float, float] = (0.80, 0.60, 0.48)
    shirt: tuple[float, float, float] = (0.20, 0.38, 0.70)
    trousers: tuple[float, float, float] = (0.22, 0.22, 0.26)
    shoes: tuple[float, float, float] = (0.55, 0.30, 0.15)
    jitter: float = 0.03  # per-Gaussian colour noise


def region_colors(parts: np.ndarray, look: Appearance) -> np.ndarray:
    """(V,) dominant joint per vertex -> (V,3) colour."""
    col = np.tile(np.asarray(look.shirt), (len(parts), 1))
    for region, joints in _REGIONS.items():
        col[np.isin(parts, joints)] = getattr(look, region)
    return col


def sample_surface(verts: np.ndarray, faces: np.ndarray, count: int, rng: np.random.Generator):
    """Area-weighted uniform samples: (face (M,), bary (M,3))."""
    tri = verts[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    face = rng.choice(len(faces), size=count, p=area / area.sum())
    r1, r2 = rng.random(count), rng.random(count)
    s = np.sqrt(r1)
    bary = np.stack([1 - s, s * (1 - r2), s * r2], 1)
    return face, bary, area.sum()


def procedural_human(
    body: BodyModel,
    count: int = 30000,
    seed: int = 0,
    look: Appearance | None = None,
    opacity: float = 0.95,
    thickness: float = 0.004,
) -> tuple[GaussianCloud, Binding]:
    """A Gaussian human of ``count`` flat Gaussians on ``body``'s rest surface, already bound."""
    look = look or Appearance()
    rng = np.random.default_rng(seed)
    verts = body.rest_vertices().detach().double().numpy()
    faces = body.faces.numpy()
    face, bary, total_area = sample_surface(verts, faces, count, rng)
    tri = verts[faces[face]]
    pts = (tri * bary[:, :, None]).sum(1)
    e1 = tri[:, 1] - tri[:, 0]
    n = np.cross(e1, tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-20
    t = e1 / (np.linalg.norm(e1, axis=1, keepdims=True) + 1e-20)
    b = np.cross(n, t)
    # a random in-plane orientation per Gaussian, flat along the normal
    ang = rng.uniform(0, 2 * np.pi, count)[:, None]
    t2 = np.cos(ang) * t + np.sin(ang) * b
    b2 = np.cross(n, t2)
    R = np.stack([t2, b2, n], -1)
    radius = np.sqrt(total_area / count)  # spacing of the samples
    scales = np.stack(
        [radius * rng.uniform(0.6, 0.9, count), radius * rng.uniform(0.6, 0.9, count), np.full(count, thickness)], 1
    )
    parts = body.skin_parts()
    vcol = region_colors(parts, look)
    col = (vcol[faces[face]] * bary[:, :, None]).sum(1)
    col = np.clip(col + rng.normal(scale=look.jitter, size=col.shape), 0, 1)
    cloud = GaussianCloud(
        means=torch.tensor(pts + n * 0.5 * thickness, dtype=torch.float32),
        quats=matrix_to_quaternion(torch.tensor(R)).float(),
        scales=torch.tensor(scales, dtype=torch.float32),
        opacities=torch.full((count,), opacity),
        sh=torch.tensor(rgb_to_sh_dc(col), dtype=torch.float32)[:, None, :],
    )
    cloud, binding, _ = bind(cloud, body.rest_vertices(), body.faces, verbose=False)
    return cloud, binding


def load_human(path: str, body: BodyModel, max_distance: float = 0.1) -> tuple[GaussianCloud, Binding]:
    """A 3DGS PLY of a human in canonical pose (e.g. HumanGaussian output), bound to ``body``.
    A PLY that already carries a binding (written by mi_msdi) is used as stored."""
    cloud = read_ply(path)
    if "bind_face" in cloud.extras:
        try:
            return cloud, binding_from_extras(cloud.extras, body.rest_vertices(), body.faces)
        except ValueError as e:
            raise PLYError(f"{path}: {e}") from None
    cloud, binding, _ = bind(cloud, body.rest_vertices(), body.faces, max_distance=max_distance)
    return cloud, binding


@dataclass
class GaussianHuman:
    """A canonical Gaussian cloud bound to a body model: pose it with a motion X."""

    body: BodyModel
    cloud: GaussianCloud
    binding: Binding

    @classmethod
    def create(
        cls, gaussians: str = "procedural", body: BodyModel | None = None, count: int = 30000, seed: int = 0
    ) -> "GaussianHuman":
        """``gaussians`` is ``'procedural'`` or a 3DGS PLY path in canonical pose."""
        from ..body.models import MannequinBody

        body = body or MannequinBody()
        if gaussians in (None, "", "procedural"):
            cloud, binding = procedural_human(body, count=count, seed=seed)
        else:
            cloud, binding = load_human(gaussians, body)
        return cls(body, cloud, binding)

    def pose(self, X: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """X (B,135) -> means (B,N,3), quats wxyz (B,N,4), scales (B,N,3); differentiable in X."""
        from .binding import deform
        from ..body.motion import body_inputs, check_X

        check_X(X)
        out = self.body(*body_inputs(X))
        means, R, scales = deform(self.binding, out.vertices, out.faces)
        return means, matrix_to_quaternion(R), scales

    def posed_cloud(self, X_frame: torch.Tensor) -> GaussianCloud:
        """The cloud posed by one frame of X ((135,) or (1,135))."""
        means, quats, scales = self.pose(X_frame.reshape(1, -1))
        return GaussianCloud(means[0], quats[0], scales[0], self.cloud.opacities, self.cloud.sh)
