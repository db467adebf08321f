"""Scenes of several objects from a YAML or JSON file (``mi-msdi generate --scene FILE``).

The file holds a list ``objects``; each entry is a procedural piece of furniture (``kind``) or a
user's file (``mesh``: OBJ/GLB/PLY/STL, or ``ply``: a 3DGS PLY), standing on the floor::

    objects:
      - {kind: chair, name: chair, position: [1.2, 2.0], yaw: 180}
      - {kind: table, name: table, position: [-1.2, 3.5], colour: [0.2, 0.3, 0.6]}
      - {mesh: scans/box.obj, name: box, position: [0, 5], yaw: 90, scale: 0.5}

``position`` is [x, z] on the floor in metres (default [0, 0]), ``yaw`` degrees about +Y (default
0), ``colour`` (or ``color``) linear RGB in [0, 1] (procedural objects and meshes), ``scale`` a
uniform factor (meshes and PLYs, default 1), ``name`` how instructions and plans refer to the
object (default: its kind, or the file's stem). Names must differ. Every problem is one
:class:`~mi_msdi.assets.objects.ObjectError` naming the file and the entry.
"""

from __future__ import annotations

import json
import math
import os

import numpy as np

from ..config import ConfigError, read_yaml
from .objects import FURNITURE, ObjectError, SceneObject, load_gaussian_object, load_mesh_object, procedural_object

MAX_OBJECTS = 64  # a room, not a city
KEYS = {"kind", "mesh", "ply", "name", "position", "yaw", "colour", "color", "scale"}


def _numbers(value, n: int, where: str, lo: float = -50.0, hi: float = 50.0) -> list[float]:
    if (
        not isinstance(value, (list, tuple))
        or len(value) != n
        or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
    ):
        raise ObjectError(f"{where}: expected a list of {n} numbers, got {value!r}")
    out = [float(v) for v in value]
    if not all(math.isfinite(v) and lo <= v <= hi for v in out):
        raise ObjectError(f"{where}: {value!r} is outside [{lo:g}, {hi:g}]")
    return out


def _number(value, where: str, lo: float, hi: float) -> float:
    if (
        not isinstance(value, (int, float))
        or isinstance(value, bool)
        or not math.isfinite(value)
        or not lo <= value <= hi
    ):
        raise ObjectError(f"{where}: expected a number in [{lo:g}, {hi:g}], got {value!r}")
    return float(value)


def read_scene(path: str) -> list[dict]:
    """The entries of a scene file (YAML, or JSON by its ``.json`` suffix), checked for shape only."""
    if path.lower().endswith(".json"):
        try:
            with open(path, encoding="utf-8") as f:
                data = json.load(f)
        except FileNotFoundError:
            raise ObjectError(f"{path}: scene file not found") from None
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ObjectError(f"{path}: not a readable JSON scene file ({e})") from None
    else:
        try:
            data = read_yaml(path)
        except ConfigError as e:
            raise ObjectError(str(e).replace("configuration file", "scene file")) from None
    if not isinstance(data, dict) or not isinstance(data.get("objects"), list):
        raise ObjectError(f"{path}: a scene file holds a list 'objects' (see `mi-msdi generate --help`, --scene)")
    entries = data["objects"]
    if not 1 <= len(entries) <= MAX_OBJECTS:
        raise ObjectError(f"{path}: 'objects' holds {len(entries)} entries; give 1 to {MAX_OBJECTS}")
    for i, e in enumerate(entries):
        where = f"{path}: objects[{i}]"
        if not isinstance(e, dict):
            raise ObjectError(f"{where}: expected a mapping such as {{kind: chair, position: [0, 2]}}, got {e!r}")
        unknown = sorted(set(e) - KEYS)
        if unknown:
            raise ObjectError(f"{where}: unknown key {unknown[0]!r}; keys are {', '.join(sorted(KEYS))}")
        sources = [k for k in ("kind", "mesh", "ply") if k in e]
        if len(sources) != 1:
            raise ObjectError(f"{where}: give exactly one of kind, mesh, ply (got {sources or 'none'})")
    return entries


def load_scene(path: str, count: int | None = None) -> list[SceneObject]:
    """The objects of scene file ``path``, placed on the floor (module docstring for the format);
    ``count`` Gaussians per procedural object or mesh (default: the loaders')."""
    objects: list[SceneObject] = []
    base = os.path.dirname(os.path.abspath(path))
    for i, e in enumerate(read_scene(path)):
        where = f"{path}: objects[{i}]"
        x, z = _numbers(e.get("position", [0.0, 0.0]), 2, f"{where}.position")
        yaw = math.radians(_number(e.get("yaw", 0.0), f"{where}.yaw", -3600.0, 3600.0))
        colour = e.get("colour", e.get("color"))
        if colour is not None:
            colour = tuple(_numbers(colour, 3, f"{where}.colour", 0.0, 1.0))
        if "kind" in e:
            kind = e["kind"]
            if kind not in FURNITURE:
                raise ObjectError(f"{where}.kind: unknown kind {kind!r}; kinds are {', '.join(sorted(FURNITURE))}")
            if "scale" in e:
                raise ObjectError(f"{where}.scale: procedural objects have their own size; scale meshes and PLYs")
            obj = procedural_object(kind, position=(x, 0.0, z), yaw=yaw, count=count, color=colour)
            default = kind
        else:
            file = e.get("mesh", e.get("ply"))
            if not isinstance(file, str) or not file:
                raise ObjectError(f"{where}: expected a file path, got {file!r}")
            file = file if os.path.isabs(file) else os.path.join(base, file)
            s = _number(e.get("scale", 1.0), f"{where}.scale", 1e-3, 1e3)
            c, sn = math.cos(yaw), math.sin(yaw)
            T = np.array([[s * c, 0, s * sn, x], [0, s, 0, 0], [-s * sn, 0, s * c, z], [0, 0, 0, 1]])
            default = os.path.splitext(os.path.basename(file))[0]

            def load(T):
                if "mesh" in e:
                    return load_mesh_object(
                        file, to_world=T, name=default, count=count, **({"color": colour} if colour is not None else {})
                    )
                if colour is not None:
                    raise ObjectError(f"{where}.colour: a 3DGS PLY keeps its own colours")
                return load_gaussian_object(file, to_world=T, name=default)

            obj = load(T)
            lo = float(obj.aabb[0][1])
            if abs(lo) > 1e-4:  # stood on the floor whatever the file's origin
                T[1, 3] -= lo
                obj = load(T)
        name = e.get("name", default)
        if not isinstance(name, str) or not name.strip() or len(name) > 64:
            raise ObjectError(f"{where}.name: expected a short name such as 'chair', got {name!r}")
        obj.name = name.strip()
        if any(o.name == obj.name for o in objects):
            raise ObjectError(f"{where}.name: two objects are named {obj.name!r}; give each its own name")
        objects.append(obj)
    return objects
