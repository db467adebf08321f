"""Feet held in place while sampling: a projection of the x0 prediction, in feature space.

With only the root imposed, the prior moves the stance foot along with the pelvis (the legs
"skate": bench/RESULTS.md, "Root imposed on a straight line"). :class:`FootHold` takes each DDIM
step's x0 prediction, finds the feet that are in contact — labelled so by the prediction's own
contact channels, or lower than ``height`` above where the joint is when the body stands — and
holds each at its mean ground position (x, z) over every stance, rewriting the foot joints'
root-relative position and velocity channels (the height stays the network's, raised where a
swinging foot would drag). The next denoising step starts from that corrected x0, so the network
re-plans the legs around planted feet: it lifts a foot the pelvis has moved away from and puts
it down ahead, and the step rate follows the imposed speed. Stances the pelvis outruns are split
by a step, and each foot goes from one hold to the next on a lifted path: the largest per-frame
joint step is 0.25-0.27 m at 0.6-1.2 m/s (0.18-0.24 without the hold), where the first version
snapped feet 0.4-0.7 m in a frame at the end of a stance (bench/foot_pops.py). A projection at
every step, as the inpainting of the root channels, not a post-process (the foot-lock pass of
:mod:`mi_msdi.optimise.footlock` is one, and cannot add the steps the prior did not make).

Shapes: features (...,N,263) denormalised; ``FOOT_JOINTS`` = left ankle, left toe, right
ankle, right toe (:mod:`mi_msdi.body.features`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..body import features as hml
from ..body.rotations import rotation_about_y
from ..errors import UserError


def check_hold_height(value, where: str) -> None:
    """The one check of a ``hold_feet`` setting: a height in [0, 0.5] m (0: off), else ValueError."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value <= 0.5:
        raise UserError(f"{where} = {value!r}: expected a height in [0, 0.5] m (0: off)")


def clean_contacts(contact: torch.Tensor, radius: int = 1) -> torch.Tensor:
    """Contact flags (B,N,K) without flicker: a morphological closing then opening along the
    frames fills gaps of up to ``2 radius`` frames between runs and drops runs shorter than
    ``2 radius + 1`` frames (a flag near the height threshold toggles from frame to frame, and
    every fragment would be held at its own place). ``radius = 0`` leaves the flags as they are."""
    if radius <= 0:
        return contact
    x = contact.transpose(1, 2).to(torch.float32)  # (B,K,N)
    k, pad = 2 * radius + 1, radius

    def dilate(y):
        return torch.nn.functional.max_pool1d(y, k, 1, pad)

    def erode(y):  # the window's edges count as contact: runs at the ends are kept whole
        return -torch.nn.functional.max_pool1d(-y, k, 1, pad)

    return (dilate(erode(erode(dilate(x)))) > 0.5).transpose(1, 2)


def _neighbour_runs(c: torch.Tensor, far: int) -> tuple[torch.Tensor, torch.Tensor]:
    """For flags c (B,K,N): the last contact frame at or before each frame and the first at or
    after it; ``-far`` / ``N - 1 + far`` where there is none."""
    N = c.shape[-1]
    frame = torch.arange(N).expand_as(c)
    none = torch.full_like(frame, -far)
    prev = torch.cummax(torch.where(c, frame, none), -1).values
    nxt = N - 1 - torch.cummax(torch.where(c, N - 1 - frame, none).flip(-1), -1).values.flip(-1)
    return prev, nxt


def swing_phase(contact: torch.Tensor, swing: int) -> torch.Tensor:
    """(B,N,K) flags -> (B,N,K) phase in (0, 1) of the free frames of every gap of at most
    ``swing`` frames between two contact runs (the foot in the air between two footholds); 0
    elsewhere."""
    c = contact.transpose(1, 2)
    N = c.shape[-1]
    prev, nxt = _neighbour_runs(c, 2 * N + 2)
    frame = torch.arange(N).expand_as(c)
    gap = nxt - prev - 1
    inside = ~c & (prev >= 0) & (nxt < N) & (gap <= swing)
    tau = (frame - prev).to(torch.float32) / (nxt - prev).clamp_min(1).to(torch.float32)
    return torch.where(inside, tau, torch.zeros_like(tau)).transpose(1, 2)


