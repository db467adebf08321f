"""Scene assembly: a Gaussian human, objects, floor and lights as one :class:`GaussianRenderer`.

Object meshes go to Mitsuba as PLY files (written into ``asset_dir``) so that the same files can
be referenced from a scene XML that re-renders the result.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import trimesh


from .._mitsuba import mi
from ..assets.gaussians import GaussianCloud
from ..assets.objects import SceneObject
from .bridge import GaussianRenderer
from .cameras import PREVIEW_SPP, Camera, framing_cameras


@dataclass
class StudioOptions:
    """Floor and lights of the default studio."""

    floor: bool = True
    floor_size: float = 400.0  # m: reaches past the top edge of every default view (no horizon in frame)
    floor_albedo: tuple[float, float, float] = (0.55, 0.55, 0.55)
    sun_direction: tuple[float, float, float] = (-0.4, -1.0, -0.5)
    sun_irradiance: float = 2.5
    sky_radiance: tuple[float, float, float] = (0.35, 0.40, 0.50)
    objects_as: Literal["mesh", "gaussians"] = "mesh"  # "mesh" (shaded by BSDF) or "gaussians" (radiance field)


def write_mesh_ply(mesh: trimesh.Trimesh, path: str) -> str:
    """Write a mesh as binary PLY without vertex normals (flat shading), atomically."""
    from ..io import atomic_write_bytes

    plain = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    atomic_write_bytes(
        path, trimesh.exchange.ply.export_ply(plain, encoding="binary", include_attributes=False, vertex_normal=False)
    )
    return path


def studio_shapes(objects: list[SceneObject], asset_dir: str, opts: StudioOptions | None = None) -> dict:
    """Mitsuba dicts for object meshes, the floor and the lights."""
    opts = opts or StudioOptions()
    shapes: dict = {}
    os.makedirs(asset_dir, exist_ok=True)
    for obj in objects:
        if obj.mesh is not None and opts.objects_as == "mesh":
            path = write_mesh_ply(obj.mesh, os.path.join(asset_dir, f"{obj.name}.ply"))
            shapes[obj.name] = {
                "type": "ply",
                "filename": path,
                "face_normals": True,
                "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": list(obj.color)}},
            }
    if opts.floor:
        shapes["floor"] = {
            "type": "rectangle",
            "to_world": mi.ScalarTransform4f().rotate([1, 0, 0], -90).scale(opts.floor_size / 2),
            "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": list(opts.floor_albedo)}},
        }
    shapes["sun"] = {
        "type": "directional",
        "direction": list(opts.sun_direction),
        "irradiance": {"type": "rgb", "value": opts.sun_irradiance},
    }
    shapes["sky"] = {"type": "constant", "radiance": {"type": "rgb", "value": list(opts.sky_radiance)}}
    return shapes


@dataclass
class SceneSpec:
    """What a renderer for a human + objects needs."""

    human: GaussianCloud
    objects: list[SceneObject] = field(default_factory=list)
    cameras: list[Camera] | None = None
    width: int = 256
    height: int = 144
    spp: int = PREVIEW_SPP
    studio: StudioOptions = field(default_factory=StudioOptions)


def build_renderer(
    spec: SceneSpec, asset_dir: str, frame_points: np.ndarray | None = None, aovs: bool = True
) -> GaussianRenderer:
    """A renderer with cloud ``human`` (and ``<object>`` clouds when objects are Gaussians)."""
    clouds = {"human": spec.human}
    if spec.studio.objects_as == "gaussians" or any(o.mesh is None for o in spec.objects):
        for o in spec.objects:
            if o.mesh is None or spec.studio.objects_as == "gaussians":
                clouds[o.name] = o.gaussians
    cams = spec.cameras
    if cams is None:
        pts = [spec.human.means.detach().numpy()] + [np.stack(o.aabb) for o in spec.objects]
        if frame_points is not None:
            pts.append(np.asarray(frame_points))
        cams = framing_cameras(np.concatenate(pts), spec.human.means.detach().numpy(), spec.width, spec.height)
    return GaussianRenderer(
        clouds, cams, shapes=studio_shapes(spec.objects, asset_dir, spec.studio), spp=spec.spp, aovs=aovs
    )
