"""Bind a canonical-pose Gaussian cloud to a body mesh, and deform it with a posed mesh.

Per Gaussian the binding stores (``docs/conventions.md``): the nearest face, barycentric coordinates
of the nearest surface point, the displacement ``d`` along the interpolated vertex normal, a
small residual offset in the face frame (so that re-deforming at rest is exact even where the
offset is not parallel to the interpolated normal), and rotation / scale local to the face frame
(tangent t = edge v0->v1, normal n, bitangent b = n x t; columns [t, b, n]).

Deformation (all torch, differentiable w.r.t. the posed vertices and so w.r.t. X):
    mean  = sum_i bary_i v_i' + k (d n_interp' + F' r)
    R     = F' F_rest^T R_gauss            (stored as the local rotation F_rest^T R_gauss)
    scale = k s,   k = sqrt(area' / area_rest)   (the face-area ratio as a length ratio, on the
                                                  activated scale)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree

from ..body.lbs import vertex_normals
from ..body.rotations import matrix_to_quaternion, quaternion_to_matrix
from .gaussians import GaussianCloud
from ..errors import UserError

EXTRA_KEYS = ("bind_face", "bind_bary", "bind_disp", "bind_res", "bind_rot", "bind_scale")


def closest_point_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray):
    """Closest points of p (M,3) on triangles (a,b,c) (M,3 each) -> (points (M,3), bary (M,3)).

    Region-based (Voronoi) case analysis; degenerate triangles fall back to their vertices.
    """
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(1), (ac * ap).sum(1)
    bp = p - b
    d3, d4 = (ab * bp).sum(1), (ac * bp).sum(1)
    cp = p - c
    d5, d6 = (ab * cp).sum(1), (ac * cp).sum(1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    bary = np.zeros((len(p), 3))
    done = np.zeros(len(p), bool)

    def put(mask, w):
        nonlocal done
        m = mask & ~done
        bary[m] = w[m]
        done |= m

    eps = 1e-30
    one, zero = np.ones(len(p)), np.zeros(len(p))
    put((d1 <= 0) & (d2 <= 0), np.stack([one, zero, zero], 1))
    put((d3 >= 0) & (d4 <= d3), np.stack([zero, one, zero], 1))
    put((d6 >= 0) & (d5 <= d6), np.stack([zero, zero, one], 1))
    v = d1 / np.where(np.abs(d1 - d3) < eps, eps, d1 - d3)
    put((vc <= 0) & (d1 >= 0) & (d3 <= 0), np.stack([1 - v, v, zero], 1))
    w = d2 / np.where(np.abs(d2 - d6) < eps, eps, d2 - d6)
    put((vb <= 0) & (d2 >= 0) & (d6 <= 0), np.stack([1 - w, zero, w], 1))
    den = (d4 - d3) + (d5 - d6)
    w = (d4 - d3) / np.where(np.abs(den) < eps, eps, den)
    put((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), np.stack([zero, 1 - w, w], 1))
    denom = va + vb + vc
    denom = np.where(np.abs(denom) < eps, eps, denom)
    put(np.ones(len(p), bool), np.stack([va / denom, vb / denom, vc / denom], 1) @ np.eye(3))
    pts = bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:] * c
    return pts, bary


def nearest_faces(points: np.ndarray, verts: np.ndarray, faces: np.ndarray, k: int = 24):
    """Nearest face of each point: (face (N,), bary (N,3), closest (N,3), distance (N,)).

    Candidates are the k faces with the nearest centroids (a KD-tree), refined by exact
    point-triangle distance; adequate for points near a fine mesh (Gaussians on a body).
    """
    tri = verts[faces]  # (F,3,3)
    tree = cKDTree(tri.mean(1))
    k = min(k, len(faces))
    _, cand = tree.query(points, k=k)
    cand = cand.reshape(len(points), k)
    P = np.repeat(points, k, 0)
    c = cand.reshape(-1)
    pts, bary = closest_point_on_triangles(P, tri[c, 0], tri[c, 1], tri[c, 2])
    dist = np.linalg.norm(pts - P, axis=1).reshape(-1, k)
    best = dist.argmin(1)
    rows = np.arange(len(points)) * k + best
    return cand[np.arange(len(points)), best], bary[rows], pts[rows], dist[np.arange(len(points)), best]


def face_frames(verts: torch.Tensor, faces: torch.Tensor):
    """verts (B,V,3), faces (F,3) -> frames (B,F,3,3) with columns [t, b, n], areas (B,F)."""
    v0, v1, v2 = verts[:, faces[:, 0]], verts[:, faces[:, 1]], verts[:, faces[:, 2]]
    e1, e2 = v1 - v0, v2 - v0
    cr = torch.cross(e1, e2, dim=-1)
    area = 0.5 * cr.norm(dim=-1)
    n = torch.nn.functional.normalize(cr, dim=-1)
    t = torch.nn.functional.normalize(e1, dim=-1)
    b = torch.cross(n, t, dim=-1)
    return torch.stack([t, b, n], -1), area


@dataclass
class Binding:
    """Per-Gaussian binding to a mesh with V vertices and faces ``faces``."""

    face: torch.Tensor  # (N,) long
    bary: torch.Tensor  # (N,3)
    disp: torch.Tensor  # (N,) along the interpolated normal
    res: torch.Tensor  # (N,3) residual offset in the rest face frame
    rot: torch.Tensor  # (N,3,3) rotation local to the face frame
    scale: torch.Tensor  # (N,3) rest scales
    rest_area: torch.Tensor  # (N,) rest area of the bound face

    def to_extras(self) -> dict[str, np.ndarray]:
        return {
            "bind_face": self.face.numpy().astype(np.int32),
            "bind_bary": self.bary.numpy(),
            "bind_disp": self.disp.numpy(),
            "bind_res": self.res.numpy(),
            "bind_rot": matrix_to_quaternion(self.rot).numpy(),
            "bind_scale": self.scale.numpy(),
        }


@dataclass
class BindReport:
    kept: int
    culled: int
    max_distance: float  # of the kept Gaussians


MAX_DISTANCE = 0.1  # m: Gaussians farther than this from the body surface are culled


def bind(
    cloud: GaussianCloud,
    rest_verts: torch.Tensor,
    faces: torch.Tensor,
    max_distance: float = MAX_DISTANCE,
    verbose: bool = True,
) -> tuple[GaussianCloud, Binding, BindReport]:
    """Bind a canonical-pose cloud to the rest mesh (V,3). Gaussians farther than
    ``max_distance`` metres from the surface are culled and counted. Returns the kept cloud
    (with the binding in its ``extras``), the binding and a report."""
    verts = rest_verts.detach().double().cpu().numpy()
    fcs = faces.cpu().numpy()
    pts = cloud.means.detach().double().cpu().numpy()
    face, bary, closest, dist = nearest_faces(pts, verts, fcs)
    keep = dist <= max_distance
    report = BindReport(int(keep.sum()), int((~keep).sum()), float(dist[keep].max()) if keep.any() else 0.0)
    if verbose and report.culled:
        print(
            f"[mi_msdi] binding: culled {report.culled} of {len(pts)} Gaussians farther than "
            f"{max_distance} m from the body surface"
        )
    if report.kept == 0:
        raise UserError(
            f"binding: no Gaussian lies within {max_distance} m of the body surface; is the "
            f"cloud in the canonical SMPL-X pose and in metres?"
        )
    kept = cloud.subset(torch.from_numpy(np.flatnonzero(keep)))
    V = torch.from_numpy(verts)[None]
    Fc = torch.from_numpy(fcs)
    face_t = torch.from_numpy(face[keep])
    bary_t = torch.from_numpy(bary[keep])
    frames, area = face_frames(V, Fc)
    Fr = frames[0, face_t]  # (N,3,3)
    vn = vertex_normals(V, Fc)[0]
    n_interp = torch.nn.functional.normalize((vn[Fc[face_t]] * bary_t[..., None]).sum(1), dim=-1)
    off = torch.from_numpy(pts[keep] - closest[keep])
    disp = (off * n_interp).sum(-1)
    res_world = off - disp[:, None] * n_interp
    res = (Fr.transpose(1, 2) @ res_world[..., None])[..., 0]
    R = quaternion_to_matrix(kept.quats.double())
    binding = Binding(
        face=face_t,
        bary=bary_t.float(),
        disp=disp.float(),
        res=res.float(),
        rot=(Fr.transpose(1, 2) @ R).float(),
        scale=kept.scales.detach().float(),
        rest_area=area[0, face_t].float(),
    )
    kept.extras.update(binding.to_extras())
    return kept, binding, report


def binding_from_extras(extras: dict, rest_verts: torch.Tensor, faces: torch.Tensor) -> Binding:
    """Rebuild a :class:`Binding` stored in a PLY's extra properties (see ``bind``)."""
    missing = [k for k in EXTRA_KEYS if k not in extras]
    if missing:
        raise UserError(f"cloud has no stored binding (missing PLY properties {missing})")
    face = torch.from_numpy(np.asarray(extras["bind_face"]).astype(np.int64)).reshape(-1)
    if face.numel() and (face.min() < 0 or face.max() >= len(faces)):
        raise UserError(
            f"stored binding refers to face {int(face.max())}, but the body has {len(faces)} "
            f"faces: it was made for another body model"
        )
    _, area = face_frames(rest_verts.detach().float()[None], faces)
    f = lambda k: torch.from_numpy(np.asarray(extras[k], np.float32))  # noqa: E731
    return Binding(
        face=face,
        bary=f("bind_bary"),
        disp=f("bind_disp").reshape(-1),
        res=f("bind_res"),
        rot=quaternion_to_matrix(f("bind_rot")),
        scale=f("bind_scale"),
        rest_area=area[0, face],
    )


