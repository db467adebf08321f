"""The network the prior samples with: MDM plus its output parameterisation and, optionally,
root channels given to it clean.

=================  ==========================================================================
``prediction``     ``"x0"`` (MDM): x̂0 = F(x_t, t, c).
                   ``"skip"``: x̂0 = √ᾱ_t x_t + √(1−ᾱ_t) F(x_t, t, c) — EDM's preconditioning
                   with σ_data = 1, which in the variance-preserving form is v-prediction
                   (F = −v; Salimans & Ho 2022). The identity is free at low noise, so the
                   network only learns the correction and an undertrained one does not pull the
                   motion toward the data mean at every sampling step.
``root_known``     the network also takes ``known`` (B,T,4) in {0,1}: which root channels
                   (angular velocity, linear velocity x/z, height) are clean in x_t — the
                   plan's. A learned embedding of that mask is added to the frame tokens
                   (imputation training as CondMDI, Cohan et al. 2024), so the legs are
                   denoised *given* the root's speed and turning instead of only being
                   inpainted after the fact.
=================  ==========================================================================

:class:`AutoGuided` combines two of them as autoguidance (Karras et al. 2024): the prior guided
away from a weaker, shorter-trained version of itself, which cancels what the two get wrong alike
(here: the pull toward the data mean that shrinks the leg swing at every sampling step).

Shapes: B batch, T frames, F = 263 features (normalised), D latent.
"""

from __future__ import annotations

import torch
from torch import nn

from ..body import features as hml
from .diffusion import Schedule
from .model import MDM

PREDICTIONS = ("x0", "skip")
ROOT_CHANNELS = hml.ROOT.stop - hml.ROOT.start  # 4


class Denoiser(nn.Module):
    """``forward(x_t, t, text, uncond=None, pad_mask=None, known=None) -> x̂0`` (B,T,F).

    With ``known`` the root channels of ``x_t`` where ``known`` is 1 are taken to be clean
    values (the caller puts them there, :func:`impose_known`)."""

    def __init__(self, mdm: MDM, schedule: Schedule, prediction: str = "x0", root_known: bool = False):
        super().__init__()
        if prediction not in PREDICTIONS:
            raise ValueError(f"prediction {prediction!r}: expected one of {PREDICTIONS}")
        self.mdm = mdm
        self.prediction = prediction
        self.register_buffer("abar", schedule.alphas_cumprod.float(), persistent=False)
        self.known_embed = nn.Linear(ROOT_CHANNELS, mdm.cfg.latent_dim, bias=False) if root_known else None
        if self.known_embed is not None:
            nn.init.zeros_(self.known_embed.weight)  # starts as plain MDM

    @property
    def cfg(self):
        return self.mdm.cfg

    @property
    def root_known(self) -> bool:
        return self.known_embed is not None

    def forward(
        self,
        x_t: torch.Tensor,
        t: torch.Tensor,
        text: torch.Tensor | None = None,
        uncond: torch.Tensor | None = None,
        pad_mask: torch.Tensor | None = None,
        known: torch.Tensor | None = None,
    ) -> torch.Tensor:
        bias = None
        if known is not None and self.known_embed is not None:
            bias = self.known_embed(known.to(x_t.dtype))  # (B,T,D)
        out = self.mdm(x_t, t, text, uncond, pad_mask=pad_mask, token_bias=bias)
        if self.prediction == "x0":
            return out
        a = self.abar[t][:, None, None]
        return a.sqrt() * x_t + (1 - a).sqrt() * out


def impose_known(x_t: torch.Tensor, value: torch.Tensor, known: torch.Tensor) -> torch.Tensor:
    """x_t (B,T,F) with its root channels replaced by ``value`` (B,T,4) where ``known`` (B,T,4)
    is 1."""
    root = x_t[..., hml.ROOT]
    return torch.cat([known * value + (1 - known) * root, x_t[..., hml.ROOT.stop :]], -1)