def hold_runs(P: torch.Tensor, contact: torch.Tensor, blend: int = 0, swing: int = 0) -> torch.Tensor:
    """Ground positions P (B,N,K,2) with every run of consecutive ``contact`` (B,N,K) frames
    replaced by the run's mean: each joint stands still while it is in contact. Free frames
    between two runs at most ``swing`` frames apart follow a minimum-jerk path from the one hold
    to the next (a step); elsewhere, with ``blend`` > 0, the correction (mean - P) at a run's
    first and last frame fades out linearly over the ``blend`` free frames before and after it
    (weights normalised where two fades overlap), so a foot leaving its held place rejoins its
    own path over a few frames instead of jumping there in one."""
    B, N, K, _ = P.shape
    c = contact.transpose(1, 2)  # (B,K,N)
    p = P.transpose(1, 2)  # (B,K,N,2)
    start = c & ~torch.nn.functional.pad(c, (1, 0))[..., :-1]
    run = torch.cumsum(start.long(), -1) * c  # 1, 2, ... numbers the runs; 0 = not in contact
    idx = run[..., None].expand(-1, -1, -1, 2)
    sums = torch.zeros(B, K, N + 1, 2, dtype=P.dtype).scatter_add(2, idx, p)
    count = torch.zeros(B, K, N + 1, dtype=P.dtype).scatter_add(2, run, torch.ones_like(p[..., 0]))
    mean = torch.gather(sums / count.clamp_min(1)[..., None], 2, idx)
    delta = torch.where(c[..., None], mean - p, torch.zeros_like(p))  # (B,K,N,2)
    if blend <= 0 and swing <= 0:
        return (p + delta).transpose(1, 2)
    prev, nxt = _neighbour_runs(c, N + blend + 1)
    at = lambda i, x: torch.gather(x, 2, i.clamp(0, N - 1)[..., None].expand(-1, -1, -1, 2))  # noqa: E731
    frame = torch.arange(N).expand(B, K, N)
    w_prev = (1 - (frame - prev) / (blend + 1)).clamp_min(0)
    w_next = (1 - (nxt - frame) / (blend + 1)).clamp_min(0)
    total = (w_prev + w_next).clamp_min(1)
    fade = (w_prev[..., None] * at(prev, delta) + w_next[..., None] * at(nxt, delta)) / total[..., None]
    out = p + torch.where(c[..., None], delta, fade)
    if swing > 0:
        tau = swing_phase(contact, swing).transpose(1, 2)
        s = (tau * tau * tau * (10 - 15 * tau + 6 * tau * tau)).to(P.dtype)[..., None]
        step = at(prev, mean) + s * (at(nxt, mean) - at(prev, mean))
        out = torch.where((tau > 0)[..., None], step, out)
    return out.transpose(1, 2)


def _runs(flags: list) -> list[tuple[int, int]]:
    """[start, end) of every run of true flags."""
    out, t, N = [], 0, len(flags)
    while t < N:
        if flags[t]:
            s0 = t
            while t < N and flags[t]:
                t += 1
            out.append((s0, t))
        else:
            t += 1
    return out


