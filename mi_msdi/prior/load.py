"""One entry point for every prior a user can name: ``load_prior(path, text_encoder, stats)``.

``path`` None is the shipped prior; an mi_msdi checkpoint (``mi-msdi train-prior``) loads as
:class:`~mi_msdi.prior.prior.MotionPrior`; a file with an ``args.json`` beside it is an official
MDM checkpoint (:mod:`mi_msdi.prior.official`). Text encoders are named as on the command line:
``minilm`` (the shipped prior's) or ``clip:PATH``.
"""

from __future__ import annotations

import os

from .official import is_official_checkpoint, load_official
from .prior import MotionPrior, PriorError
from .text import CLIPEncoder, MiniLMEncoder, TextEncoder, TextEncoderError


def text_encoder_from_spec(spec: str | None) -> TextEncoder | None:
    """``None`` (the prior's default), ``minilm`` or ``clip:PATH``."""
    if spec is None:
        return None
    if spec == "minilm":
        return MiniLMEncoder()
    if spec.startswith("clip:") and len(spec) > 5:
        return CLIPEncoder(spec[5:])
    raise TextEncoderError(
        f"--text-encoder {spec!r}: expected 'minilm' or 'clip:PATH' (a local CLIP ViT-B/32: "
        f"OpenAI's ViT-B-32.pt or an openai/clip-vit-base-patch32 folder)"
    )


def load_prior(
    path: str | None = None,
    text_encoder: str | TextEncoder | None = None,
    humanml3d_stats: str | None = None,
    guide_weight: float | None = None,
) -> MotionPrior:
    enc = (
        text_encoder_from_spec(text_encoder) if isinstance(text_encoder, str) or text_encoder is None else text_encoder
    )
    if path is not None and is_official_checkpoint(path):
        if guide_weight is not None:
            raise PriorError(
                f"{path}: autoguidance weights belong to mi_msdi checkpoints; an official MDM has no guide"
            )
        return frozen(load_official(path, enc, humanml3d_stats))
    if humanml3d_stats is not None and path is None:
        raise PriorError(
            "--humanml3d-stats is for official MDM checkpoints (--prior model*.pt with its args.json); "
            "the shipped prior carries its own statistics"
        )
    if humanml3d_stats is not None and os.path.isfile(path):
        raise PriorError(
            f"{os.path.join(os.path.dirname(os.path.abspath(path)), 'args.json')}: missing; an official "
            f"MDM checkpoint needs the args.json its trainer wrote beside it (with --humanml3d-stats)"
        )
    prior = MotionPrior.load(path, enc, guide_weight)
    want = prior.model.cfg.text_dim
    if enc is not None and getattr(enc, "dim", want) != want:
        raise PriorError(
            f"--text-encoder gives {enc.dim}-d embeddings, the prior {path or '(shipped)'} was trained on "
            f"{want}-d ones ({prior.info.get('text_encoder', 'all-MiniLM-L6-v2')})"
        )
    return frozen(prior)


def frozen(prior: MotionPrior) -> MotionPrior:
    """A loaded prior as every use needs it, from the start: parameters without gradients (as
    MSDS sets them; PyTorch's transformer takes another, not bit-identical, kernel path once no
    weight requires a gradient, so a prior must not change that state between jobs) and its text
    encoder loaded (building it draws from torch's global random stream, which must not happen in
    the middle of a job)."""
    for p in prior.net.parameters():
        p.requires_grad_(False)
    prior.text_encoder  # noqa: B018
    return prior
