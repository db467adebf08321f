"""A top-down picture of a plan (matplotlib): objects with their names, the footprints grown by
the body's radius (what the path keeps clear of), the refined pelvis path coloured by time with a
colour bar in seconds, the waypoints, start and end, the contacts, metre axes and a 1 m scale bar.
+X right, +Z up, as seen from above."""

from __future__ import annotations

import numpy as np

from .plan import SceneDescription
from .refine import Trajectory, inflated_rects


def draw_plan(traj: Trajectory, scene: SceneDescription, size: int = 512, body_radius: float = 0.3) -> np.ndarray:
    """(size, size, 3) uint8 RGB image of the plan."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Rectangle

    dpi = 100
    fig, ax = plt.subplots(figsize=(size / dpi, size / dpi), dpi=dpi)
    try:
        for _, x0, z0, x1, z1 in inflated_rects(scene, body_radius):
            ax.add_patch(Rectangle((x0, z0), x1 - x0, z1 - z0, fill=False, ls="--", lw=0.8, ec=(0.85, 0.45, 0.45)))
        for o in scene.objects:
            (x0, _, z0), (x1, _, z1) = o.aabb_min, o.aabb_max
            ax.add_patch(Rectangle((x0, z0), x1 - x0, z1 - z0, color=(0.59, 0.43, 0.31)))
            ax.text((x0 + x1) / 2, (z0 + z1) / 2, o.name, ha="center", va="center", fontsize=7, color="white")
        p = traj.pelvis[:, [0, 2]]
        t = np.arange(len(p)) / traj.fps
        seg = LineCollection(np.stack([p[:-1], p[1:]], 1), cmap="viridis", lw=2.2)
        seg.set_array(t[:-1])
        ax.add_collection(seg)
        bar = fig.colorbar(seg, ax=ax, fraction=0.04, pad=0.02)
        bar.set_label("time (s)", fontsize=7)
        bar.ax.tick_params(labelsize=6)
        wp = np.array([[w.x, w.z] for w in traj.plan.waypoints])
        ax.plot(wp[:, 0], wp[:, 1], "k+", ms=6, label="waypoints")
        ax.plot(*p[0], "o", color=(0.1, 0.6, 0.25), label="start")
        ax.plot(*p[-1], "s", color=(0.8, 0.15, 0.15), label="end")
        for i, ct in enumerate(traj.plan.contacts):
            k = min(len(p) - 1, int(round(ct.t * traj.fps))) if ct.kind != "feet_on_top" else len(p) - 1
            ax.plot(*p[k], "x", color=(0.45, 0.0, 0.6), ms=8, mew=2, label="contact" if i == 0 else None)
        ax.set_aspect("equal")
        pts = np.concatenate([p] + [np.array(o.footprint) for o in scene.objects])
        lo, hi = pts.min(0) - 0.8, pts.max(0) + 0.8
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_xlabel("x (m)", fontsize=7)
        ax.set_ylabel("z (m)", fontsize=7)
        ax.tick_params(labelsize=6)
        ax.grid(True, lw=0.3, alpha=0.5)
        x_bar, z_bar = lo[0] + 0.2, lo[1] + 0.25  # 1 m scale bar, bottom left
        ax.plot([x_bar, x_bar + 1.0], [z_bar, z_bar], "k-", lw=2)
        ax.text(x_bar + 0.5, z_bar + 0.08, "1 m", ha="center", fontsize=6)
        ax.legend(fontsize=6, loc="upper left", framealpha=0.8)
        ax.set_title(f"{traj.plan.motion_prompt!r}: {len(p)} frames, {t[-1]:.1f} s", fontsize=7)
        fig.tight_layout()
        fig.canvas.draw()
        img = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    finally:
        plt.close(fig)
    if img.shape[:2] != (size, size):  # tight_layout keeps the figure size; guard the rounding
        img = np.pad(
            img, ((0, max(0, size - img.shape[0])), (0, max(0, size - img.shape[1])), (0, 0)), constant_values=255
        )[:size, :size]
    return img
