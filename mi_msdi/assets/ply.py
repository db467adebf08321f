"""PLY vertex elements in and out, on ``plyfile`` (as gsplat and nerfstudio read 3DGS files).

Only what 3D Gaussian files need is accepted: the first element is ``vertex`` with scalar
properties; further elements may follow; ``binary_little_endian``, ``binary_big_endian`` and
``ascii`` bodies. Every problem raises :class:`PLYError` with the file name and what is
expected (``plyfile``'s own parse errors are translated), and a body whose length disagrees with
the header is refused rather than read short.
"""

from __future__ import annotations

import io
import os

import numpy as np
from plyfile import PlyData, PlyElement, PlyElementParseError, PlyHeaderParseError, PlyListProperty

from ..io import atomic_write_bytes
from ..errors import UserError


class PLYError(UserError):
    """A PLY file is missing, malformed or does not have the expected layout."""


def _header_end(path: str, blob: bytes) -> int:
    """Offset of the body (after the ``end_header`` line); clear errors before plyfile parses."""
    if not blob.startswith(b"ply"):
        raise PLYError(f"{path}: not a PLY file (missing 'ply' magic); expected a 3DGS .ply")
    end = blob.find(b"end_header")
    if end < 0:
        raise PLYError(f"{path}: PLY header has no 'end_header' line (truncated or corrupt file)")
    nl = blob.find(b"\n", end)
    return nl + 1 if nl >= 0 else len(blob)


_SIZES = {
    **dict.fromkeys(("char", "int8", "i1", "uchar", "uint8", "u1", "b1"), 1),
    **dict.fromkeys(("short", "int16", "i2", "ushort", "uint16", "u2"), 2),
    **dict.fromkeys(("int", "int32", "i4", "uint", "uint32", "u4", "float", "float32", "f4"), 4),
    **dict.fromkeys(("double", "float64", "f8"), 8),
}  # bytes per value of plyfile's type names


def _check_header(path: str, blob: bytes, start: int) -> None:
    """The header is ASCII text and its element counts fit the body, checked before plyfile
    allocates arrays for them (a header claiming 4e9 vertices must not ask for 250 GB)."""
    try:
        lines = blob[:start].decode("ascii").splitlines()
    except UnicodeDecodeError:
        raise PLYError(
            f"{path}: the PLY header holds non-ASCII bytes (PLY headers are ASCII text); re-export the file"
        ) from None
    fmt, elements = None, []
    for ln in lines:
        words = ln.split()
        if words[:1] == ["format"] and len(words) >= 2:
            fmt = words[1]
        elif words[:1] == ["element"] and len(words) == 3:
            try:
                elements.append([words[1], int(words[2]), 0, False])
            except ValueError:
                raise PLYError(f"{path}: malformed PLY header (element count {words[2]!r})") from None
        elif words[:1] == ["property"] and elements:
            if len(words) >= 2 and words[1] == "list":
                elements[-1][3] = True
            elif len(words) == 3:
                elements[-1][2] += _SIZES.get(words[1], 0)
    body = len(blob) - start
    for name, count, _, _ in elements:
        if count < 0:
            raise PLYError(f"{path}: element {name!r} declares {count} entries")
    if fmt in ("binary_little_endian", "binary_big_endian"):
        need = sum(c * s for _, c, s, has_list in elements if not has_list)
        least = sum(c for _, c, _, has_list in elements if has_list)  # a list holds at least its length byte
        if need + least > body:
            v = next((c for n, c, _, _ in elements if n == "vertex"), 0)
            raise PLYError(
                f"{path}: the body holds {body} bytes but the header declares at least {need + least} "
                f"({v} vertices); the file is truncated or its 'element vertex' count is wrong"
            )
    elif fmt == "ascii":
        least = sum(c * 2 for _, c, _, _ in elements)  # an entry holds at least a value and a separator
        if least > body:
            raise PLYError(
                f"{path}: the ASCII body holds {body} bytes, too few for the header's element counts; "
                "the file is truncated or its 'element vertex' count is wrong"
            )


def _parse(path: str, blob: bytes) -> PlyData:
    _check_header(path, blob, _header_end(path, blob))
    try:
        return PlyData.read(io.BytesIO(blob))
    except PlyHeaderParseError as e:
        what = str(e)
        if "format" in what:
            raise PLYError(f"{path}: unsupported PLY format ({what}); expected binary_little_endian") from None
        raise PLYError(f"{path}: malformed PLY header ({what})") from None
    except PlyElementParseError as e:
        raise PLYError(
            f"{path}: truncated or malformed body ({e}); the header's 'element vertex' count and "
            "properties must match the data"
        ) from None
    except UnicodeDecodeError:
        raise PLYError(
            f"{path}: the ASCII PLY body holds bytes that are not text; re-export the file "
            "(binary_little_endian is the 3DGS format)"
        ) from None
    except (ValueError, IndexError) as e:
        raise PLYError(f"{path}: malformed PLY body ({str(e).splitlines()[0][:200]})") from None


def read_vertices(path: str | os.PathLike) -> np.ndarray:
    """Read the ``vertex`` element of a PLY file as a little-endian structured numpy array
    (fields in file order)."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise PLYError(f"{path}: no such file")
    with open(path, "rb") as f:
        blob = f.read()
    body = len(blob) - _header_end(path, blob)
    ply = _parse(path, blob)
    if not ply.elements or ply.elements[0].name != "vertex":
        raise PLYError(f"{path}: the first element must be 'vertex' (a Gaussian per vertex)")
    vertex = ply.elements[0]
    if any(isinstance(p, PlyListProperty) for p in vertex.properties):
        raise PLYError(f"{path}: list properties in the vertex element are not supported")
    if not ply.text:
        fixed = not any(isinstance(p, PlyListProperty) for el in ply.elements for p in el.properties)
        need = sum(el.count * el.data.dtype.itemsize for el in ply.elements)
        if fixed and body != need:  # plyfile reads what the header asks for and ignores the rest
            raise PLYError(
                f"{path}: the body holds {body} bytes but the header declares {need} "
                f"({vertex.count} vertices of {vertex.data.dtype.itemsize} bytes"
                + (" plus further elements" if len(ply.elements) > 1 else "")
                + "); fix the 'element vertex' count"
            )
    data = vertex.data
    names = data.dtype.names
    if len(set(names)) != len(names):
        raise PLYError(f"{path}: duplicate vertex property names")
    return np.ascontiguousarray(data.astype(data.dtype.newbyteorder("<")))


def write_vertices(path: str | os.PathLike, data: np.ndarray, comments: tuple[str, ...] = ()) -> None:
    """Write a structured array as the ``vertex`` element of a binary little-endian PLY,
    atomically (a temporary file in the same folder, then ``os.replace``)."""
    path = os.fspath(path)
    little = data.dtype.newbyteorder("<")
    try:
        element = PlyElement.describe(np.asarray(data, dtype=little), "vertex")
    except ValueError as e:
        raise PLYError(f"{path}: cannot write the vertex properties ({e})") from None
    buf = io.BytesIO()
    PlyData([element], text=False, byte_order="<", comments=list(comments)).write(buf)
    atomic_write_bytes(path, buf.getvalue())