def split_long_runs(contact: torch.Tensor, root: torch.Tensor, reach: float, gap: int) -> torch.Tensor:
    """Contact flags (B,N,K) of K feet with every run over which the root (B,N,2) travels more
    than ``2 reach`` split into as many runs as that needs, ``gap`` free frames apart (a step),
    each cut near where the root has gone its share of the way, moved by up to ``gap`` frames to
    where the other feet stand most (a walk keeps a foot down); runs too short to split stay
    whole."""
    c = contact.clone()
    B, N, K = c.shape
    arc = torch.cat([root.new_zeros(B, 1), (root[:, 1:] - root[:, :-1]).norm(dim=-1).cumsum(-1)], -1)  # (B,N)
    for b in range(B):
        for k in range(K):
            others = (c[b].sum(-1) - c[b, :, k].long() > 0).tolist() if K > 1 else [False] * N
            for s0, e0 in _runs(c[b, :, k].tolist()):
                travel = float(arc[b, e0 - 1] - arc[b, s0])
                parts = int(travel // (2 * reach)) + 1
                if parts < 2 or e0 - s0 <= 2 * parts + (parts - 1) * gap:
                    continue
                for i in range(1, parts):
                    target = arc[b, s0] + travel * i / parts
                    mid = s0 + int(torch.searchsorted(arc[b, s0:e0].contiguous(), target.reshape(1)))
                    lo0 = mid - gap // 2
                    options = range(max(s0 + 1, lo0 - gap), max(s0 + 1, min(e0 - 1 - gap, lo0 + gap)) + 1)
                    lo = max(options, key=lambda lo: (sum(others[lo : lo + gap]), -abs(lo - lo0)))
                    c[b, lo : min(e0 - 1, lo + gap), k] = False
    return c


def widen_gaps(contact: torch.Tensor, P: torch.Tensor, step: float, keep: int = 2) -> torch.Tensor:
    """Contact flags (B,N,K) with the free gap between two runs widened (eating into both runs,
    each keeping ``keep`` frames) until the foot's way from one hold (P (B,N,K,2) run mean) to the
    next takes at least one frame per ``step`` metres."""
    c = contact.clone()
    B, N, K = c.shape
    for b in range(B):
        for k in range(K):
            runs = _runs(c[b, :, k].tolist())
            for (s1, e1), (s2, e2) in zip(runs, runs[1:]):
                d = float((P[b, s2:e2, k].mean(0) - P[b, s1:e1, k].mean(0)).norm())
                extra = int(d / step) + 1 - (s2 - e1)
                if extra > 0:
                    cut1 = min(extra - extra // 2, e1 - s1 - keep)
                    cut2 = min(extra - max(cut1, 0), e2 - s2 - keep)
                    if cut1 > 0:
                        c[b, e1 - cut1 : e1, k] = False
                    if cut2 > 0:
                        c[b, s2 : s2 + cut2, k] = False
    return c


def write_feet(f: torch.Tensor, P: torch.Tensor) -> torch.Tensor:
    """Features f (B,N,263) with the foot joints at world positions P (B,N,4,3): their
    root-relative position and velocity channels rewritten; everything else unchanged."""
    theta, root = hml.recover_root(f)
    R_inv = rotation_about_y(-theta)
    ric = hml.heading_frame_positions(P, root, R_inv)  # (B,N,4,3)
    vel = hml._extend(hml.heading_frame_velocities(P, R_inv).flatten(-2)).unflatten(-1, (4, 3))
    g = f.clone()
    for k, (ric_k, vel_k) in enumerate(_foot_channels()):
        g[..., ric_k] = ric[..., k, :]
        g[..., vel_k] = vel[..., k, :]
    return g


def _foot_channels() -> list[tuple[slice, slice]]:
    """Per foot joint, its root-relative position and local velocity channels."""
    return [
        (
            slice(hml.RIC.start + 3 * (j - 1), hml.RIC.start + 3 * j),
            slice(hml.LOCAL_VEL.start + 3 * j, hml.LOCAL_VEL.start + 3 * j + 3),
        )
        for j in hml.FOOT_JOINTS
    ]


def hold_feet(f: torch.Tensor, contact: torch.Tensor, blend: int = 0) -> torch.Tensor:
    """Features f (B,N,263) with the foot joints held still where ``contact`` (B,N,4) is true, at
    each contact run's mean (x, z) (:func:`hold_runs`); heights, root, rotations, contact labels
    and the other joints unchanged. (Setting the labels too made the sampled walks stand more:
    0.24 m/s unconstrained against 0.40.)"""
    J = hml.recover_joints(f)[..., hml.FOOT_JOINTS, :]  # (B,N,4,3) world
    xz = hold_runs(J[..., [0, 2]], contact, blend)
    return write_feet(f, torch.stack([xz[..., 0], J[..., 1], xz[..., 1]], -1))


@dataclass
class FootHold:
    """The projection: feet held where they stand, steps between the holds. Contacts are read
    off the features themselves: a foot joint is in contact where its label is over 0.5 or it is
    less than ``height`` (m, feature units) above ``rest`` (4,), its height when the body stands
    on the floor; the flags lose their flicker (:func:`clean_contacts`, ``smooth``) and a foot
    (ankle and toe together) stands while either touches. Where the root travels more than
    ``2 reach`` over one stance, the stance is split by a ``step_gap``-frame step
    (:func:`split_long_runs`: the prior, with the root imposed, keeps a foot down for a metre and
    more at 1.2 m/s); gaps too short for the way to the next hold at ``max_step`` m per frame are
    widened (:func:`widen_gaps`). Each stance is held at its mean ground position, the foot goes
    from one hold to the next on a minimum-jerk path lifted at least ``clearance`` at mid-swing
    when the gap is at most ``swing`` frames, and otherwise rejoins its own path over ``blend``
    frames (:func:`hold_runs`).

    Applied at the denoising steps with t < ``below_t`` only: earlier the x0 prediction is too
    blurred to say which foot stands, and holding from the first step halved the step rate with
    the root imposed (0.71 against 1.01 steps/s at 0.6 m/s, 1.01 against 1.47 at 1.2 m/s; 8
    samples each). Without the splitting and widening, held stances ended with the foot snapping
    0.4-0.7 m in a frame (bench/foot_pops.py)."""

    height: float
    rest: torch.Tensor
    below_t: int = 500
    smooth: int = 1
    reach: float = 0.45
    step_gap: int = 6
    max_step: float = 0.15
    swing: int = 24
    clearance: float = 0.08
    blend: int = 3

    def contacts(self, f: torch.Tensor, feet: torch.Tensor | None = None) -> torch.Tensor:
        """(B,N,263) -> (B,N,4) bool: per foot joint, cleaned of flicker. ``feet`` (B,N,4,3):
        the foot joints of f, when the caller has them already."""
        feet = hml.recover_joints(f)[..., hml.FOOT_JOINTS, :] if feet is None else feet
        low = feet[..., 1] - self.rest.to(f.dtype) < self.height
        return clean_contacts((f[..., hml.CONTACTS] > 0.5) | low, self.smooth)

    def stances(self, f: torch.Tensor, feet: torch.Tensor | None = None) -> torch.Tensor:
        """(B,N,263) -> (B,N,4) bool: the frames each foot joint is held (the same for a foot's
        ankle and toe)."""
        feet = hml.recover_joints(f)[..., hml.FOOT_JOINTS, :] if feet is None else feet
        c = self.contacts(f, feet)
        foot = c[..., [0, 2]] | c[..., [1, 3]]  # (B,N,2) left, right
        if self.reach > 0:
            foot = split_long_runs(foot, hml.recover_root(f)[1][..., [0, 2]], self.reach, self.step_gap)
        if self.max_step > 0:
            foot = widen_gaps(foot, feet[..., [0, 2], :][..., [0, 2]], self.max_step)  # the ankles' ground paths
        return foot[..., [0, 0, 1, 1]]

    def __call__(self, f: torch.Tensor, t: int = 0) -> torch.Tensor:
        if t >= self.below_t:
            return f
        J = hml.recover_joints(f)[..., hml.FOOT_JOINTS, :]  # (B,N,4,3)
        c = self.stances(f, J)
        xz = hold_runs(J[..., [0, 2]], c, self.blend, self.swing)
        y = J[..., 1]
        if self.clearance > 0 and self.swing > 0:
            lift = self.clearance * torch.sin(torch.pi * swing_phase(c, self.swing)).to(f.dtype)
            y = torch.maximum(y, self.rest.to(f.dtype) + lift)
        return write_feet(f, torch.stack([xz[..., 0], y, xz[..., 1]], -1))
