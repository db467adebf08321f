"""The motion prior: an MDM denoiser over HumanML3D-layout motion features
(:mod:`mi_msdi.body.features`, 263 per frame) with its normalisation, schedule and text encoder;
training (``mi-msdi train-prior``: x0 MSE plus MDM's geometric losses on the joints recovered
from the features, variable lengths up to 196 frames with padding masks) and sampling with root
control (the planned heading and speed imposed on the root channels at every step) and joint
control (known world positions of some joints, e.g. planned footsteps, imposed on their channels)
in overlapping windows for plans longer than the trained length.

The shipped checkpoint (``mi_msdi/data/prior.pt``) is loaded by default.
"""

from __future__ import annotations

import copy
import io
import math
import os
import time
from dataclasses import asdict, dataclass, replace
from typing import Literal
from importlib.resources import files

import numpy as np
import torch
from torch.nn.attention import SDPBackend, sdpa_kernel

from ..config import MAX_SEED, bounded, check_ranges
from ..body import features as hml
from ..body.rotations import rotation_about_y
from ..body.motion import FPS
from ..progress import progress as progress_bar
from .denoiser import AutoGuided, Denoiser, KnownRoot, TimestepExperts, impose_known
from .stages import StagedDenoiser, stage_windows
from .contact import FootHold, check_hold_height
from .diffusion import Inpaint, Schedule, guided_x0, sample
from .model import MDM, MDMConfig
from .text import MiniLMEncoder, TextEncoder
from ..errors import UserError

DEFAULT_CHECKPOINT = "prior.pt"
FORMAT = "mi_msdi-prior-2"
LAYOUT = f"hml{hml.DIM}"


class PriorError(UserError):
    pass


def default_checkpoint() -> str:
    return str(files("mi_msdi") / "data" / DEFAULT_CHECKPOINT)


@dataclass
class TrainConfig:
    # 52-62 min on the 2 CPU cores with bf16 matmuls (batch 32, mostly 40..100 frames), cut by ``minutes``
    steps: int = bounded(10000, ge=1, le=100_000_000)
    batch: int = bounded(32, ge=1, le=100_000)  # windows per step
    lr: float = bounded(4e-4, gt=0, le=10)  # AdamW learning rate (peak; cosine to 10 % after the warm-up)
    weight_decay: float = bounded(0.0, ge=0, le=100)  # AdamW weight decay
    warmup: int = bounded(200, ge=0, le=100_000_000)  # linear learning-rate warm-up steps
    ema: float = bounded(0.999, ge=0, le=1)  # decay of the weights' exponential moving average (the shipped weights)
    seed: int = bounded(0, ge=0, le=MAX_SEED)  # seed of initialisation and batches
    log_every: int = bounded(100, ge=1, le=100_000_000)  # steps between history entries (and log lines with --quiet)
    grad_clip: float = bounded(1.0, gt=0, le=1e9)  # gradient-norm clip
    # crops of min_len..max_len frames, one length per batch, padded per item
    min_len: int = bounded(40, ge=1, le=100_000)
    short_len: int = bounded(100, ge=1, le=100_000)  # the length limit of the "short" batches (cheaper steps)
    short_share: float = bounded(0.75, ge=0, le=1)  # share of the batches no longer than short_len
    balance: float = bounded(0.5, ge=0, le=100)  # segments drawn with weight count(first label)^-balance (0: uniform)
    # and count(activity)^-balance_activity where the corpus labels activities (walk, turn, sit, stand, climb, jump,
    # ...): walking does not drown the rest (0: off)
    balance_activity: float = bounded(0.7, ge=0, le=100)
    # an activity with fewer segments is weighted as if it had this many (6 run windows are not drawn as often as 300
    # walks)
    activity_floor: int = bounded(100, ge=1, le=1_000_000_000)
    lambda_pos: float = bounded(10.0, ge=0, le=1e9)  # joints recovered from x̂0 vs from x0 (m², root-relative)
    lambda_vel: float = bounded(100.0, ge=0, le=1e9)  # their per-frame velocities (m² per frame)
    lambda_fc: float = bounded(300.0, ge=0, le=1e9)  # foot velocity where the data's contact label is on (m² per frame)
    # network output: "x0" (MDM) or "skip" (x̂0 = √ᾱ x_t + √(1-ᾱ) F), see denoiser.py
    prediction: Literal["x0", "skip"] = "x0"
    # share of samples whose root velocities are given clean (0: no root conditioning)
    p_known: float = bounded(0.5, ge=0, le=1)
    # of the samples given their root velocities, the share that also get the root height
    p_known_height: float = bounded(0.5, ge=0, le=1)
    # share of samples whose whole root is also given over their first 1..start_frames frames: the state a motion
    # starts from (standing, seated, a window's seam), for a network that is to continue from it (0: off; 1,600 CPU
    # fine-tuning steps at 0.25 did not teach it, bench/RESULTS.md)
    p_known_start: float = bounded(0.0, ge=0, le=1)
    start_frames: int = bounded(20, ge=1, le=100_000)  # the longest such known start
    guide_at: float = 0.5  # the EMA at this fraction of the run is kept as autoguidance's weaker network (0: none)
    guide_weight: float = bounded(2.0, ge=1, le=1000)  # autoguidance weight stored with the checkpoint (1: off)
    # share of samples whose timestep is drawn from t >= HIGH_NOISE_FROM·T instead of all of [0, T): where a sample's
    # course is decided (when it sits, whether it rises), which the x̂0 weight min(SNR+1, γ) gives least (0: uniform
    # t)
    high_noise_share: float = bounded(0.0, ge=0, le=1)
    expert_from: float = 0.0  # train a high-noise expert: every timestep drawn from [expert_from·T, T), on --init's network (or its expert); the output keeps --init's networks below that and this one (no autoguidance, no classifier-free guidance) above it (TimestepExperts; 0: off, one network over all of [0, T))
    # x̂0-MSE weight min(SNR_t + 1, γ): 1 = MDM (uniform in t), inf = v-loss (EDM), 5 ~ Min-SNR-5
    loss_gamma: float = 5.0
    # matmuls in bfloat16 (torch.autocast): "auto" = where the CPU has bf16 units (AMX/AVX512-BF16), "on", "off"
    bf16: Literal["auto", "on", "off"] = "auto"
    # fine-tune: start from this mi_msdi checkpoint's weights, architecture and normalisation (none: from scratch)
    init: str | None = None
    # time budget: at the end of the warm-up the run measures its pace and cuts ``steps`` to what fits (0: none)
    minutes: float = bounded(55.0, ge=0, le=1e9)

    def __post_init__(self):
        try:
            check_ranges(self)  # the bounds beside the fields
        except ValueError as e:
            raise PriorError(f"train-prior: {e}") from None
        bad = []
        if self.prediction not in ("x0", "skip"):
            bad.append(f"prediction = {self.prediction!r}: expected x0 or skip")
        if not 0 <= self.guide_at < 1:
            bad.append(f"guide_at = {self.guide_at}: expected a fraction of the run in [0, 1) (0: no autoguidance)")
        if not self.loss_gamma >= 1:  # (inf: the v-loss)
            bad.append(f"loss_gamma = {self.loss_gamma}: expected >= 1")
        if not 0 <= self.expert_from < 1:
            bad.append(f"expert_from = {self.expert_from}: expected a fraction of the schedule in [0, 1) (0: off)")
        elif self.expert_from > 0 and not self.init:
            bad.append(
                f"expert_from = {self.expert_from}: a high-noise expert is fine-tuned from a trained prior; "
                "give --init CHECKPOINT (whose network keeps the lower timesteps)"
            )
        elif self.expert_from > 0 and self.high_noise_share > 0:
            bad.append(
                "expert_from and high_noise_share both set: an expert draws all its timesteps from "
                "[expert_from·T, T) already"
            )
        if self.bf16 not in ("auto", "on", "off"):
            bad.append(f"bf16 = {self.bf16!r}: expected auto, on or off")
        if bad:
            raise PriorError("train-prior: " + bad[0])


