"""Feet held in place while sampling: a projection of the x0 prediction, in feature space.

With only the root imposed, the prior moves the stance foot along with the pelvis (the legs
"skate": bench/RESULTS.md, "Root imposed on a straight line"). :class:`FootHold` takes each DDIM
step's x0 prediction, finds the foot joints that are in contact — labelled so by the prediction's
own contact channels, or lower than ``height`` above where the joint is when the body stands —
and holds each at its mean ground position (x, z) over every run of contact frames, rewriting the
joint's root-relative position and velocity channels (the height stays the network's). The next
denoising step starts from that corrected x0, so the network re-plans the legs around planted
feet: it lifts a foot the pelvis has moved away from and puts it down ahead, and the step rate
follows the imposed speed. A projection at every step, as the inpainting of the root channels,
not a post-process (the foot-lock pass of :mod:`mi_msdi.optimise.footlock` is one, and cannot
add the steps the prior did not make). Known defect: where a held run ends, the held foot and
the network's free foot can be far apart and the foot snaps 0.4-0.7 m in a frame
(bench/foot_pops.py; the gait figures do not count it).

Shapes: features (...,N,263) denormalised; ``FOOT_JOINTS`` = left ankle, left toe, right
ankle, right toe (:mod:`mi_msdi.body.features`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..body import features as hml
from ..body.rotations import rotation_about_y


def check_hold_height(value, where: str) -> None:
    """The one check of a ``hold_feet`` setting: a height in [0, 0.5] m (0: off), else ValueError."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value <= 0.5:
        raise ValueError(f"{where} = {value!r}: expected a height in [0, 0.5] m (0: off)")


def hold_runs(P: torch.Tensor, contact: torch.Tensor) -> torch.Tensor:
    """Ground positions P (B,N,K,2) with every run of consecutive ``contact`` (B,N,K) frames
    replaced by the run's mean: each joint stands still while it is in contact."""
    B, N, K, _ = P.shape
    c = contact.transpose(1, 2)  # (B,K,N)
    p = P.transpose(1, 2)  # (B,K,N,2)
    start = c & ~torch.nn.functional.pad(c, (1, 0))[..., :-1]
    run = torch.cumsum(start.long(), -1) * c  # 1, 2, ... numbers the runs; 0 = not in contact
    idx = run[..., None].expand(-1, -1, -1, 2)
    sums = torch.zeros(B, K, N + 1, 2, dtype=P.dtype).scatter_add(2, idx, p)
    count = torch.zeros(B, K, N + 1, dtype=P.dtype).scatter_add(2, run, torch.ones_like(p[..., 0]))
    mean = torch.gather(sums / count.clamp_min(1)[..., None], 2, idx)
    return torch.where(c[..., None], mean, p).transpose(1, 2)


def hold_feet(f: torch.Tensor, contact: torch.Tensor) -> torch.Tensor:
    """Features f (B,N,263) with the foot joints held still where ``contact`` (B,N,4) is true: their
    root-relative positions and velocities rewritten for world positions that stay at each contact
    run's mean (x, z); root, rotations, contact labels and the other joints unchanged. (Setting
    the labels too made the sampled walks stand more: 0.24 m/s unconstrained against 0.40.)"""
    theta, root = hml.recover_root(f)
    J = hml.recover_joints(f)[..., hml.FOOT_JOINTS, :]  # (B,N,4,3) world
    xz = hold_runs(J[..., [0, 2]], contact)
    P = torch.stack([xz[..., 0], J[..., 1], xz[..., 1]], -1)
    R_inv = rotation_about_y(-theta)
    ric = hml.heading_frame_positions(P, root, R_inv)  # (B,N,4,3)
    vel = hml._extend(hml.heading_frame_velocities(P, R_inv).flatten(-2)).unflatten(-1, (4, 3))
    g = f.clone()
    for k, j in enumerate(hml.FOOT_JOINTS):
        g[..., hml.RIC.start + 3 * (j - 1):hml.RIC.start + 3 * j] = ric[..., k, :]
        g[..., hml.LOCAL_VEL.start + 3 * j:hml.LOCAL_VEL.start + 3 * j + 3] = vel[..., k, :]
    return g


@dataclass
class FootHold:
    """The projection :func:`hold_feet` with contacts read off the features themselves: a foot
    joint is in contact where its label is over 0.5 or it is less than ``height`` (m, feature
    units) above ``rest`` (4,), its height when the body stands on the floor. Applied at the
    denoising steps with t < ``below_t`` only: earlier the x0 prediction is too blurred to say
    which foot stands, and holding from the first step halved the step rate with the root imposed
    (0.71 against 1.01 steps/s at 0.6 m/s, 1.01 against 1.47 at 1.2 m/s; 8 samples each)."""

    height: float
    rest: torch.Tensor
    below_t: int = 500

    def contacts(self, f: torch.Tensor) -> torch.Tensor:
        """(B,N,263) -> (B,N,4) bool."""
        low = hml.recover_joints(f)[..., hml.FOOT_JOINTS, 1] - self.rest.to(f.dtype) < self.height
        return (f[..., hml.CONTACTS] > 0.5) | low

    def __call__(self, f: torch.Tensor, t: int = 0) -> torch.Tensor:
        return hold_feet(f, self.contacts(f)) if t < self.below_t else f
