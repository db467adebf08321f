"""3D Gaussian clouds and the graphdeco-inria 3DGS PLY layout.

Conventions (``docs/conventions.md``): ``means (N,3)``, ``quats (N,4)`` wxyz normalised, ``scales
(N,3)`` activated (metres), ``opacities (N,)`` in (0,1), ``sh (N,K,3)`` with K = (deg+1)², degree
0..3. A PLY stores pre-activation values (opacity logit, log-scales, unnormalised quaternions);
the cloud keeps the raw values it was read from, so an unmodified cloud writes back bit-exactly.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from .ply import PLYError, read_vertices, write_vertices
from ..errors import UserError

SH_C0 = 0.28209479177387814
MAX_SH_DEGREE = 3
LOG_SCALE_RANGE = (float(np.log(1e-8)), float(np.log(1e3)))  # accepted PLY log-scales (metres 1e-8..1e3)


def sh_degree_from_k(k: int, where: str = "sh") -> int:
    deg = int(round(k**0.5)) - 1
    if (deg + 1) ** 2 != k:
        raise UserError(f"{where}: {k} SH coefficients per channel is not (deg+1)^2")
    if deg > MAX_SH_DEGREE:
        raise UserError(f"{where}: SH degree {deg} is above the supported maximum {MAX_SH_DEGREE}")
    return deg


def rgb_to_sh_dc(rgb):
    """Display-referred RGB in [0,1] -> DC SH coefficient (inverse of ``0.5 + C0 * f_dc``)."""
    return (rgb - 0.5) / SH_C0


@dataclass
class GaussianCloud:
    """A set of 3D Gaussians in the project's convention (torch tensors, float32).

    ``extras`` holds further per-Gaussian arrays (e.g. a body binding) that travel with the
    cloud through :meth:`subset`, :func:`write_ply` and :func:`read_ply` as extra PLY
    properties named ``<key>_<i>``.
    """

    means: torch.Tensor  # (N,3)
    quats: torch.Tensor  # (N,4) wxyz, unit
    scales: torch.Tensor  # (N,3) > 0
    opacities: torch.Tensor  # (N,) in (0,1)
    sh: torch.Tensor  # (N,K,3)
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    _raw: dict | None = field(default=None, repr=False, compare=False)

    def __post_init__(self):
        n = self.means.shape[0]
        shapes = {"means": (n, 3), "quats": (n, 4), "scales": (n, 3), "opacities": (n,)}
        for name, shape in shapes.items():
            if tuple(getattr(self, name).shape) != shape:
                raise ValueError(
                    f"GaussianCloud.{name} must have shape {shape}, got {tuple(getattr(self, name).shape)}"
                )
        if self.sh.ndim != 3 or self.sh.shape[0] != n or self.sh.shape[2] != 3:
            raise ValueError(f"GaussianCloud.sh must have shape ({n},K,3), got {tuple(self.sh.shape)}")
        sh_degree_from_k(self.sh.shape[1], "GaussianCloud.sh")

    def __len__(self) -> int:
        return self.means.shape[0]

    @property
    def degree(self) -> int:
        return sh_degree_from_k(self.sh.shape[1])

    @property
    def colors(self) -> torch.Tensor:
        """DC colour (N,3), display-referred, clamped at 0 like the renderer."""
        return torch.clamp(0.5 + SH_C0 * self.sh[:, 0], min=0.0)

    def subset(self, index) -> "GaussianCloud":
        """A new cloud holding the Gaussians selected by a boolean mask or index array."""
        idx = torch.as_tensor(index)
        idx_np = idx.cpu().numpy()
        return GaussianCloud(
            self.means[idx],
            self.quats[idx],
            self.scales[idx],
            self.opacities[idx],
            self.sh[idx],
            {k: v[idx_np] for k, v in self.extras.items()},
        )

    def with_degree(self, degree: int) -> "GaussianCloud":
        """Truncate or zero-pad the SH coefficients to ``degree``."""
        k = (degree + 1) ** 2
        sh_degree_from_k(k, "degree")
        sh = self.sh[:, :k]
        if sh.shape[1] < k:
            sh = torch.cat([sh, sh.new_zeros(len(self), k - sh.shape[1], 3)], 1)
        return replace(self, sh=sh, _raw=None)

    def detach(self) -> "GaussianCloud":
        return replace(self, **{f: getattr(self, f).detach() for f in ("means", "quats", "scales", "opacities", "sh")})


def transform_cloud(cloud: GaussianCloud, matrix) -> GaussianCloud:
    """Apply a 4x4 similarity transform (rotation, uniform scale, translation) to a cloud.
    SH coefficients of degree > 0 are not rotated (view-dependent colour keeps its old frame)."""
    from ..body.rotations import matrix_to_quaternion, quaternion_multiply

    M = np.asarray(matrix, np.float64).reshape(4, 4)
    A = M[:3, :3]
    s = np.cbrt(np.linalg.det(A))
    if not np.all(np.isfinite(M)) or s <= 0 or not np.allclose((A / s) @ (A / s).T, np.eye(3), atol=1e-4):
        raise UserError("to_world for Gaussians must be a rotation, uniform scale and translation")
    q = matrix_to_quaternion(torch.tensor(A / s)).float().expand(len(cloud), 4)
    return GaussianCloud(
        cloud.means @ torch.tensor(A.T, dtype=torch.float32) + torch.tensor(M[:3, 3], dtype=torch.float32),
        quaternion_multiply(q, cloud.quats),
        cloud.scales * float(s),
        cloud.opacities,
        cloud.sh,
        dict(cloud.extras),
    )


# ---------------------------------------------------------------------------------------------
# PLY
# ---------------------------------------------------------------------------------------------

_REQUIRED = [
    "x",
    "y",
    "z",
    "f_dc_0",
    "f_dc_1",
    "f_dc_2",
    "opacity",
    "scale_0",
    "scale_1",
    "scale_2",
    "rot_0",
    "rot_1",
    "rot_2",
    "rot_3",
]


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return (1.0 / (1.0 + np.exp(-x.astype(np.float64)))).astype(np.float32)


def _normalise(q: np.ndarray) -> np.ndarray:
    q64 = q.astype(np.float64)
    return (q64 / np.linalg.norm(q64, axis=1, keepdims=True)).astype(np.float32)


def read_ply(path: str | os.PathLike) -> GaussianCloud:
    """Read a 3DGS PLY (graphdeco-inria layout; normals optional, as gsplat writes none).

    Raises :class:`PLYError` naming the file and property for a missing/corrupt/truncated
    file, a wrong property layout, an SH degree above 3, NaN/inf values or zero quaternions.
    """
    path = os.fspath(path)
    v = read_vertices(path)
    names = list(v.dtype.names)
    missing = [p for p in _REQUIRED if p not in names]
    if missing:
        raise PLYError(
            f"{path}: not a 3DGS PLY: missing vertex properties {missing} "
            f"(expected x y z [nx ny nz] f_dc_0..2 f_rest_* opacity scale_0..2 rot_0..3)"
        )
    rest = sorted((n for n in names if n.startswith("f_rest_")), key=lambda n: int(n[7:]))
    if [int(n[7:]) for n in rest] != list(range(len(rest))):
        raise PLYError(f"{path}: f_rest_* properties are not numbered 0..{len(rest) - 1}")
    if len(rest) % 3:
        raise PLYError(f"{path}: {len(rest)} f_rest_* properties is not a multiple of 3")
    k = len(rest) // 3 + 1
    try:
        sh_degree_from_k(k, f"{path}")
    except ValueError as e:
        raise PLYError(str(e)) from None

    core = _REQUIRED + [n for n in ("nx", "ny", "nz") if n in names] + rest
    for n in core:
        col = v[n]
        if not np.all(np.isfinite(col)):
            bad = int(np.flatnonzero(~np.isfinite(col))[0])
            raise PLYError(f"{path}: property {n!r} holds NaN/inf (first at vertex {bad})")

    f32 = lambda cols: np.stack([v[c].astype(np.float32) for c in cols], 1)  # noqa: E731
    means = f32(["x", "y", "z"])
    dc = f32(["f_dc_0", "f_dc_1", "f_dc_2"])
    raw_rest = f32(rest) if rest else np.zeros((len(v), 0), np.float32)
    # f_rest is channel-major: index c*(K-1) + (k-1)
    sh = np.concatenate([dc[:, None, :], raw_rest.reshape(len(v), 3, k - 1).transpose(0, 2, 1)], 1)
    logit = v["opacity"].astype(np.float32)
    log_scale = f32(["scale_0", "scale_1", "scale_2"])
    rot = f32(["rot_0", "rot_1", "rot_2", "rot_3"])
    # activations must stay finite and meaningful: scales 1e-8..1e3 m, opacity logits within +-80
    for name, arr, lo, hi in (
        ("scale_*", log_scale, LOG_SCALE_RANGE[0], LOG_SCALE_RANGE[1]),
        ("opacity", logit, -80.0, 80.0),
    ):
        bad = np.argwhere((arr < lo) | (arr > hi))
        if len(bad):
            raise PLYError(
                f"{path}: property {name} = {float(arr[tuple(bad[0])]):g} at vertex {int(bad[0][0])} is "
                f"outside [{lo:g}, {hi:g}] (3DGS stores log-scales and opacity logits; activated values "
                "would overflow or vanish)"
            )
    norms = np.linalg.norm(rot, axis=1)
    if np.any(norms == 0):
        raise PLYError(f"{path}: rot_0..3 is a zero quaternion at vertex {int(np.flatnonzero(norms == 0)[0])}")

    extras = _read_extras(v, set(core))
    cloud = GaussianCloud(
        means=torch.from_numpy(means),
        quats=torch.from_numpy(_normalise(rot)),
        scales=torch.from_numpy(np.exp(log_scale.astype(np.float64)).astype(np.float32)),
        opacities=torch.from_numpy(_sigmoid(logit)),
        sh=torch.from_numpy(np.ascontiguousarray(sh)),
        extras=extras,
    )
    cloud._raw = {
        "logit": logit,
        "log_scale": log_scale,
        "rot": rot,
        "normals": f32(["nx", "ny", "nz"]) if "nx" in names else None,
    }
    return cloud


def _read_extras(v: np.ndarray, used: set[str]) -> dict[str, np.ndarray]:
    groups: dict[str, list[tuple[int, str]]] = {}
    for n in v.dtype.names:
        if n in used:
            continue
        stem, _, idx = n.rpartition("_")
        if stem and idx.isdigit():
            groups.setdefault(stem, []).append((int(idx), n))
        else:
            groups.setdefault(n, []).append((-1, n))
    out = {}
    for stem, cols in groups.items():
        cols.sort()
        if cols[0][0] == -1:
            out[stem] = np.asarray(v[cols[0][1]])
        else:
            out[stem] = np.stack([v[c] for _, c in cols], 1)
    return out


def _raw_if_unchanged(cloud: GaussianCloud):
    """The raw values a cloud was read from, if its activated values still match them."""
    raw = cloud._raw
    if raw is None:
        return None
    op = cloud.opacities.detach().cpu().numpy()
    sc = cloud.scales.detach().cpu().numpy()
    qt = cloud.quats.detach().cpu().numpy()
    if (
        raw["logit"].shape == op.shape
        and np.array_equal(_sigmoid(raw["logit"]), op)
        and np.array_equal(np.exp(raw["log_scale"].astype(np.float64)).astype(np.float32), sc)
        and np.array_equal(_normalise(raw["rot"]), qt)
    ):
        return raw
    return None


def write_ply(cloud: GaussianCloud, path: str | os.PathLike) -> None:
    """Write a cloud as a graphdeco 3DGS PLY (always with normals), atomically.

    Extras are written as further float/int properties ``<key>_<i>`` after ``opacity`` and before
    ``scale_*``/``rot_*``: Mitsuba's ``ellipsoids`` PLY loader requires those seven last (graphdeco
    readers look properties up by name).
    """
    n, k = len(cloud), cloud.sh.shape[1]
    raw = _raw_if_unchanged(cloud)
    means = cloud.means.detach().cpu().numpy().astype(np.float32)
    sh = cloud.sh.detach().cpu().numpy().astype(np.float32)
    if raw is not None:
        logit, log_scale, rot = raw["logit"], raw["log_scale"], raw["rot"]
        normals = raw["normals"] if raw["normals"] is not None else np.zeros((n, 3), np.float32)
    else:
        op = cloud.opacities.detach().cpu().numpy().astype(np.float64)
        op = np.clip(op, 1e-7, 1 - 1e-7)
        logit = np.log(op / (1 - op)).astype(np.float32)
        log_scale = np.log(cloud.scales.detach().cpu().numpy().astype(np.float64)).astype(np.float32)
        rot = cloud.quats.detach().cpu().numpy().astype(np.float32)
        normals = np.zeros((n, 3), np.float32)
    fields = [(c, "<f4") for c in ("x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2")]
    fields += [(f"f_rest_{i}", "<f4") for i in range(3 * (k - 1))]
    fields += [("opacity", "<f4")]
    extra_cols = []
    for key, arr in cloud.extras.items():
        arr = np.asarray(arr)
        if arr.shape[0] != n:
            raise ValueError(f"extras[{key!r}] has {arr.shape[0]} rows for {n} Gaussians")
        dt = "<i4" if np.issubdtype(arr.dtype, np.integer) else "<f4"
        cols = arr.reshape(n, -1)
        names = [key] if arr.ndim == 1 else [f"{key}_{i}" for i in range(cols.shape[1])]
        fields += [(nm, dt) for nm in names]
        extra_cols += list(zip(names, cols.T))
    fields += [(f"scale_{i}", "<f4") for i in range(3)] + [(f"rot_{i}", "<f4") for i in range(4)]
    out = np.empty(n, dtype=fields)
    for i, c in enumerate("xyz"):
        out[c] = means[:, i]
        out["n" + c] = normals[:, i]
    for c in range(3):
        out[f"f_dc_{c}"] = sh[:, 0, c]
        for j in range(k - 1):
            out[f"f_rest_{c * (k - 1) + j}"] = sh[:, j + 1, c]
    out["opacity"] = logit
    for i in range(3):
        out[f"scale_{i}"] = log_scale[:, i]
    for i in range(4):
        out[f"rot_{i}"] = rot[:, i]
    for name, col in extra_cols:
        out[name] = col
    write_vertices(path, out, comments=("written by mi_msdi (3DGS graphdeco layout)",))


__all__ = ["GaussianCloud", "read_ply", "write_ply", "PLYError", "SH_C0", "rgb_to_sh_dc"]
