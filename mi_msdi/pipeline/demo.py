"""``mi-msdi demo``: the embedded Gaussian human and a table rendered from four views, posed by a
keyframed sweep (no prior, no planner: a check that bodies, Gaussians and the renderer work).
``mi-msdi generate`` makes motion from text."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np
import torch

from ..assets.human import GaussianHuman
from ..assets.objects import procedural_object
from ..body.models import load_body
from ..body.motion import Motion, X_from_axis_angle, save_motion
from ..render.cameras import ASPECT, PREVIEW_SPP, film_size
from ..render.images import write_exr
from ..render.scene import SceneSpec, build_renderer
from ..render.views import render_views
from ..config import MAX_SEED, bounded, check_ranges
from ..errors import UserError


@dataclass
class DemoOptions:
    out: str = "out/demo"  # output folder
    frames: int = bounded(24, ge=1, le=10_000)  # frames of the keyframed pose sweep
    res: int = bounded(256, ge=8, le=4096)  # film width in pixels
    aspect: float = ASPECT  # film width / height (the command line takes 16:9 or 1:1)
    spp: int = bounded(PREVIEW_SPP, ge=1, le=4096)  # samples per pixel
    count: int = bounded(30000, ge=1, le=1_000_000)  # Gaussians of the procedural human
    body: str = "mannequin"  # 'mannequin' or an SMPL-X model file/folder
    human_ply: str | None = None  # a canonical-pose 3DGS human PLY instead of the procedural one
    seed: int = bounded(0, ge=0, le=MAX_SEED)  # seed of the procedural human's Gaussians

    def __post_init__(self):
        try:
            check_ranges(self)
        except ValueError as e:
            raise UserError(f"demo: {e}") from None


def demo_motion(frames: int, floor: float) -> Motion:
    """A keyframed pose sweep (not a generated motion): arms lower from the T-pose, one arm
    waves, the body turns a little."""
    s = np.linspace(0.0, 1.0, frames)
    pose = np.zeros((frames, 21, 3))
    down = 1.2 * np.clip(2 * s, 0, 1)  # shoulders rotate about +-Z to lower the arms
    pose[:, 15, 2] = -down  # left shoulder (joint 16)
    pose[:, 16, 2] = down  # right shoulder (joint 17)
    wave = np.clip(2 * s - 1, 0, 1)
    pose[:, 16, 2] += -2.2 * wave  # the right arm rises again
    pose[:, 18, 1] = 0.8 * np.sin(6 * np.pi * s) * wave  # and the elbow waves
    root = np.zeros((frames, 3))
    root[:, 1] = 0.4 * np.sin(np.pi * s)  # turn about Y and back
    trans = np.tile([0.0, floor, 0.0], (frames, 1))
    return Motion(X_from_axis_angle(trans, root, pose.reshape(frames, 63)))


def run_demo(o: DemoOptions, show_progress: bool = True, log=print) -> str:
    """Write motion.npz, the four views' frames, videos and contact sheet, and frame 0 of view 0
    as EXR into ``o.out``; returns the folder."""
    t0 = time.time()
    os.makedirs(o.out, exist_ok=True)
    body = load_body(o.body)
    human = GaussianHuman.create(o.human_ply or "procedural", body, count=o.count, seed=o.seed)
    table = procedural_object("table", position=(1.1, 0.0, 0.0))
    motion = demo_motion(o.frames, body.floor_offset())
    save_motion(motion, os.path.join(o.out, "motion.npz"))
    with torch.no_grad():
        means, quats, scales = human.pose(motion.X)
    width, height = film_size(o.res, o.aspect)
    spec = SceneSpec(human.posed_cloud(motion.X[0]).detach(), [table], width=width, height=height, spp=o.spp)
    renderer = build_renderer(spec, os.path.join(o.out, "assets"), frame_points=means.reshape(-1, 3).numpy())
    views = render_views(
        renderer, (means, quats, scales), list(range(o.frames)), o.out, motion.fps, show_progress=show_progress
    )
    write_exr(os.path.join(o.out, "frame0000_view0.exr"), views[0][0])
    log(
        f"demo: wrote {o.frames} frames x {len(views)} views to {o.out}/ in {time.time() - t0:.1f} s "
        f"(a keyframed pose sweep; `mi-msdi generate` makes motion from text)"
    )
    return o.out