HIGH_NOISE_FROM = 0.6
"""Of the schedule: :attr:`TrainConfig.high_noise_share` draws timesteps from [0.6 T, T). Sampling
the shipped prior, classifier-free guidance on t <= 400, 600 or 700 only gave the same sit, stand,
climb and jump counts: the course of a motion is fixed above t = 700 (bench/RESULTS.md,
twenty-third session)."""

HOLD_FEET = 0.04
"""m: the foot hold (:mod:`mi_msdi.prior.contact`) that sampling with the root imposed uses
(``mi-msdi generate``): it plants the stance foot the imposed root would otherwise drag along
(OmniControl skating 0.41-0.49 -> 0.07-0.11 on straight lines at 0.6-1.5 m/s) and the step rate
then rises with the speed (bench/RESULTS.md, tenth session). :meth:`MotionPrior.sample` leaves it
off by default: the prior's own root and feet agree already (skating 0.19, the corpus' level) and
holding them slows its cadence (1.61 -> 1.22 steps/s); ``mi-msdi sample`` holds at this height
(:class:`SampleOptions`) unless given ``--hold-feet 0``."""


@dataclass
class SampleOptions:
    frames: int = bounded(80, ge=1, le=10_000)  # frames to sample (20 fps)
    steps: int = bounded(50, ge=1, le=1000)  # DDIM steps
    guidance: float = bounded(2.5, ge=0, le=50)  # classifier-free guidance scale (1: none)
    # classifier-free guidance only at timesteps <= this (of 0..999; guidance in a limited interval, Kynkäänniemi et
    # al. 2024): above it the course of the motion is decided, and guided there the prior sat from frame 0 (999: every
    # step)
    guidance_max_t: int = bounded(999, ge=0, le=999)
    seed: int = bounded(0, ge=0, le=MAX_SEED)  # seed of the sampling noise
    hold_feet: float = HOLD_FEET  # stances held, steps between them, at every step: feet lower than this (m) above standing or labelled in contact (0: off)

    def __post_init__(self):
        try:
            check_ranges(self)
            check_hold_height(self.hold_feet, "hold_feet")
        except ValueError as e:
            raise PriorError(f"sample: {e}") from None