class KnownRoot:
    """A denoiser callable for :func:`mi_msdi.prior.diffusion.sample` that feeds the plan's root
    channels to a ``root_known`` network at every step: ``(x, t, text, uncond) -> x̂0``."""

    def __init__(self, net: Denoiser, value: torch.Tensor, known: torch.Tensor):
        self.net, self.value, self.known = net, value, known

    def __call__(self, x, t, text=None, uncond=None):
        reps = x.shape[0] // self.value.shape[0]  # classifier-free guidance doubles the batch
        value, known = self.value.repeat(reps, 1, 1), self.known.repeat(reps, 1, 1)
        return self.net(impose_known(x, value, known), t, text, uncond, known=known)


class AutoGuided(nn.Module):
    """x̂0 = bad + w (good − bad): autoguidance (Karras et al. 2024, "Guiding a diffusion model
    with a bad version of itself"). ``good`` and ``bad`` see the same input, timestep, text and
    known-root mask (a ``bad`` network without root conditioning ignores the mask); ``w = 1`` is
    ``good`` alone. Classifier-free guidance applies on top (both nets get the doubled batch)."""

    def __init__(self, good: Denoiser, bad: Denoiser, weight: float):
        super().__init__()
        if good.cfg.nfeats != bad.cfg.nfeats:
            raise ValueError(f"autoguidance: the guide has {bad.cfg.nfeats} features, the prior {good.cfg.nfeats}")
        self.good, self.bad, self.weight = good, bad, float(weight)

    @property
    def cfg(self):
        return self.good.cfg

    @property
    def root_known(self) -> bool:
        return self.good.root_known

    def forward(self, x_t, t, text=None, uncond=None, pad_mask=None, known=None) -> torch.Tensor:
        good = self.good(x_t, t, text, uncond, pad_mask=pad_mask, known=known)
        if self.weight == 1.0:
            return good
        bad = self.bad(x_t, t, text, uncond, pad_mask=pad_mask, known=known)
        return bad + self.weight * (good - bad)


class TimestepExperts(nn.Module):
    """Two denoisers for two ranges of the schedule (eDiff-I's expert denoisers, Balaji et al.
    2022): ``high`` at timesteps ``t >= t_from``, ``low`` below it. Above t ≈ 0.9 T the noisy
    input carries next to nothing of a motion's course, so x̂0 there is what the text alone says:
    when a person sits, whether they rise. A network trained over all of [0, T) gives that range
    least (the x̂0 weight min(SNR + 1, γ)); an expert fine-tuned on it alone learns it without
    changing how the motion is finished below ``t_from`` (``train-prior --expert-from``).

    Either may be :class:`AutoGuided`; they must agree on root conditioning. A batch of mixed
    timesteps (MSDS draws) is split per item. Unless ``guided_high``, the expert is given the text
    in every call, so classifier-free guidance acts below ``t_from`` only: the expert's x̂0 carries
    the text's course unguided, and extrapolated away from its unconditioned x̂0 it turned the body
    against an imposed root (``generate "turn around"``: heading error p95 63° guided, 20° not;
    bench/RESULTS.md)."""

    def __init__(self, low: nn.Module, high: nn.Module, t_from: int, guided_high: bool = False):
        super().__init__()
        if low.root_known != high.root_known or low.cfg.nfeats != high.cfg.nfeats:
            raise ValueError(
                f"timestep experts: the high-noise expert (root conditioning {high.root_known}, "
                f"{high.cfg.nfeats} features) does not match the network ({low.root_known}, "
                f"{low.cfg.nfeats})"
            )
        self.low, self.high, self.t_from, self.guided_high = low, high, int(t_from), bool(guided_high)

    @property
    def cfg(self):
        return self.low.cfg

    @property
    def root_known(self) -> bool:
        return self.low.root_known

    def forward(self, x_t, t, text=None, uncond=None, pad_mask=None, known=None) -> torch.Tensor:
        hi = t >= self.t_from
        if uncond is not None and not self.guided_high:
            uncond = uncond & ~hi  # the expert always sees the text: no classifier-free guidance above t_from
        if bool(hi.all()) or not bool(hi.any()):
            net = self.high if bool(hi.all()) else self.low
            return net(x_t, t, text, uncond, pad_mask=pad_mask, known=known)
        out = torch.empty_like(x_t)
        for net, rows in ((self.high, hi), (self.low, ~hi)):
            pick = lambda v: None if v is None else v[rows]  # noqa: E731
            out[rows] = net(x_t[rows], t[rows], pick(text), pick(uncond), pad_mask=pick(pad_mask), known=pick(known))
        return out
