"""A top-down picture of a plan (numpy raster, no plotting library): objects, their inflated
footprints, the refined path coloured by time, the start and the contacts. +X right, +Z up."""

from __future__ import annotations

import numpy as np

from .plan import SceneDescription
from .refine import Trajectory, inflated_rects


def draw_plan(traj: Trajectory, scene: SceneDescription, size: int = 512, body_radius: float = 0.3) -> np.ndarray:
    pts = [traj.pelvis[:, [0, 2]]] + [np.array(o.footprint) for o in scene.objects]
    allp = np.concatenate(pts)
    lo, hi = allp.min(0) - 0.8, allp.max(0) + 0.8
    scale = (size - 1) / float(max(hi - lo))
    img = np.full((size, size, 3), 245, np.uint8)

    def px(p):  # world (x, z) -> pixel (row, col)
        c = (np.asarray(p)[..., 0] - lo[0]) * scale
        r = (size - 1) - (np.asarray(p)[..., 1] - lo[1]) * scale
        return r, c

    yy, xx = np.mgrid[0:size, 0:size]
    wx = xx / scale + lo[0]
    wz = (size - 1 - yy) / scale + lo[1]
    for g in np.arange(np.floor(lo[0]), hi[0] + 1):  # 1 m grid
        img[np.abs(wx - g) < 0.5 / scale] = (225, 225, 225)
    for g in np.arange(np.floor(lo[1]), hi[1] + 1):
        img[np.abs(wz - g) < 0.5 / scale] = (225, 225, 225)
    for r in inflated_rects(scene, body_radius):
        _, x0, z0, x1, z1 = r
        inside = (wx > x0) & (wx < x1) & (wz > z0) & (wz < z1)
        edge = inside & ~((wx > x0 + 2 / scale) & (wx < x1 - 2 / scale) & (wz > z0 + 2 / scale) & (wz < z1 - 2 / scale))
        img[edge] = (230, 150, 150)
    for o in scene.objects:
        (x0, _, z0), (x1, _, z1) = o.aabb_min, o.aabb_max
        img[(wx > x0) & (wx < x1) & (wz > z0) & (wz < z1)] = (150, 110, 80)
    n = len(traj.pelvis)
    r, c = px(traj.pelvis[:, [0, 2]])
    for k in range(n - 1):  # segments, dense sampling
        for u in np.linspace(0, 1, 8):
            rr = int(round(r[k] * (1 - u) + r[k + 1] * u))
            cc = int(round(c[k] * (1 - u) + c[k + 1] * u))
            col = np.array([40, 90, 220]) * (1 - k / n) + np.array([220, 60, 40]) * (k / n)
            img[max(rr - 1, 0):rr + 2, max(cc - 1, 0):cc + 2] = col.astype(np.uint8)
    for k, col in ((0, (20, 160, 60)), (n - 1, (200, 30, 30))):
        d = (yy - r[k]) ** 2 + (xx - c[k]) ** 2
        img[d < 36] = col
    for ct in traj.plan.contacts:
        k = min(n - 1, int(round(ct.t * traj.fps))) if ct.kind != "feet_on_top" else n - 1
        d = np.abs(np.abs(yy - r[k]) - np.abs(xx - c[k]))
        img[(d < 1.5) & (np.abs(yy - r[k]) < 8)] = (120, 0, 160)
    return img
