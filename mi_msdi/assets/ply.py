"""Minimal, strict binary PLY reader/writer for point elements (numpy only).

Only what 3D Gaussian files need: one ``vertex`` element (other elements are skipped when they
follow it and have fixed-size properties), scalar properties, ``binary_little_endian`` or
``binary_big_endian`` bodies, and ``ascii`` bodies. Every problem raises :class:`PLYError`
with the file name and what is expected.
"""

from __future__ import annotations

import os

import numpy as np

from ..io import atomic_write_bytes

_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_NAMES = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int", "u4": "uint",
          "f4": "float", "f8": "double"}


class PLYError(ValueError):
    """A PLY file is missing, malformed or does not have the expected layout."""


def read_vertices(path: str | os.PathLike) -> np.ndarray:
    """Read the ``vertex`` element of a PLY file as a structured numpy array (fields in file order)."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise PLYError(f"{path}: no such file")
    with open(path, "rb") as f:
        blob = f.read()
    if not blob.startswith(b"ply"):
        raise PLYError(f"{path}: not a PLY file (missing 'ply' magic); expected a 3DGS .ply")
    end = blob.find(b"end_header")
    if end < 0:
        raise PLYError(f"{path}: PLY header has no 'end_header' line (truncated or corrupt file)")
    nl = blob.find(b"\n", end)
    header = blob[:end].decode("ascii", errors="replace").splitlines()
    body = blob[nl + 1:] if nl >= 0 else b""

    fmt = None
    elements: list[tuple[str, int, list[tuple[str, str]]]] = []
    for line in header[1:]:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format":
            fmt = words[1] if len(words) > 1 else None
        elif words[0] == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise PLYError(f"{path}: malformed header line {line!r}")
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property":
            if not elements:
                raise PLYError(f"{path}: property before any element: {line!r}")
            if words[1] == "list":
                elements[-1][2].append(("list", " ".join(words[2:])))
                continue
            if len(words) != 3 or words[1] not in _TYPES:
                raise PLYError(f"{path}: unsupported property line {line!r}")
            elements[-1][2].append((words[2], _TYPES[words[1]]))
        else:
            raise PLYError(f"{path}: unknown header keyword {words[0]!r}")
    if fmt not in ("binary_little_endian", "binary_big_endian", "ascii"):
        raise PLYError(f"{path}: unsupported PLY format {fmt!r}; expected binary_little_endian")
    if not elements or elements[0][0] != "vertex":
        raise PLYError(f"{path}: the first element must be 'vertex' (a Gaussian per vertex)")
    name, count, props = elements[0]
    if any(p[0] == "list" for p in props):
        raise PLYError(f"{path}: list properties in the vertex element are not supported")
    names = [p[0] for p in props]
    if len(set(names)) != len(names):
        raise PLYError(f"{path}: duplicate vertex property names")

    if fmt == "ascii":
        try:
            rows = body.decode("ascii").split()
            vals = np.asarray(rows[: count * len(props)], dtype=np.float64)
        except (UnicodeDecodeError, ValueError) as e:
            raise PLYError(f"{path}: malformed ASCII body ({e})") from None
        if vals.size != count * len(props):
            raise PLYError(f"{path}: truncated: expected {count} vertices with {len(props)} properties")
        if len(elements) == 1 and len(rows) != count * len(props):
            raise PLYError(f"{path}: the body holds {len(rows)} values but the header declares {count} vertices x "
                           f"{len(props)} properties; fix the 'element vertex' count")
        vals = vals.reshape(count, len(props))
        out = np.empty(count, dtype=[(n, t) for n, t in props])
        for i, n in enumerate(names):
            out[n] = vals[:, i]
        return out

    order = "<" if fmt == "binary_little_endian" else ">"
    dtype = np.dtype([(n, order + t) for n, t in props])
    need = count * dtype.itemsize
    if len(body) < need:
        raise PLYError(f"{path}: truncated: header declares {count} vertices ({need} bytes) "
                       f"but the body holds {len(body)} bytes")
    sizes = [n * np.dtype([(p, order + t) for p, t in ps]).itemsize for _, n, ps in elements
             if all(p[0] != "list" for p in ps)]
    if len(sizes) == len(elements) and len(body) != sum(sizes):  # fixed-size elements: exact length known
        raise PLYError(f"{path}: the body holds {len(body)} bytes but the header declares {sum(sizes)} "
                       f"({count} vertices of {dtype.itemsize} bytes"
                       + (" plus further elements" if len(elements) > 1 else "") + "); fix the 'element vertex' count")
    data = np.frombuffer(body, dtype=dtype, count=count)
    return data.astype(dtype.newbyteorder("<"), copy=True)


def write_vertices(path: str | os.PathLike, data: np.ndarray, comments: tuple[str, ...] = ()) -> None:
    """Write a structured array as the ``vertex`` element of a binary little-endian PLY,
    atomically (a temporary file in the same folder, then ``os.replace``)."""
    path = os.fspath(path)
    lines = ["ply", "format binary_little_endian 1.0"]
    lines += [f"comment {c}" for c in comments]
    lines.append(f"element vertex {len(data)}")
    fields = []
    for n in data.dtype.names:
        base = data.dtype[n].base
        key = base.str.lstrip("<>|=")
        if key not in _NAMES:
            raise PLYError(f"{path}: cannot write property {n!r} of dtype {base}")
        lines.append(f"property {_NAMES[key]} {n}")
        fields.append((n, "<" + key))
    lines.append("end_header")
    header = ("\n".join(lines) + "\n").encode("ascii")
    body = np.asarray(data, dtype=np.dtype(fields)).tobytes()
    atomic_write_bytes(path, header + body)
