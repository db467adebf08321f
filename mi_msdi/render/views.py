"""Preview views of a posed human: every camera of a renderer, every given frame, written as PNG
frames, one MP4 per view and a labelled contact sheet (``mi-msdi generate`` and ``mi-msdi demo``).
"""

from __future__ import annotations

import os

import numpy as np
import torch

from ..progress import progress
from .images import contact_sheet, write_png, write_video

SHEET_COLUMNS = 6  # frames per view on the contact sheet


def render_views(
    renderer,
    poses: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
    frames: list[int],
    out: str,
    motion_fps: float,
    views: int | None = None,
    show_progress: bool = True,
) -> list[list[np.ndarray]]:
    """Render cloud ``human`` of ``renderer`` posed by ``poses`` = (means, quats, scales), one entry
    per element of ``frames`` (the motion's frame numbers, evenly spaced), from its first ``views``
    cameras.

    Writes ``out/frames/view{v}/NNNN.png``, ``out/view{v}.mp4`` (playing at the motion's speed:
    ``motion_fps`` / the frame step) and ``out/contact_sheet.png`` (up to six frames per view,
    labelled view | frame | time). Returns the images per view, (H,W,C) with every channel the
    renderer gives."""
    means, quats, scales = poses
    n_views = len(renderer.cameras) if views is None else views
    step = (frames[1] - frames[0]) if len(frames) > 1 else 1
    fps = motion_fps / step
    images: list[list[np.ndarray]] = [[] for _ in range(n_views)]
    with progress(len(frames) * n_views, "rendering", "img", enabled=show_progress) as bar:
        for k, f in enumerate(frames):
            inputs = renderer.cloud_inputs("human", means=means[k], quats=quats[k], scales=scales[k])
            for v, img in enumerate(renderer.render_views(inputs, range(n_views), seed=f)):
                images[v].append(img)
                write_png(os.path.join(out, "frames", f"view{v}", f"{f:04d}.png"), img[..., :3])
                bar.update()
    for v, imgs in enumerate(images):
        write_video(os.path.join(out, f"view{v}.mp4"), [i[..., :3] for i in imgs], fps=fps)
    picks = np.linspace(0, len(frames) - 1, min(SHEET_COLUMNS, len(frames))).round().astype(int)
    labels = [f"view {v} | frame {frames[k]} | {frames[k] / motion_fps:.2f} s" for v in range(n_views) for k in picks]
    write_png(
        os.path.join(out, "contact_sheet.png"),
        contact_sheet(
            [images[v][k][..., :3] for v in range(n_views) for k in picks], columns=len(picks), labels=labels
        ),
    )
    return images