def feature_stats(F: torch.Tensor, lengths: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and std per feature over the valid frames, with the std averaged within each group
    (root rotation velocity, root linear velocity, root height, positions, rotations, velocities,
    contacts) as HumanML3D's ``cal_mean_variance`` does; floored at 1e-3."""
    valid = torch.arange(F.shape[1])[None] < lengths[:, None]
    flat = F[valid].double()
    mean, std = flat.mean(0), flat.std(0)
    for g in (hml.ROOT_ROT_VEL, hml.ROOT_LIN_VEL, hml.ROOT_HEIGHT, hml.RIC, hml.ROT, hml.LOCAL_VEL, hml.CONTACTS):
        std[g] = std[g].mean()
    return mean.float(), std.clamp_min(1e-3).float()


def timestep_weight(schedule: Schedule, t: torch.Tensor, gamma: float) -> torch.Tensor:
    """Weight (B,) of the x̂0 MSE at timesteps ``t``: min(SNR_t + 1, γ), SNR = ᾱ/(1-ᾱ).

    γ = 1 is MDM's plain x̂0 loss. With the skip parameterisation the x̂0 error is √(1-ᾱ) times
    the network's, so a uniform x̂0 loss gives low-noise steps almost no gradient and the network
    never learns to remove the last noise (jittery samples); γ = ∞ weights every timestep alike in
    the network's own output (v-prediction's loss, EDM's λ), a finite γ caps the easy low-noise
    steps as Min-SNR-γ (Hang et al. 2023) does."""
    if gamma < 1:
        raise ValueError(f"loss_gamma = {gamma}: expected >= 1 (1 = uniform x̂0 MSE)")
    abar = schedule.alphas_cumprod.to(t.device)[t].float()
    return (1.0 / (1.0 - abar)).clamp(max=gamma)


def line_path(frames: int, speed: float, height: float = 0.93, ramp_s: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A straight walk from the origin along +Z facing +Z at ``speed`` m/s, accelerating over the
    first ``ramp_s`` seconds and stopping over the last: pelvis (N,3) and heading (N,)."""
    t = np.arange(frames) / FPS
    v = speed * np.clip(np.minimum(t, t[-1] - t) / ramp_s, 0, 1)
    z = np.concatenate([[0.0], np.cumsum((v[1:] + v[:-1]) / 2 / FPS)])
    return np.stack([np.zeros(frames), np.full(frames, height), z], 1), np.zeros(frames)


@dataclass
class RootControl:
    """What the plan prescribes for the root channels of the features: ``value`` (N,4) in feature
    units (angular velocity, linear velocity x z, height) and ``mask`` (N,4) in [0,1]."""

    value: torch.Tensor
    mask: torch.Tensor

    @classmethod
    def from_path(cls, pelvis, heading, height_known=None, height_pull: float = 0.0) -> "RootControl":
        """From a world path: pelvis (N,3), the body's facing ``heading`` (N,) in radians (0 faces
        +Z; the features' root frame is its smoothing, :func:`features.root_heading`), and where
        the height is prescribed (N,) bool (else free, or pulled toward the path's height with the
        soft inpainting weight ``height_pull`` in [0,1)). The features start at the path's first
        frame, so the control is independent of where the path is in the world; a motion sampled
        with it is placed facing ``start_heading(heading)``."""
        p = torch.as_tensor(np.asarray(pelvis), dtype=torch.float64)
        th = hml.root_heading(torch.as_tensor(np.asarray(heading), dtype=torch.float64))
        n = len(p)
        dth = hml._wrap(th[1:] - th[:-1])
        rv = -0.5 * dth
        step = p[1:] - p[:-1]
        R_inv = rotation_about_y(-th[1:])
        lv = (R_inv @ step[..., None])[..., 0][:, [0, 2]]
        ext = lambda v: torch.cat([v, v[-1:]]) if len(v) else torch.zeros(1, *v.shape[1:], dtype=v.dtype)  # noqa: E731
        value = torch.cat([ext(rv)[:, None], ext(lv), p[:, 1:2]], 1).float()[:n]
        mask = torch.ones(n, 4)
        if not 0.0 <= height_pull < 1.0:
            raise PriorError(f"height_pull {height_pull!r}: expected a weight in [0, 1)")
        known = (
            torch.zeros(n) if height_known is None else torch.as_tensor(np.asarray(height_known), dtype=torch.float32)
        )
        mask[:, 3] = torch.clamp(known, min=height_pull)
        return cls(value, mask)

    @staticmethod
    def start_heading(heading) -> float:
        """Where the features' root frame faces at the first frame of a path whose body faces
        ``heading`` (N,): the ``heading`` to place a motion sampled along it."""
        return float(hml.root_heading(torch.as_tensor(np.asarray(heading), dtype=torch.float64))[0])

    @classmethod
    def line(cls, frames: int, speed: float, height: float = 0.93, ramp_s: float = 1.0) -> "RootControl":
        """The root of :func:`line_path` (the speed-sweep benchmark's and tests' path)."""
        return cls.from_path(*line_path(frames, speed, height, ramp_s))

    def __len__(self) -> int:
        return len(self.value)

    def crop(self, a: int, b: int) -> "RootControl":
        return RootControl(self.value[a:b], self.mask[a:b])

    def scaled(self, s: float) -> "RootControl":
        """The same path for a skeleton ``s`` times the size (lengths times s)."""
        return RootControl(self.value * hml.length_scale(s)[hml.ROOT], self.mask)


@dataclass
class JointControl:
    """Known world positions of some joints (e.g. the feet of a footstep plan) as feature values to
    inpaint: ``value`` and ``mask`` (N,263) in feature units, covering the joints' root-relative
    positions, their velocities and, for foot joints, the contact labels. Relative to a root path
    (the plan's, so that it matches the :class:`RootControl` imposed with it)."""

    value: torch.Tensor
    mask: torch.Tensor

    @classmethod
    def from_world(cls, positions, joints: tuple[int, ...], weight, pelvis, heading) -> "JointControl":
        """positions (N,K,3) of ``joints`` (K indices into the 22), ``weight`` (N,K) in [0,1], the
        root path pelvis (N,3) and the body's facing ``heading`` (N,) in radians (the root frame
        is its smoothing, as in :meth:`RootControl.from_path`)."""
        P = torch.as_tensor(np.asarray(positions), dtype=torch.float64)
        w = torch.as_tensor(np.asarray(weight), dtype=torch.float32)
        root = torch.as_tensor(np.asarray(pelvis), dtype=torch.float64)
        R_inv = rotation_about_y(
            -hml.root_heading(torch.as_tensor(np.asarray(heading), dtype=torch.float64))
        )  # (N,3,3)
        n = len(P)
        value, mask = torch.zeros(n, hml.DIM), torch.zeros(n, hml.DIM)
        ric = hml.heading_frame_positions(P, root, R_inv)  # (N,K,3), as the features define them
        vel = hml._extend(hml.heading_frame_velocities(P, R_inv).flatten(1)).reshape(n, -1, 3)
        contact = hml._extend((((P[1:] - P[:-1]) ** 2).sum(-1) < hml.CONTACT_THRESHOLD).float())
        for k, j in enumerate(joints):
            if not 0 < j < hml.JOINTS:
                raise PriorError(f"joint control: joint index {j} is not one of 1..{hml.JOINTS - 1}")
            cols = [hml.RIC.start + 3 * (j - 1) + c for c in range(3)]
            value[:, cols], mask[:, cols] = ric[:, k].float(), w[:, k : k + 1]
            cols = [hml.LOCAL_VEL.start + 3 * j + c for c in range(3)]
            value[:, cols], mask[:, cols] = vel[:, k].float(), w[:, k : k + 1]
            if j in hml.FOOT_JOINTS:
                c = hml.CONTACTS.start + hml.FOOT_JOINTS.index(j)
                value[:, c], mask[:, c] = contact[:, k], w[:, k]
        return cls(value, mask)

    def __len__(self) -> int:
        return len(self.value)

    def crop(self, a: int, b: int) -> "JointControl":
        return JointControl(self.value[a:b], self.mask[a:b])

    def scaled(self, s: float) -> "JointControl":
        """The same positions for a skeleton ``s`` times the size (lengths times s)."""
        return JointControl(self.value * hml.length_scale(s), self.mask)


class MotionPrior:
    """A trained denoiser over normalised HumanML3D-layout features (:mod:`mi_msdi.body.features`).

    ``max_len`` is the longest sequence it was trained on; longer requests are sampled in
    overlapping windows (:meth:`sample_features`)."""

    layout = LAYOUT

    def __init__(
        self,
        model: MDM | Denoiser,
        mean: torch.Tensor,
        std: torch.Tensor,
        max_len: int,
        text_encoder: TextEncoder | None = None,
        info: dict | None = None,
        guide: Denoiser | None = None,
        guide_weight: float = 1.0,
        schedule: Schedule | None = None,
        expert: "Expert | None" = None,
    ):
        if model.cfg.nfeats != hml.DIM or mean.shape[-1] != hml.DIM:
            raise PriorError(
                f"the prior must use the {LAYOUT} feature layout ({hml.DIM} features), got {model.cfg.nfeats}"
            )
        self.schedule = schedule or Schedule.cosine(1000)
        if isinstance(model, MDM):
            model = Denoiser(model, self.schedule)
        self.model = model.eval()
        self.guide = guide.eval() if guide is not None else None  # autoguidance's weaker network
        self.guide_weight = float(guide_weight)
        self.mean, self.std = mean.float(), std.float()
        self.max_len = int(max_len)
        self._text = text_encoder
        self.info = info or {}
        if expert is not None and not 0 < expert.t_from < self.schedule.T:
            raise PriorError(
                f"high-noise expert from t = {expert.t_from}: expected a timestep in 1..{self.schedule.T - 1}"
            )
        self.expert = expert  # the network at t >= expert.t_from (:class:`TimestepExperts`), or none

    def _guided(self, model: Denoiser, guide: Denoiser | None) -> Denoiser | AutoGuided:
        if guide is None or self.guide_weight == 1.0:
            return model
        return AutoGuided(model, guide, self.guide_weight)

    @property
    def net(self) -> Denoiser | AutoGuided | TimestepExperts:
        """The denoiser sampling and MSDS use: the network, autoguided by ``guide`` with
        ``guide_weight`` when it has one (weight 1: the network alone); with a high-noise
        ``expert``, that one at t >= ``expert.t_from`` (autoguided by its own guide if it has one,
        under classifier-free guidance only if ``expert.guided``)."""
        low = self._guided(self.model, self.guide)
        if self.expert is None:
            return low
        return TimestepExperts(
            low, self._guided(self.expert.model, self.expert.guide), self.expert.t_from, self.expert.guided
        )

    @property
    def window(self) -> int:  # the crop length MSDS uses
        return self.max_len

    # -- text ------------------------------------------------------------------------------------
    @property
    def text_encoder(self) -> TextEncoder:
        if self._text is None:
            self._text = MiniLMEncoder()
        return self._text

    def embed(self, texts: list[str]) -> torch.Tensor:
        return self.text_encoder(texts)

    # -- normalisation ---------------------------------------------------------------------------
    def normalise(self, f: torch.Tensor) -> torch.Tensor:
        return (f - self.mean) / self.std

    def denormalise(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.std + self.mean

    def features(self, X: torch.Tensor, body) -> torch.Tensor:
        """Motion X (...,N,135) -> normalised features (...,N,263), differentiable."""
        return self.normalise(hml.motion_to_features(X, body))

    def decode(
        self, f: torch.Tensor, body, fit_iters: int = 60, heading: float = 0.0, origin=(0.0, 0.0)
    ) -> torch.Tensor:
        """Denormalised features (N,263) -> motion X (N,135) on ``body`` at ``origin`` facing
        ``heading`` (the inverse of :meth:`features`, up to the fit)."""
        return hml.features_to_motion(f, body, fit_iters=fit_iters, heading=heading, origin=origin)

    def skeleton_scale(self, body) -> float:
        """Size of the skeleton the features describe relative to ``body``'s: world paths and joint
        positions are scaled by it before they are imposed (1: the features are of the body)."""
        return 1.0

    # -- denoising -------------------------------------------------------------------------------
    def denoise(
        self,
        x_t: torch.Tensor,
        t: torch.Tensor,
        text_emb: torch.Tensor | None,
        guidance: float = 2.5,
        root: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """x0 prediction (normalised) for x_t (B,T,F) at timesteps t (B,). ``root`` = (value, known),
        both (B,T,4): clean root channels (normalised) given to a root-conditioned network where
        ``known`` is 1 (ignored by a network trained without them)."""
        net = self.net
        if root is not None and net.root_known:
            net = KnownRoot(net, *root)
        return guided_x0(net, x_t, t, text_emb, guidance)

    def foot_rest_heights(self, body) -> torch.Tensor:
        """Heights (4,) of the foot joints (``FOOT_JOINTS``) in feature units when ``body``
        stands on the floor: the soles on y = 0, as the corpus' features have them."""
        rest = body.rest_joints()[list(hml.FOOT_JOINTS), 1].detach().float() + body.floor_offset()
        return rest * self.skeleton_scale(body)

    def _sample_window(
        self,
        emb,
        frames,
        guidance,
        steps,
        eta,
        control,
        known,
        gen,
        joints=None,
        hold=None,
        stages=None,
        guidance_max_t=None,
    ):
        """One window (B,frames,F) normalised; ``known`` (value, mask) of full features to keep;
        ``hold`` a :class:`FootHold` applied to every step's x0 prediction; ``stages`` (first
        frame, text embedding (B,D)) pairs: each stage denoised with its own text
        (:mod:`mi_msdi.prior.stages`; ``emb`` is then unused)."""
        B = emb.shape[0]
        value = torch.zeros(B, frames, hml.DIM)
        mask = torch.zeros(B, frames, hml.DIM)
        if joints is not None:
            value, mask = value + joints.value, mask + joints.mask
        if control is not None:
            value[..., hml.ROOT] = control.value
            mask[..., hml.ROOT] = control.mask
        if known is not None:  # the values themselves where known (a soft mask weighs them; scaling them
            kv, km = known  # instead pulled the joints toward the root: a 0.4-m crouch at every seam)
            value = torch.where(km > 0, kv, value)
            mask = torch.maximum(mask, km)
        inpaint = Inpaint(self.normalise(value) * (mask > 0), mask) if mask.any() else None
        base = self.net
        told = control is not None and base.root_known  # the network is told the plan's root
        root_value = inpaint.value[..., hml.ROOT] if told else None
        root_known = (mask[..., hml.ROOT] > 0.5).float() if told else None

        def net_for(a, b):
            return KnownRoot(base, root_value[:, a:b], root_known[:, a:b]) if told else base

        net = net_for(0, frames)
        if stages:
            windows, margin = stage_windows([k for k, _ in stages], frames, self.max_len)
            net = StagedDenoiser(net_for, windows, [e for _, e in stages], frames, guidance, margin, guidance_max_t)
            emb, guidance, guidance_max_t = None, 1.0, None
        project = (lambda x0, t: self.normalise(hold(self.denormalise(x0), t))) if hold is not None else None
        return sample(
            net,
            self.schedule,
            (B, frames, hml.DIM),
            emb,
            guidance=guidance,
            steps=steps,
            eta=eta,
            inpaint=inpaint,
            generator=gen,
            project=project,
            guidance_max_t=guidance_max_t,
        )

    def sample_features(
        self,
        text: str | list[str],
        frames: int | None = None,
        n: int = 1,
        guidance: float = SampleOptions.guidance,
        steps: int = SampleOptions.steps,
        eta: float = 0.0,
        control: RootControl | None = None,
        seed: int | None = 0,
        overlap: int = 40,
        joints: JointControl | None = None,
        hold: FootHold | None = None,
        stages: list[tuple[int, str]] | None = None,
        guidance_max_t: int | None = None,
    ) -> torch.Tensor:
        """Sample n feature sequences (n,frames,263), denormalised. ``control`` imposes the root
        channels, ``joints`` the channels of some joints (e.g. planned feet), by inpainting at every
        step; ``hold`` keeps the feet in contact still at every step (:mod:`mi_msdi.prior.contact`).
        Sequences longer than ``max_len`` are sampled in windows of ``max_len`` that overlap by
        ``overlap`` frames: each window keeps the overlap of the one before as known features
        (outpainting) and the two are cross-faded there. ``stages`` [(first frame, text), ...]
        (the first at frame 0) replace ``text``: each stage is denoised with its own text in
        windows of at most ``max_len`` that are blended at every step (:mod:`.stages`), for any
        length. ``guidance_max_t``: classifier-free guidance only at timesteps <= it (None: all)."""
        frames = frames or min(self.max_len, 120)
        if control is not None and len(control) != frames:
            raise PriorError(f"root control covers {len(control)} frames, expected {frames}")
        if joints is not None and len(joints) != frames:
            raise PriorError(f"joint control covers {len(joints)} frames, expected {frames}")
        texts = [text] * n if isinstance(text, str) else list(text)
        emb = self.embed(texts)
        gen = torch.Generator().manual_seed(seed) if seed is not None else None
        if stages and len(stages) > 1:
            staged = [(int(k), self.embed([t] * len(texts))) for k, t in stages]
            out = self.denormalise(
                self._sample_window(
                    emb, frames, guidance, steps, eta, control, None, gen, joints, hold, staged, guidance_max_t
                )
            )
            out[..., hml.CONTACTS] = (out[..., hml.CONTACTS] > 0.5).float()
            return out
        W = self.max_len
        if frames <= W:
            return self.denormalise(
                self._sample_window(
                    emb, frames, guidance, steps, eta, control, None, gen, joints, hold, guidance_max_t=guidance_max_t
                )
            )
        if not 0 < overlap < W // 2:
            raise PriorError(f"overlap {overlap} must be in (0, {W // 2})")
        out = torch.zeros(len(texts), frames, hml.DIM)
        start = 0
        while True:
            stop = min(start + W, frames)
            a = stop - W  # windows are always full length; the last one ends at the end
            ctrl = control.crop(a, stop) if control is not None else None
            jc = joints.crop(a, stop) if joints is not None else None
            known = None
            if start > 0:
                kv = torch.zeros(len(texts), W, hml.DIM)
                km = torch.zeros(len(texts), W, hml.DIM)
                have = start + overlap - a  # frames of this window already sampled
                kv[:, :have] = out[:, a : start + overlap]
                km[:, :have] = 1.0  # kept exactly before the overlap, released gradually across it
                km[:, have - overlap : have] = torch.linspace(1, 0, overlap + 2)[1:-1][None, :, None]
                known = (kv, km)
            win = self.denormalise(
                self._sample_window(
                    emb, W, guidance, steps, eta, ctrl, known, gen, jc, hold, guidance_max_t=guidance_max_t
                )
            )
            if start == 0:
                out[:, :stop] = win
            else:
                lo = start  # cross-fade over [start, start + overlap)
                ramp = torch.linspace(0, 1, overlap + 2)[1:-1][None, :, None]
                out[:, lo : lo + overlap] = (1 - ramp) * out[:, lo : lo + overlap] + ramp * win[
                    :, lo - a : lo - a + overlap
                ]
                out[:, lo + overlap : stop] = win[:, lo + overlap - a :]
            if stop == frames:
                break
            start = stop - overlap
        out[..., hml.CONTACTS] = (out[..., hml.CONTACTS] > 0.5).float()
        return out

    def sample(
        self,
        text: str | list[str],
        frames: int | None = None,
        n: int = 1,
        guidance: float = SampleOptions.guidance,
        steps: int = SampleOptions.steps,
        control: RootControl | None = None,
        seed: int | None = 0,
        body=None,
        heading: float = 0.0,
        origin=(0.0, 0.0),
        fit_iters: int = 60,
        joints: JointControl | None = None,
        hold_feet: float = 0.0,
        stages: list[tuple[int, str]] | None = None,
        guidance_max_t: int | None = None,
    ) -> torch.Tensor:
        """Sample n motions X (n,frames,135) on ``body`` (default: the embedded mannequin),
        starting at ``origin`` (x, z) facing ``heading``; feet lower than ``hold_feet`` (m) above
        their standing height, or labelled in contact, are held still at every step (0: off);
        ``stages`` and ``guidance_max_t`` (classifier-free guidance only at timesteps <= it) as
        :meth:`sample_features`."""
        from ..body.models import MannequinBody

        body = body or MannequinBody()
        hold = FootHold(hold_feet, self.foot_rest_heights(body)) if hold_feet > 0 else None
        s = self.skeleton_scale(body)
        if s != 1.0:
            control = control.scaled(s) if control is not None else None
            joints = joints.scaled(s) if joints is not None else None
        f = self.sample_features(
            text,
            frames,
            n,
            guidance,
            steps,
            control=control,
            seed=seed,
            joints=joints,
            hold=hold,
            stages=stages,
            guidance_max_t=guidance_max_t,
        )
        return torch.stack([self.decode(fi, body, fit_iters=fit_iters, heading=heading, origin=origin) for fi in f])

    # -- files -----------------------------------------------------------------------------------
    def save(self, path: str) -> None:
        from ..io import atomic_write_bytes

        buf = io.BytesIO()
        ck = {
            "format": FORMAT,
            "layout": LAYOUT,
            **_pack(self.model),
            "mean": self.mean,
            "std": self.std,
            "max_len": self.max_len,
            "fps": FPS,
            "text_encoder": getattr(self._text, "name", "all-MiniLM-L6-v2"),
            "info": self.info,
        }
        if self.guide is not None:
            ck["guide"], ck["guide_weight"] = _pack(self.guide), self.guide_weight
        if self.expert is not None:
            e = self.expert
            ck["expert"] = {
                "t_from": e.t_from,
                "net": _pack(e.model),
                "guide": _pack(e.guide) if e.guide else None,
                "guided": e.guided,
            }
        torch.save(ck, buf)
        atomic_write_bytes(path, buf.getvalue())

    @classmethod
    def load(
        cls, path: str | None = None, text_encoder: TextEncoder | None = None, guide_weight: float | None = None
    ) -> "MotionPrior":
        """``guide_weight`` overrides the checkpoint's autoguidance weight (1: no autoguidance)."""
        path = path or default_checkpoint()
        if not os.path.isfile(path):
            raise PriorError(
                f"{path}: prior checkpoint not found; train one with `mi-msdi train-prior` or "
                f"reinstall mi_msdi (it ships mi_msdi/data/prior.pt)"
            )
        from ..safeload import UnsafeFileError, load_torch

        try:
            ck = load_torch(path, "prior checkpoint")
        except UnsafeFileError as e:
            raise PriorError(str(e)) from None
        if isinstance(ck, dict) and ck.get("format") == "mi_msdi-prior-1":
            raise PriorError(
                f"{path}: a prior of the old X135 layout (mi_msdi <= 0.1); this version needs the "
                f"{LAYOUT} feature layout: retrain it with `mi-msdi build-corpus && mi-msdi train-prior`"
            )
        if not isinstance(ck, dict) or ck.get("format") != FORMAT:
            raise PriorError(
                f"{path}: not an mi_msdi prior checkpoint (an official MDM checkpoint needs the "
                f"args.json its trainer wrote beside it)"
            )
        net = _unpack(ck, path)
        mean, std, max_len = _statistics(ck, path)
        guide = _unpack(ck["guide"], f"{path} (its autoguidance network)") if ck.get("guide") else None
        weight = ck.get("guide_weight", 1.0) if guide_weight is None else guide_weight
        if (
            isinstance(weight, bool)
            or not isinstance(weight, (int, float))
            or not math.isfinite(weight)
            or weight < 1.0
        ):
            raise PriorError(f"{path}: guide_weight = {weight!r}: expected a finite value >= 1 (1 = no autoguidance)")
        info = ck.get("info", {})
        return cls(
            net,
            mean,
            std,
            max_len,
            text_encoder,
            info if isinstance(info, dict) else {},
            guide,
            weight,
            expert=_unpack_expert(ck.get("expert"), path, net),
        )


@dataclass
class Expert:
    """A high-noise expert denoiser (:class:`~mi_msdi.prior.denoiser.TimestepExperts`): ``model``
    at timesteps ``t >= t_from``, autoguided by its own ``guide`` (the prior's ``guide_weight``),
    under classifier-free guidance only if ``guided``."""

    t_from: int
    model: Denoiser
    guide: Denoiser | None = None
    guided: bool = False


def _unpack_expert(ck, where: str, net: Denoiser) -> Expert | None:
    """A checkpoint's ``expert`` entry (none: no expert), checked against the main network."""
    if ck is None:
        return None
    t_from = ck.get("t_from") if isinstance(ck, dict) else None
    if isinstance(t_from, bool) or not isinstance(t_from, int) or not 0 < t_from < 1000 or "net" not in ck:
        raise PriorError(
            f"{where}: its 'expert' entry must hold 't_from' (a timestep in 1..999) and 'net'; "
            f"got {sorted(ck) if isinstance(ck, dict) else type(ck).__name__}"
        )
    model = _unpack(ck["net"], f"{where} (its high-noise expert)")
    guide = _unpack(ck["guide"], f"{where} (its high-noise expert's guide)") if ck.get("guide") else None
    if model.root_known != net.root_known:
        raise PriorError(
            f"{where}: its high-noise expert's root conditioning ({model.root_known}) differs from the "
            f"network's ({net.root_known})"
        )
    guided = ck.get("guided", False)
    if not isinstance(guided, bool):
        raise PriorError(f"{where}: its expert's 'guided' = {guided!r}: expected true or false")
    return Expert(t_from, model, guide, guided)


def _statistics(ck: dict, where: str) -> tuple[torch.Tensor, torch.Tensor, int]:
    """A checkpoint's normalisation (mean, std: (263,) finite, std > 0) and ``max_len``, checked."""
    out = []
    for key in ("mean", "std"):
        v = ck.get(key)
        if not isinstance(v, torch.Tensor) or tuple(v.shape) != (hml.DIM,):
            shape = tuple(v.shape) if isinstance(v, torch.Tensor) else type(v).__name__
            raise PriorError(
                f"{where}: '{key}' must be a tensor of {hml.DIM} values (the {LAYOUT} layout), got {shape}"
            )
        v = v.float()
        if not torch.isfinite(v).all() or key == "std" and not (v > 0).all():
            raise PriorError(
                f"{where}: '{key}' holds {'non-finite' if not torch.isfinite(v).all() else 'non-positive'}"
                f" values; the checkpoint is damaged: retrain or restore it"
            )
        out.append(v)
    max_len = ck.get("max_len")
    if isinstance(max_len, bool) or not isinstance(max_len, int) or not 1 <= max_len <= 10_000:
        raise PriorError(f"{where}: 'max_len' = {max_len!r}: expected a frame count between 1 and 10000")
    return out[0], out[1], max_len


def _pack(net: Denoiser) -> dict:
    """A denoiser's config and weights (fp16, positional tables dropped) for a checkpoint."""
    half = lambda sd: {
        k: v.half() if v.is_floating_point() else v
        for k, v in sd.items()  # noqa: E731
        if k not in ("sequence_pos_encoder.pe", "embed_timestep.sequence_pos_encoder.pe")
    }
    return {
        "config": net.cfg.to_dict(),
        "state_dict": half(net.mdm.state_dict()),
        "prediction": net.prediction,
        "known_embed": half(net.known_embed.state_dict()) if net.root_known else None,
    }


def _unpack(ck: dict, where: str) -> Denoiser:
    """The inverse of :func:`_pack`, with the layout checked; errors name ``where``."""
    cfg, sd = (ck.get("config"), ck.get("state_dict")) if isinstance(ck, dict) else (None, None)
    nfeats = cfg.get("nfeats") if isinstance(cfg, dict) else None
    if isinstance(ck, dict) and (ck.get("layout", LAYOUT) != LAYOUT or nfeats not in (None, hml.DIM)):
        raise PriorError(
            f"{where}: feature layout {ck.get('layout')!r} with {nfeats} features; expected {LAYOUT} ({hml.DIM})"
        )
    if (
        not isinstance(cfg, dict)
        or not isinstance(sd, dict)
        or nfeats != hml.DIM
        or not all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in sd.items())
    ):
        raise PriorError(
            f"{where}: not an mi_msdi prior checkpoint (needs a 'config' dict for {hml.DIM} features "
            f"and a 'state_dict' of tensors); train one with `mi-msdi train-prior`"
        )
    try:
        model = MDM(MDMConfig(**cfg))
    except (TypeError, ValueError) as e:
        raise PriorError(f"{where}: its 'config' is not an MDM configuration ({e})") from None
    try:
        missing, unexpected = model.load_state_dict({k: v.float() for k, v in sd.items()}, strict=False)
    except RuntimeError as e:
        lines = [ln.strip() for ln in str(e).splitlines() if "size mismatch" in ln]
        raise PriorError(f"{where}: checkpoint does not match its config ({(lines or [str(e)])[0][:200]})") from None
    missing = [k for k in missing if not k.endswith(".pe")]
    if missing or unexpected:
        raise PriorError(
            f"{where}: checkpoint does not match its config (missing {missing[:3]}, unexpected {unexpected[:3]})"
        )
    known = ck.get("known_embed")
    try:
        net = Denoiser(model, Schedule.cosine(1000), ck.get("prediction", "x0"), root_known=known is not None)
    except ValueError as e:
        raise PriorError(f"{where}: {e}") from None
    if known is not None:
        try:
            net.known_embed.load_state_dict({k: v.float() for k, v in known.items()})
        except (RuntimeError, AttributeError) as e:
            raise PriorError(
                f"{where}: its 'known_embed' does not match the model ({str(e).splitlines()[0][:200]})"
            ) from None
    return net.eval()


# ---------------------------------------------------------------------------------------------
# training
# ---------------------------------------------------------------------------------------------


def use_bf16(setting: str) -> bool:
    """Whether training autocasts to bfloat16: on CPUs with bf16 units (AMX, AVX512-BF16) the
    transformer's matmuls run ~6x faster and a training step ~1.3x (MODEL_CARD.md); elsewhere
    bf16 is emulated and slower, so "auto" keeps float32 there."""
    if setting == "auto":
        return bool(torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported())
    return setting == "on"


def fit_budget(cfg: TrainConfig, done: int, seconds: float) -> TrainConfig:
    """``cfg`` with ``steps`` cut to what fits in ``cfg.minutes`` at the pace of the first ``done``
    steps (``seconds``), never below the warm-up; unchanged without a budget or when all fit. The
    cut makes a run depend on the machine's speed: ``--steps N --minutes 0`` repeats it exactly
    (the shipped recipe's 10,000 steps took 52 min on one day and 84 on another, when the host
    stole the CPU)."""
    if not cfg.minutes or done <= 0:
        return cfg
    fit = int(cfg.minutes * 60 / (seconds / done))
    return cfg if fit >= cfg.steps else replace(cfg, steps=max(cfg.warmup + 1, done + 1, fit))


def _guide_step(cfg: TrainConfig) -> int:
    """The step after which the EMA is kept as autoguidance's weaker network (-1: none)."""
    return round(cfg.guide_at * cfg.steps) if cfg.guide_at > 0 else -1


def _lr_at(step: int, cfg: TrainConfig) -> float:
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    p = (step - cfg.warmup) / max(1, cfg.steps - cfg.warmup)
    return cfg.lr * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * p)))


def draw_weights(texts: list[list[str]], activities: list[str] | None, cfg: TrainConfig) -> torch.Tensor:
    """Relative chance (N,) float64 of drawing each training segment: count(its first caption)^-balance
    times, where the corpus labels activities, max(count(its activity), activity_floor)^-balance_activity."""
    first = [ts[0] for ts in texts]
    freq = {t: first.count(t) for t in set(first)}
    weights = torch.tensor([freq[t] ** -cfg.balance for t in first], dtype=torch.float64)
    if activities is not None and cfg.balance_activity > 0:
        count = {a: activities.count(a) for a in set(activities)}
        weights *= torch.tensor(
            [max(count[a], cfg.activity_floor) ** -cfg.balance_activity for a in activities], dtype=torch.float64
        )
    return weights


def geometric_losses(
    pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor, mean: torch.Tensor, std: torch.Tensor
) -> dict[str, torch.Tensor]:
    """MDM's geometric losses on the joints recovered from normalised features (B,T,F), over the
    valid frames (B,T): root-relative positions, per-frame velocities, and foot velocity where the
    data's contact label is on (the term that ties the legs to the root's motion)."""
    fp, ft = pred * std + mean, target * std + mean
    Jp, Jt = hml.recover_joints(fp), hml.recover_joints(ft)
    rel = lambda J: J - J[..., :1, :] * torch.tensor([1.0, 0.0, 1.0])  # noqa: E731
    w = valid.float()
    pos = (((rel(Jp) - rel(Jt)) ** 2).sum(-1).mean(-1) * w).sum() / w.sum().clamp_min(1)
    w1 = (valid[:, 1:] & valid[:, :-1]).float()
    vp, vt = Jp[:, 1:] - Jp[:, :-1], Jt[:, 1:] - Jt[:, :-1]
    vel = (((vp - vt) ** 2).sum(-1).mean(-1) * w1).sum() / w1.sum().clamp_min(1)
    contact = (ft[:, :-1, hml.CONTACTS] > 0.5).float() * w1[..., None]
    foot = (vp[:, :, list(hml.FOOT_JOINTS)] ** 2).sum(-1)
    fc = (foot * contact).sum() / contact.sum().clamp_min(1)
    return {"pos": pos, "vel": vel, "fc": fc}


# The recipe's size. No dropout: at this budget the network underfits (its x̂0 cannot even copy a
# clean input, MODEL_CARD.md), and without it PyTorch's fused attention path is taken (faster).
SHIPPED_MODEL = MDMConfig(nfeats=hml.DIM, latent_dim=256, ff_size=512, num_layers=4, num_heads=4, dropout=0.0)


def train_prior(
    corpus: str,
    out: str,
    model_cfg: MDMConfig | None = None,
    cfg: TrainConfig | None = None,
    text_encoder: TextEncoder | None = None,
    progress: bool = True,
    log=print,
    checkpoint_every: int = 500,
) -> MotionPrior:
    """Train on a corpus built by :mod:`mi_msdi.corpus.build`; deterministic for a seed (on CPU,
    single thread count). Writes ``out`` (EMA weights) and ``out + '.log.json'``; resumes from
    ``out + '.resume'`` when it exists."""
    import json

    cfg = cfg or TrainConfig()
    model_cfg = model_cfg or SHIPPED_MODEL
    if model_cfg.nfeats != hml.DIM:
        raise PriorError(f"MDMConfig.nfeats = {model_cfg.nfeats}: the prior uses the {LAYOUT} layout")
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    d = np.load(corpus)
    if "F" not in d or str(d.get("layout", "")) != LAYOUT:
        raise PriorError(
            f"{corpus}: not a {LAYOUT} feature corpus (an old X-window corpus?); rebuild it with `mi-msdi build-corpus`"
        )
    train = ~d["holdout"]
    F = torch.from_numpy(d["F"][train])  # (M,Tmax,263)
    lengths = torch.from_numpy(d["lengths"][train]).long()
    texts = [t.split("|") for t in d["texts"][train]]
    max_len = int(d["max_len"])
    start_from = MotionPrior.load(cfg.init, text_encoder=text_encoder) if cfg.init else None
    if start_from is not None:  # fine-tuning: the network sees the features as it was trained to
        if int(start_from.max_len) != max_len:
            raise PriorError(
                f"train-prior --init {cfg.init}: trained for {start_from.max_len} frames, the corpus has {max_len}"
            )
        mean, std, model_cfg = start_from.mean.float(), start_from.std.float(), start_from.model.cfg
    else:
        mean, std = feature_stats(F, lengths)
    vocab = sorted({p for ts in texts for p in ts})
    enc = text_encoder or MiniLMEncoder()
    table = enc(vocab)
    vocab_idx = {p: i for i, p in enumerate(vocab)}
    choices = [[vocab_idx[p] for p in ts] for ts in texts]
    sched = Schedule.cosine(1000)
    model = Denoiser(MDM(model_cfg), sched, cfg.prediction, root_known=cfg.p_known > 0)
    expert_from = int(round(cfg.expert_from * sched.T)) if cfg.expert_from > 0 else 0
    if start_from is not None:
        src = start_from.expert.model if expert_from and start_from.expert is not None else start_from.model
        if (src.prediction, src.root_known) != (model.prediction, model.root_known):
            raise PriorError(
                f"train-prior --init {cfg.init}: its prediction {src.prediction!r} / root conditioning "
                f"{src.root_known} differ from --prediction {cfg.prediction} / --p-known {cfg.p_known}"
            )
        model.load_state_dict(src.state_dict())
    ema = copy.deepcopy(model).eval()
    for p in ema.parameters():
        p.requires_grad_(False)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    gen = torch.Generator().manual_seed(cfg.seed)
    start, history, guide = 0, [], None
    guide_step = _guide_step(cfg)
    resume = out + ".resume"
    if os.path.isfile(resume):
        from ..safeload import load_torch

        st = load_torch(resume, "training checkpoint (train-prior's .resume)")
        model.load_state_dict(st["model"])
        ema.load_state_dict(st["ema"])
        opt.load_state_dict(st["opt"])
        gen.set_state(st["gen"])
        torch.set_rng_state(st["torch_rng"])
        start, history = st["step"], st["history"]
        cfg = replace(cfg, steps=st.get("steps", cfg.steps))  # as cut by the time budget
        guide_step = _guide_step(cfg)
        if st.get("guide") is not None:
            guide = copy.deepcopy(ema)
            guide.load_state_dict(st["guide"])
        log(f"train-prior: resuming at step {start}")
    xn = (F - mean) / std
    bf16 = use_bf16(cfg.bf16)
    bar = progress_bar(cfg.steps, "train-prior", "step", initial=start, enabled=progress)
    t0, running = time.time(), None
    model.train()
    whole = torch.from_numpy(d["whole"][train]) if "whole" in d else torch.zeros(len(texts), dtype=torch.bool)
    acts = list(d["activity"][train]) if "activity" in d else None
    weights = draw_weights(texts, acts, cfg)
    if acts is not None and cfg.balance_activity > 0:
        log(
            "train-prior: draws per activity "
            + ", ".join(
                f"{a} {float(weights[[i for i, x in enumerate(acts) if x == a]].sum() / weights.sum()):.0%}"
                for a in sorted(set(acts))
            )
        )
    for step in range(start, cfg.steps):
        if step >= cfg.steps:  # cut by the time budget
            break
        short = bool(torch.rand(1, generator=gen) < cfg.short_share)
        hi = min(cfg.short_len, max_len) if short else max_len
        L = int(torch.randint(cfg.min_len, hi + 1, (1,), generator=gen))
        idx = torch.multinomial(weights, cfg.batch, replacement=True, generator=gen)
        if whole[idx].any():  # a whole action (a sit-down, a climb) is seen from its start to its end
            L = max(L, int(lengths[idx][whole[idx]].max()))
        room = (lengths[idx] - L).clamp_min(0)
        offs = (torch.rand(cfg.batch, generator=gen) * (room + 1).float()).long().clamp(max=room)
        offs = torch.where(whole[idx], 0, offs)
        rows = offs[:, None] + torch.arange(L)[None]
        x0 = xn[idx[:, None], rows.clamp(max=max_len - 1)]
        valid = rows < lengths[idx][:, None]
        pick = [choices[i][int(torch.randint(0, len(choices[i]), (1,), generator=gen))] for i in idx.tolist()]
        emb = table[pick]
        t = torch.randint(expert_from, sched.T, (cfg.batch,), generator=gen)
        if cfg.high_noise_share > 0:  # drawn only when asked: runs without it keep their random stream
            high = torch.rand(cfg.batch, generator=gen) < cfg.high_noise_share
            t = torch.where(
                high, torch.randint(int(HIGH_NOISE_FROM * sched.T), sched.T, (cfg.batch,), generator=gen), t
            )
        noise = torch.randn(x0.shape, generator=gen)
        x_t = sched.q_sample(x0, t, noise)
        known = None
        if model.root_known:  # root velocities (and sometimes the height) given clean, as a plan gives them
            vel = (torch.rand(cfg.batch, generator=gen) < cfg.p_known).float()
            height = vel * (torch.rand(cfg.batch, generator=gen) < cfg.p_known_height).float()
            known = torch.stack([vel, vel, vel, height], 1)[:, None, :].expand(-1, L, -1)
            if cfg.p_known_start > 0:  # the first frames' root given: where the motion starts from
                first = (torch.rand(cfg.batch, generator=gen) < cfg.p_known_start).float()
                span = torch.randint(1, cfg.start_frames + 1, (cfg.batch,), generator=gen)
                prefix = first[:, None] * (torch.arange(L)[None] < span[:, None]).float()
                known = torch.maximum(known, prefix[..., None])
            x_t = impose_known(x_t, x0[..., hml.ROOT], known)
        # the unfused attention: its backward is faster on CPU than the fused kernel's at <= 100 frames
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16), sdpa_kernel(SDPBackend.MATH):
            pred = model(x_t, t, emb, pad_mask=~valid, known=known).float()
        w = valid.float()[..., None]
        wt = timestep_weight(sched, t, cfg.loss_gamma)[:, None, None]
        mse = (((pred - x0) ** 2) * w * wt).sum() / (w.sum() * x0.shape[-1])
        geo = geometric_losses(pred, x0, valid, mean, std)
        loss = mse + cfg.lambda_pos * geo["pos"] + cfg.lambda_vel * geo["vel"] + cfg.lambda_fc * geo["fc"]
        for g in opt.param_groups:
            g["lr"] = _lr_at(step, cfg)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        opt.step()
        decay = min(cfg.ema, (1 + step) / (10 + step))  # warm-up: early weights leave the average fast
        with torch.no_grad():
            for pe, pm in zip(ema.parameters(), model.parameters()):
                pe.mul_(decay).add_(pm.detach(), alpha=1 - decay)
        if step + 1 == cfg.warmup and start < cfg.warmup:  # the pace is known: fit the run into the budget
            cut = fit_budget(cfg, step + 1 - start, time.time() - t0)
            if cut.steps != cfg.steps:
                log(
                    f"train-prior: {(time.time() - t0) / (step + 1 - start):.3f} s a step: {cut.steps} of {cfg.steps} "
                    f"steps fit in --minutes {cfg.minutes:g} (--steps {cut.steps} --minutes 0 repeats this run)"
                )
                cfg = cut
                guide_step = _guide_step(cfg)
                bar.total = cfg.steps
                bar.refresh()
        if step + 1 == guide_step:
            guide = copy.deepcopy(ema)  # the same network, less trained: autoguidance's "bad" version
        terms = {"loss": loss.item(), "mse": mse.item(), **{k: v.item() for k, v in geo.items()}}
        running = terms if running is None else {k: 0.98 * running[k] + 0.02 * v for k, v in terms.items()}
        bar.update()
        bar.set_postfix(loss=f"{running['loss']:.4f}", mse=f"{running['mse']:.4f}")
        if (step + 1) % cfg.log_every == 0:
            history.append({"step": step + 1, **running, "seconds": time.time() - t0})
            if not progress:
                log(f"train-prior: step {step + 1}/{cfg.steps} " + " ".join(f"{k} {v:.4g}" for k, v in running.items()))
        if checkpoint_every and (step + 1) % checkpoint_every == 0 and step + 1 < cfg.steps:
            buf = io.BytesIO()
            torch.save(
                {
                    "model": model.state_dict(),
                    "ema": ema.state_dict(),
                    "opt": opt.state_dict(),
                    "gen": gen.get_state(),
                    "torch_rng": torch.get_rng_state(),
                    "step": step + 1,
                    "steps": cfg.steps,
                    "history": history,
                    "guide": guide.state_dict() if guide is not None else None,
                },
                buf,
            )
            from ..io import atomic_write_bytes

            atomic_write_bytes(resume, buf.getvalue())
    bar.close()
    info = {
        "corpus": os.path.basename(corpus),
        "train_segments": int(len(F)),
        "train_frames": int(lengths.sum()),
        "init": os.path.basename(cfg.init) if cfg.init else None,
        "steps": cfg.steps,
        "train": asdict(cfg),
        "history": history,
        "final_loss": running,
        "text_vocab": len(vocab),
        "layout": LAYOUT,
        "bf16_used": bf16,
        "seconds": time.time() - t0,
    }
    if expert_from:  # the init's network below the expert's range, this run's above it
        # no guide of its own: with one (the EMA at half the run) the samples were less diverse
        # and further from the real sits and jumps (MODEL_CARD.md)
        prior = MotionPrior(
            start_from.model,
            mean,
            std,
            max_len,
            enc,
            info,
            start_from.guide,
            start_from.guide_weight,
            expert=Expert(expert_from, ema),
        )
        info["expert_from_t"] = expert_from
    else:
        prior = MotionPrior(
            ema,
            mean,
            std,
            max_len,
            enc,
            info,
            guide,
            cfg.guide_weight if guide is not None else 1.0,
            expert=start_from.expert if start_from is not None else None,
        )
    prior.save(out)
    with open(out + ".log.json", "w") as f:
        json.dump(info, f, indent=1)
    if os.path.isfile(resume):
        os.unlink(resume)
    log(f"train-prior: {cfg.steps} steps, final loss {running['loss']:.4f} -> {out}")
    return prior
