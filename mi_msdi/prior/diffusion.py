"""Gaussian diffusion with MDM's choices: cosine schedule (T = 1000, max beta 0.999), x0
prediction, classifier-free guidance, DDPM and DDIM samplers, and root-trajectory inpainting.

Pure functions over tensors; the denoiser is any callable ``model(x_t, t, text, uncond) -> x0``.
Shapes: x (B,T,F).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import torch

from ..progress import progress as progress_bar

Denoiser = Callable[..., torch.Tensor]


def cosine_alphas_cumprod(T: int = 1000, s: float = 0.008, max_beta: float = 0.999) -> torch.Tensor:
    """ᾱ_t for t = 0..T-1 (Nichol & Dhariwal): betas from f(t) = cos²(((t/T)+s)/(1+s)·π/2),
    clipped at ``max_beta``; float64."""
    f = lambda t: math.cos((t / T + s) / (1 + s) * math.pi / 2) ** 2  # noqa: E731
    betas = torch.tensor([min(1 - f(i + 1) / f(i), max_beta) for i in range(T)], dtype=torch.float64)
    return torch.cumprod(1 - betas, 0)


@dataclass
class Schedule:
    alphas_cumprod: torch.Tensor  # (T,) float64

    @classmethod
    def cosine(cls, T: int = 1000) -> "Schedule":
        return cls(cosine_alphas_cumprod(T))

    @property
    def T(self) -> int:
        return len(self.alphas_cumprod)

    def abar(self, t: torch.Tensor) -> torch.Tensor:
        return self.alphas_cumprod.to(t.device)[t].float()

    def q_sample(self, x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """x_t = sqrt(ᾱ) x0 + sqrt(1-ᾱ) ε, t (B,)."""
        a = self.abar(t)[:, None, None]
        return a.sqrt() * x0 + (1 - a).sqrt() * noise


def guided_x0(
    model: Denoiser, x: torch.Tensor, t: torch.Tensor, text: torch.Tensor | None, guidance: float
) -> torch.Tensor:
    """Classifier-free guidance on the x0 prediction: uncond + s (cond - uncond)."""
    if text is None or guidance == 1.0:
        return model(x, t, text)
    B = x.shape[0]
    both = model(
        torch.cat([x, x]),
        torch.cat([t, t]),
        torch.cat([text, text]),
        torch.cat([torch.zeros(B, dtype=torch.bool), torch.ones(B, dtype=torch.bool)]),
    )
    cond, uncond = both[:B], both[B:]
    return uncond + guidance * (cond - uncond)


@dataclass
class Inpaint:
    """Known values to impose on x0 at every step: ``x0 <- mask * value + (1 - mask) * x0``.
    ``mask`` may be soft (e.g. 0.2 on the root height lets the model move it a little)."""

    value: torch.Tensor  # (B,T,F), normalised
    mask: torch.Tensor  # (B,T,F) in [0,1]

    def apply(self, x0: torch.Tensor) -> torch.Tensor:
        return self.mask * self.value + (1 - self.mask) * x0


@torch.no_grad()
def sample(
    model: Denoiser,
    schedule: Schedule,
    shape: tuple[int, int, int],
    text: torch.Tensor | None = None,
    guidance: float = 2.5,
    steps: int = 50,
    eta: float = 0.0,
    inpaint: Inpaint | None = None,
    init: torch.Tensor | None = None,
    init_t: int | None = None,
    generator: torch.Generator | None = None,
    progress: bool = False,
    project: Callable[[torch.Tensor, int], torch.Tensor] | None = None,
    guidance_max_t: int | None = None,
) -> torch.Tensor:
    """DDIM (``eta = 0``) or DDPM-like (``eta = 1``) sampling over ``steps`` of the T timesteps
    (``steps = T`` with ``eta = 1`` is ancestral DDPM). ``init``/``init_t`` start from a noised
    motion at timestep ``init_t`` instead of pure noise (SDEdit-style). ``project(x0, t)`` maps every
    step's x0 prediction (after the inpainting, which is applied again after it) to one that
    satisfies a constraint, e.g. feet held in contact (:class:`mi_msdi.prior.contact.FootHold`).
    ``guidance_max_t`` limits classifier-free guidance to timesteps <= it (guidance in a limited
    interval, Kynkäänniemi et al. 2024); None: every step."""
    T = schedule.T
    ts = torch.linspace(T - 1 if init_t is None else init_t, 0, steps).round().long().unique_consecutive()
    noise = lambda: torch.randn(shape, generator=generator)  # noqa: E731
    if init is not None:
        x = schedule.q_sample(init, ts[:1].expand(shape[0]), noise())
    else:
        x = noise()
    with progress_bar(len(ts), "sampling", "step", enabled=progress, leave=False) as bar:
        for i, t in enumerate(ts.tolist()):
            bar.update()
            tt = torch.full((shape[0],), t, dtype=torch.long)
            x0 = guided_x0(model, x, tt, text, guidance if guidance_max_t is None or t <= guidance_max_t else 1.0)
            if inpaint is not None:
                x0 = inpaint.apply(x0)
            if project is not None:
                x0 = project(x0, t)
                if inpaint is not None:
                    x0 = inpaint.apply(x0)
            if i == len(ts) - 1:
                x = x0
                break
            t_prev = int(ts[i + 1])
            a, a_prev = schedule.abar(tt)[0], schedule.abar(torch.tensor([t_prev]))[0]
            eps = (x - a.sqrt() * x0) / (1 - a).sqrt().clamp_min(1e-8)
            sigma = eta * ((1 - a_prev) / (1 - a) * (1 - a / a_prev)).clamp_min(0).sqrt()
            x = a_prev.sqrt() * x0 + (1 - a_prev - sigma**2).clamp_min(0).sqrt() * eps + sigma * noise()
    return x
