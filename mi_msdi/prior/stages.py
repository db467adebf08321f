"""Sampling a plan of stages, each with its own text, as one motion.

A plan's stages (walk to the chair, sit down on it, stand up) each get a window of the timeline
with their own motion prompt; at every denoising step the network predicts x̂0 on every window with
that window's text, and the predictions are averaged where windows overlap, with weights that ramp
across each seam (MultiDiffusion, Bar-Tal et al. 2023; PriorMDM's DoubleTake handshake, Shafir et
al. 2024, for motion). The seams are inpainted jointly rather than stitched afterwards, so nothing
pops at them, and the walking frames of "walk to the chair and sit down" are denoised as walking.

Pure functions over tensors plus :class:`StagedDenoiser`, a denoiser callable for
:func:`mi_msdi.prior.diffusion.sample`. Shapes: B batch, T frames, F features, K windows.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .diffusion import guided_x0

SEAM_MARGIN = 15
"""Frames each stage's window reaches past its stage's ends (0.75 s at 20 fps): the seams between
stages are 2 × this long, blended linearly."""
MIN_WINDOW = 40
"""Frames: the shortest window a stage gets (the prior's shortest training crop)."""


@dataclass(frozen=True)
class Window:
    start: int  # first frame
    stop: int  # one past the last frame
    stage: int  # index of its stage (its text)


def stage_windows(
    starts: list[int], frames: int, max_len: int, min_len: int = MIN_WINDOW, margin: int = SEAM_MARGIN
) -> tuple[list[Window], int]:
    """Windows covering ``frames`` frames for stages that begin at ``starts`` (increasing, the
    first 0), and the seam margin they use: stage k's frames [starts[k], starts[k+1]) grown by
    ``margin`` at each inner end, then to at least ``min_len`` frames (the shortest the prior was
    trained on) and split into windows of at most ``max_len`` that overlap by ``2 * margin``.
    ``min_len`` is cut to ``max_len`` and ``frames``, ``margin`` to below half of it."""
    if not starts or starts[0] != 0 or any(b <= a for a, b in zip(starts, starts[1:])) or starts[-1] >= frames:
        raise ValueError(f"stage starts {starts} must begin at 0 and increase within {frames} frames")
    min_len = min(min_len, max_len, frames)
    margin = max(0, min(margin, (min_len - 1) // 2, (max_len - 1) // 4))
    out = []
    ends = list(starts[1:]) + [frames]
    for k, (a, b) in enumerate(zip(starts, ends)):
        a, b = max(0, a - margin), min(frames, b + margin)
        if b - a < min_len:  # too short for the network: widen it, centred, within the motion
            grow = min_len - (b - a)
            a = max(0, a - (grow + 1) // 2)
            b = min(frames, a + min_len)
            a = max(0, b - min_len)
        n = max(1, -(-(b - a - 2 * margin) // (max_len - 2 * margin)))  # pieces of <= max_len overlapping by 2 margin
        step = (b - a - 2 * margin) / n
        for i in range(n):
            lo = a + round(i * step)
            hi = b if i == n - 1 else a + round((i + 1) * step) + 2 * margin
            out.append(Window(lo, hi, k))
    return out, margin


def blend_weights(windows: list[Window], frames: int, margin: int = SEAM_MARGIN) -> torch.Tensor:
    """Weights (K,T), summing to 1 over the windows at every frame: each window's weight ramps
    linearly over ``margin`` frames from each of its ends that lies inside the motion."""
    w = torch.zeros(len(windows), frames)
    for k, win in enumerate(windows):
        n = win.stop - win.start
        ramp = torch.ones(n)
        r = torch.arange(1, n + 1, dtype=torch.float32) / (margin + 1)
        if win.start > 0:
            ramp = torch.minimum(ramp, r)
        if win.stop < frames:
            ramp = torch.minimum(ramp, r.flip(0))
        w[k, win.start : win.stop] = ramp
    total = w.sum(0)
    if not bool((total > 0).all()):
        raise ValueError("the windows leave frames uncovered")
    return w / total


class StagedDenoiser:
    """``(x (B,T,F), t (B,), text=None, uncond=None) -> x̂0 (B,T,F)``: ``net_for(a, b)`` is the
    denoiser of frames [a, b) (the network, or one told that window's planned root), each window
    denoised with its stage's text embedding (B,D) under classifier-free guidance ``guidance``
    (at timesteps <= ``guidance_max_t``, None: all), the predictions blended by :func:`blend_weights`. Hand it to ``sample`` with ``text=None``."""

    def __init__(
        self,
        net_for,
        windows: list[Window],
        embeddings: list[torch.Tensor],
        frames: int,
        guidance: float,
        margin: int = SEAM_MARGIN,
        guidance_max_t: int | None = None,
    ):
        self.net_for, self.windows, self.embeddings, self.guidance = net_for, windows, embeddings, guidance
        self.guidance_max_t = guidance_max_t
        self.weights = blend_weights(windows, frames, margin)

    def __call__(self, x, t, text=None, uncond=None):
        out = torch.zeros_like(x)
        s = self.guidance if self.guidance_max_t is None or int(t[0]) <= self.guidance_max_t else 1.0
        for win, w in zip(self.windows, self.weights):
            a, b = win.start, win.stop
            x0 = guided_x0(self.net_for(a, b), x[:, a:b], t, self.embeddings[win.stage], s)
            out[:, a:b] += w[a:b, None] * x0
        return out
