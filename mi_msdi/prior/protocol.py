"""What the pipeline needs of a motion prior: one small protocol.

Sampling (:mod:`mi_msdi.pipeline.generate`), Motion Score Distillation
(:mod:`mi_msdi.prior.guidance`) and the metrics only use these members.
:class:`~mi_msdi.prior.prior.MotionPrior` (the shipped prior, features of our body) implements
it, and :class:`~mi_msdi.prior.official.OfficialMDM` (official MDM checkpoints, HumanML3D's
skeleton and rotation channels) by overriding four methods; another MDM-family model is one
more file like ``official.py`` plus a branch in :func:`mi_msdi.prior.load.load_prior`.

==========================  ======================================================================
member                      meaning
==========================  ======================================================================
``layout``                  feature layout name (``hml263``, ``humanml3d-263``); 263 per frame
``max_len``                 longest window in frames (20 fps) the network was trained on; longer
                            requests are sampled in overlapping windows
``schedule``                the diffusion's ᾱ_t (:class:`~mi_msdi.prior.diffusion.Schedule`)
``embed(texts)``            text -> condition embeddings (B,D) of the prior's text encoder
``normalise(f)``            features -> network units (and ``denormalise``)
``features(X, body)``       motion X (...,N,135) on ``body`` -> normalised features,
                            differentiable (MSDS backpropagates through it)
``decode(f, body, ...)``    denormalised features (N,263) -> X (N,135) on ``body``
``skeleton_scale(body)``    size of the feature skeleton relative to ``body`` (plans are scaled)
``denoise(x_t, t, emb, g)``  x̂0 (B,T,263) with classifier-free guidance ``g``
``foot_rest_heights(body)``  heights (4,) of the foot joints standing, in feature units (feet
                            held in contact while sampling, :mod:`mi_msdi.prior.contact`)
``sample(text, ...)``       motions X (n,N,135) with optional root and joint control
==========================  ======================================================================
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch

from .diffusion import Schedule


@runtime_checkable
class Prior(Protocol):
    layout: str
    max_len: int
    schedule: Schedule

    def embed(self, texts: list[str]) -> torch.Tensor: ...

    def normalise(self, f: torch.Tensor) -> torch.Tensor: ...

    def denormalise(self, x: torch.Tensor) -> torch.Tensor: ...

    def features(self, X: torch.Tensor, body) -> torch.Tensor: ...

    def decode(
        self, f: torch.Tensor, body, fit_iters: int = 60, heading: float = 0.0, origin=(0.0, 0.0)
    ) -> torch.Tensor: ...

    def skeleton_scale(self, body) -> float: ...

    def denoise(
        self, x_t: torch.Tensor, t: torch.Tensor, text_emb: torch.Tensor | None, guidance: float = 2.5, root=None
    ) -> torch.Tensor: ...

    def foot_rest_heights(self, body) -> torch.Tensor: ...

    def sample(
        self,
        text,
        frames=None,
        n=1,
        guidance=2.5,
        steps=50,
        control=None,
        seed=0,
        body=None,
        heading=0.0,
        origin=(0.0, 0.0),
        fit_iters=60,
        joints=None,
        hold_feet=0.0,
        stages=None,
        guidance_max_t=None,
    ) -> torch.Tensor: ...
