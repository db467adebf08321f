"""Motion Score Distillation (MSDS), the paper's eq. 7, as a threestudio-style guidance module.

    ∇_x L_MSDS = E_{t,ε}[ w(t) (x − MDM(x_t, t, c)) ],   x = normalised features of X

The motion X goes through the body and the HumanML3D-layout features (one autodiff graph:
X -> FK -> features -> normalisation); the loss is the surrogate ``0.5 w(t) ||x − sg(x̂0)||²``
whose gradient w.r.t. x is exactly ``w(t) (x − x̂0)``, carried back to X by autograd.
``feature_weight`` (F,) scales the gradient per feature channel (e.g. 0 on the root height where
a plan prescribes it). With a root-conditioned prior (``Denoiser.root_known``) the network is
given the motion's own root velocities clean (``condition_root``): the score is that of the body
*given* its root, so MSDS shapes the legs to the planned speed and turning instead of pulling the
root toward what the text alone suggests. With ``hold_feet`` the denoised x̂0 has its feet in
contact held still (:mod:`mi_msdi.prior.contact`, as the sampler's every step) before the
difference is taken: the score then points toward planted feet, where the network's one-step x̂0
lets the stance foot drift with the pelvis. ``__call__`` returns a dict of named values, w(t) is a named strategy, and
t is drawn from a range that can be annealed over the optimisation.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..body import features as hml
from .contact import FootHold, check_hold_height, hold_feet
from .prior import HOLD_FEET, MotionPrior
from ..errors import UserError

WEIGHTINGS = {
    "sds": lambda abar: 1.0 - abar,  # DreamFusion's w(t) = 1 - ᾱ_t (σ_t²)
    "uniform": lambda abar: torch.ones_like(abar),
    "snr": lambda abar: abar.sqrt(),  # down-weights very noisy steps
}


@dataclass
class MSDSConfig:
    guidance: float = 2.5  # classifier-free guidance scale
    weighting: str = "sds"  # w(t) of the score: one of WEIGHTINGS ("sds": 1 - alpha_bar_t, as DreamFusion)
    t_range: tuple[float, float] = (0.02, 0.98)  # fractions of T at the start
    t_range_end: tuple[float, float] | None = (0.02, 0.5)  # annealed to this at the end (None: fixed)
    samples: int = 1  # (t, ε) pairs per call, averaged
    grad_clip: float = 10.0  # clamp of the per-element gradient (normalised units)
    condition_root: bool = True  # a root-conditioned prior is given the motion's own root velocities
    # x0's feet lower than this (m) above standing, or labelled in contact, held still (0: off)
    hold_feet: float = HOLD_FEET

    def __post_init__(self):
        if self.weighting not in WEIGHTINGS:
            raise UserError(f"MSDSConfig.weighting {self.weighting!r}: choose one of {sorted(WEIGHTINGS)}")
        lo, hi = self.t_range
        if not 0 <= lo <= hi <= 1:
            raise UserError(f"MSDSConfig.t_range {self.t_range}: expected 0 <= lo <= hi <= 1")
        check_hold_height(self.hold_feet, "MSDSConfig.hold_feet")


class MSDS:
    def __init__(self, prior: MotionPrior, cfg: MSDSConfig | None = None, body=None):
        from ..body.models import MannequinBody

        self.prior = prior
        self.cfg = cfg or MSDSConfig()
        self.body = body or MannequinBody()
        self.hold = FootHold(self.cfg.hold_feet, prior.foot_rest_heights(self.body)) if self.cfg.hold_feet > 0 else None
        for p in prior.net.parameters():  # the network and its autoguidance guide
            p.requires_grad_(False)

    def t_bounds(self, progress: float) -> tuple[int, int]:
        """Timestep range at optimisation progress in [0,1] (linear annealing)."""
        lo, hi = self.cfg.t_range
        if self.cfg.t_range_end is not None:
            lo2, hi2 = self.cfg.t_range_end
            lo, hi = lo + (lo2 - lo) * progress, hi + (hi2 - hi) * progress
        T = self.prior.schedule.T
        return max(0, int(lo * (T - 1))), max(int(lo * (T - 1)), int(hi * (T - 1)))

    def __call__(
        self,
        X: torch.Tensor,
        text: str | torch.Tensor,
        progress: float = 0.0,
        t: torch.Tensor | None = None,
        noise: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        feature_weight: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """X (N,135) or (B,N,135) with grad; ``text`` a prompt or its embedding (1,dim).
        ``t`` (K,) and ``noise`` (K,N,263) fix the draw (tests); else K = cfg.samples draws.
        Returns ``loss``, ``grad_norm``, ``t`` and ``x0`` (the denoised features, unnormalised)."""
        single = X.dim() == 2
        x = self.prior.features(X if not single else X[None], self.body)  # (B,N,F) normalised
        B = x.shape[0]
        emb = self.prior.embed([text]) if isinstance(text, str) else text
        K = self.cfg.samples if t is None else len(t)
        lo, hi = self.t_bounds(progress)
        if t is None:
            t = torch.randint(lo, hi + 1, (K,), generator=generator)
        xs = x.repeat_interleave(K, 0) if B > 1 else x.expand(K, -1, -1)
        ts = t.repeat(B) if B > 1 else t
        if noise is None:
            noise = torch.randn(xs.shape, generator=generator)
        with torch.no_grad():
            x_t = self.prior.schedule.q_sample(xs.detach(), ts, noise)
            root = None
            if self.cfg.condition_root:  # the score of the body given its root (the plan's)
                known = torch.tensor([1.0, 1.0, 1.0, 0.0]).expand(*xs.shape[:2], 4)
                root = (xs.detach()[..., hml.ROOT], known)
            x0 = self.prior.denoise(x_t, ts, emb.expand(len(ts), -1), self.cfg.guidance, root=root)
            if self.hold is not None:
                x0 = self._held(x0, ts)
            w = WEIGHTINGS[self.cfg.weighting](self.prior.schedule.abar(ts))[:, None, None]
            grad = w * (xs.detach() - x0)
            grad = torch.nan_to_num(grad, nan=0.0, posinf=0.0, neginf=0.0).clamp(
                -self.cfg.grad_clip, self.cfg.grad_clip
            )
            grad = grad.reshape(B, K, *x.shape[1:]).mean(1)  # expectation over the K draws
            if feature_weight is not None:
                grad = grad * feature_weight
            target = (x - grad).detach()
        loss = 0.5 * ((x - target) ** 2).sum() / B
        return {"loss": loss, "grad_norm": grad.norm() / B, "t": t, "x0": self.prior.denormalise(x0).detach()}

    def _held(self, x0: torch.Tensor, ts: torch.Tensor) -> torch.Tensor:
        """x0 (K,N,F) normalised with its feet in contact held (:func:`hold_feet` on the
        sampler's contacts), at the draws whose t the sampler's hold also acts at
        (``FootHold.below_t``). Not the sampler's whole projection: its split steps and swings,
        placed on a one-step x̂0, pulled MSDI's planted feet away (suite, no-footsteps: OmniControl
        skating 0.09 -> 0.20); nor x̂0 with the current motion's standing feet copied in (the jump
        planted 0.66 against 0.77)."""
        act = ts < self.hold.below_t
        if not act.any():  # early in the optimisation most draws are noisier than the hold acts at
            return x0
        f = self.prior.denormalise(x0)
        held = self.prior.normalise(hold_feet(f, self.hold.contacts(f)))
        return torch.where(act[:, None, None], held, x0)
