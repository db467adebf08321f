"""Objects of a Mitsuba scene XML (``mi-msdi generate --scene room.xml``, ``mi-msdi plan --scene``).

Mitsuba reads the file (its own parser: includes, defaults, transforms, every mesh format it
knows), and each shape that is a triangle mesh becomes one object, in world space as the file
places it: its ``id`` names it (``<shape type="obj" id="sofa">``; a shape without one is
``object<N>``), its BSDF's ``reflectance`` (a constant colour) colours it. Left out: shapes that
are not triangle meshes (analytic spheres and cylinders, Gaussian shapes), and flat meshes at floor
height (a floor rectangle or a rug: highest point under 1 cm). Sensors, emitters and
integrators of the file are not read: the job frames and lights its own scene.

>>> # objects = load_xml_scene("scenes/room.xml")   # [SceneObject('sofa', ...), ...]
"""

from __future__ import annotations

import os

import numpy as np
import trimesh

from ..assets.objects import ObjectError, SceneObject, gaussians_on_mesh
from ..assets.scene_file import MAX_OBJECTS, load_scene

FLOOR_TOP = 0.01  # m: a flat mesh whose highest point is below this is the floor, not an object
DEFAULT_COLOUR = (0.6, 0.6, 0.6)


def _colour(shape) -> tuple[float, float, float]:
    """A shape's BSDF reflectance when it is one constant colour, else :data:`DEFAULT_COLOUR`."""
    from .._mitsuba import mi

    bsdf = shape.bsdf()
    if bsdf is None:
        return DEFAULT_COLOUR
    params = mi.traverse(bsdf)
    for key in ("reflectance.value", "base_color.value", "nested_bsdf.reflectance.value"):
        if key in params:
            rgb = np.array(params[key], dtype=float).ravel()
            if rgb.size in (1, 3) and np.isfinite(rgb).all():
                return tuple(float(v) for v in np.clip(np.broadcast_to(rgb, (3,)), 0.0, 1.0))
    return DEFAULT_COLOUR


def load_xml_scene(path: str, count: int | None = None) -> list[SceneObject]:
    """The mesh objects of Mitsuba scene XML ``path`` (module docstring), ``count`` Gaussians each
    (default: the mesh loader's). A file Mitsuba cannot read, or one without any mesh object, is
    one :class:`~mi_msdi.assets.objects.ObjectError` naming it."""
    if not os.path.isfile(path):
        raise ObjectError(f"{path}: scene file not found")
    from .._mitsuba import mi

    try:
        scene = mi.load_file(path)
    except Exception as e:  # noqa: BLE001 (Mitsuba raises RuntimeError/ValueError with its parser's message)
        first = next((ln.strip() for ln in str(e).splitlines() if ln.strip()), type(e).__name__)
        raise ObjectError(f"{path}: Mitsuba cannot load this scene ({first})") from None
    objects, names = [], set()
    for i, shape in enumerate(scene.shapes()):
        if not shape.is_mesh() or shape.face_count() == 0:
            continue
        v = np.array(shape.vertex_positions_buffer(), dtype=np.float64).reshape(-1, 3)
        f = np.array(shape.faces_buffer(), dtype=np.int64).reshape(-1, 3)
        if not np.isfinite(v).all():
            raise ObjectError(f"{path}: shape {shape.id()!r} has non-finite vertices")
        if v[:, 1].max() < FLOOR_TOP:
            continue  # the floor
        mesh = trimesh.Trimesh(v, f, process=False)
        name = shape.id() if shape.id() and not shape.id().startswith("_unnamed") else f"object{i}"
        if name in names:
            raise ObjectError(f"{path}: two shapes have the id {name!r}; give each its own id")
        names.add(name)
        colour = _colour(shape)
        objects.append(SceneObject(name, gaussians_on_mesh(mesh, colour, count), mesh, colour))
    if not objects:
        raise ObjectError(f"{path}: no mesh objects in this scene (shapes such as obj, ply or cube, above the floor)")
    if len(objects) > MAX_OBJECTS:
        raise ObjectError(f"{path}: {len(objects)} objects; a scene holds at most {MAX_OBJECTS}")
    return objects


def load_any_scene(path: str, count: int | None = None) -> list[SceneObject]:
    """A scene file's objects: Mitsuba XML by its ``.xml`` suffix (:func:`load_xml_scene`), else
    YAML or JSON (:func:`mi_msdi.assets.scene_file.load_scene`)."""
    if path.lower().endswith(".xml"):
        return load_xml_scene(path, count)
    return load_scene(path, count)