def deform(
    binding: Binding,
    verts: torch.Tensor,
    faces: torch.Tensor,
    normals: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Pose bound Gaussians with posed vertices (B,V,3).

    returns means (B,N,3), rotation matrices (B,N,3,3), scales (B,N,3)
    """
    frames, area = face_frames(verts, faces)
    Fp = frames[:, binding.face]  # (B,N,3,3)
    tri = faces[binding.face]  # (N,3)
    bary = binding.bary.to(verts.dtype)
    base = (verts[:, tri] * bary[None, :, :, None]).sum(2)
    vn = vertex_normals(verts, faces) if normals is None else normals
    n_interp = torch.nn.functional.normalize((vn[:, tri] * bary[None, :, :, None]).sum(2), dim=-1)
    k = torch.sqrt(area[:, binding.face] / binding.rest_area.to(verts.dtype).clamp_min(1e-20))  # (B,N)
    offset = (
        binding.disp.to(verts.dtype)[None, :, None] * n_interp
        + (Fp @ binding.res.to(verts.dtype)[None, :, :, None])[..., 0]
    )
    means = base + k[..., None] * offset
    R = Fp @ binding.rot.to(verts.dtype)[None]
    scales = binding.scale.to(verts.dtype)[None] * k[..., None]
    return means, R, scales


def posed_cloud(cloud: GaussianCloud, binding: Binding, verts: torch.Tensor, faces: torch.Tensor) -> GaussianCloud:
    """The cloud posed by one mesh (V,3) (colours and opacities unchanged)."""
    means, R, scales = deform(binding, verts[None], faces)
    return GaussianCloud(means[0], matrix_to_quaternion(R[0]), scales[0], cloud.opacities, cloud.sh, dict(cloud.extras))
