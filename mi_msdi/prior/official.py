"""Official MDM checkpoints (Tevet et al. 2023, GuyTevet/motion-diffusion-model) as the motion prior.

An official HumanML3D model is an MDM over HumanML3D's 263 features, normalised by the dataset's
``Mean.npy``/``Std.npy``, conditioned on CLIP ViT-B/32 text embeddings, trained on clips of at most
196 frames (20 fps) of HumanML3D's reference skeleton. :class:`OfficialMDM` is a
:class:`~mi_msdi.prior.prior.MotionPrior` that feeds it its own distribution:

- **features** of a motion on our body: its 22 joints through HumanML3D's own ``process_file``
  (:mod:`mi_msdi.body.humanml3d`: the reference skeleton, the floor, facing +Z, the IK root
  rotation with its flipped hip term and identity first frame, HumanML3D's IK rotation channels),
  one row per frame;
- **decoding** the other way: joints recovered from the features, scaled back to the body, the
  body's rotations by swing IK (:func:`~mi_msdi.body.features.joints_to_motion`);
- plans and footstep positions are scaled to HumanML3D's skeleton before they are imposed
  (:meth:`skeleton_scale`), so root and joint control work as with the shipped prior.

==========================  ===================================================================
file                        what it is, where users obtain it
==========================  ===================================================================
``model000475000.pt``       an official checkpoint (``--prior PATH``): a state dict or
                            ``{'model', 'model_avg'}`` as the trainer saves it (the EMA average
                            ``model_avg`` is used when present). From the MDM repository's
                            README (e.g. ``humanml_trans_enc_512``).
``args.json``               beside the checkpoint, written by the MDM trainer: the architecture
                            (``arch`` = ``trans_enc``, ``latent_dim``, ``layers``,
                            ``cond_mask_prob``), ``dataset`` = ``humanml``, ``diffusion_steps``,
                            ``noise_schedule`` = ``cosine``, ``text_encoder_type`` = ``clip``.
``Mean.npy``, ``Std.npy``   HumanML3D's feature statistics (``--humanml3d-stats DIR``), from
                            the HumanML3D repository (``HumanML3D/``) or MDM's
                            ``dataset/HumanML3D``; shape (263,).
CLIP ViT-B/32               ``--text-encoder clip:PATH``: OpenAI's ``ViT-B-32.pt`` or a local
                            ``openai/clip-vit-base-patch32`` folder
                            (:class:`~mi_msdi.prior.text.CLIPEncoder`).
==========================  ===================================================================

Not supported (a clear error): the KIT and action datasets, ``trans_dec``/``gru`` architectures,
DistilBERT text, prefix-completion (``context_len`` > 0) and target-conditioned models.
"""

from __future__ import annotations

import json
import os

import numpy as np
import torch

from ..body import features as hml
from ..body.humanml3d import humanml3d_features, skeleton_scale
from .denoiser import Denoiser
from .diffusion import Schedule
from .model import MDM, MDMConfig, load_official_state_dict
from .prior import MotionPrior, PriorError
from .text import TextEncoder

MAX_FRAMES = 196  # HumanML3D's longest training clip (MDM's max_motion_length)
MDM_REPO = "the MDM repository (GuyTevet/motion-diffusion-model)"
HML_REPO = "the HumanML3D repository (EricGuo5513/HumanML3D, folder HumanML3D/)"


def is_official_checkpoint(path: str) -> bool:
    """An official MDM checkpoint is recognised by the ``args.json`` its trainer writes beside it."""
    return os.path.isfile(path) and os.path.isfile(os.path.join(os.path.dirname(os.path.abspath(path)), "args.json"))


def read_args(path: str) -> dict:
    """The ``args.json`` beside checkpoint ``path``, checked for what this loader supports."""
    where = os.path.join(os.path.dirname(os.path.abspath(path)), "args.json")
    try:
        with open(where) as f:
            args = json.load(f)
    except FileNotFoundError:
        raise PriorError(
            f"{where}: missing; an official MDM checkpoint needs the args.json its trainer wrote "
            f"beside it (it comes in the same zip from {MDM_REPO})"
        ) from None
    except (OSError, json.JSONDecodeError) as e:
        raise PriorError(f"{where}: not readable JSON ({e})") from None
    if not isinstance(args, dict):
        raise PriorError(f"{where}: expected a JSON object of MDM's training arguments")
    checks = [
        ("dataset", "humanml", "only HumanML3D models are supported (KIT/action models use other features)"),
        ("arch", "trans_enc", "only the transformer-encoder architecture is supported"),
        ("text_encoder_type", "clip", "only CLIP-conditioned models are supported"),
        ("noise_schedule", "cosine", "only the cosine noise schedule is supported"),
    ]
    for key, want, why in checks:
        got = args.get(key, want)
        if got != want:
            raise PriorError(f"{where}: {key} = {got!r}; {why}")
    if int(args.get("context_len", 0) or 0) > 0 or args.get("multi_target_cond") or args.get("unconstrained"):
        raise PriorError(
            f"{where}: prefix-completion, target-conditioned and unconstrained MDM models are not "
            f"supported (text-to-motion models only)"
        )
    return args


def read_stats(folder: str) -> tuple[torch.Tensor, torch.Tensor]:
    """HumanML3D's ``Mean.npy`` and ``Std.npy`` from ``folder``, each (263,), finite, std > 0."""
    out = []
    for name in ("Mean.npy", "Std.npy"):
        p = os.path.join(folder, name)
        if not os.path.isfile(p):
            raise PriorError(
                f"{p}: missing; --humanml3d-stats needs HumanML3D's Mean.npy and Std.npy (from {HML_REPO} "
                f"or MDM's dataset/HumanML3D)"
            )
        try:
            a = np.load(p, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise PriorError(f"{p}: not a readable .npy file ({str(e).splitlines()[0][:200]})") from None
        if a.shape != (hml.DIM,) or not np.issubdtype(a.dtype, np.number) or not np.isfinite(a).all():
            raise PriorError(
                f"{p}: shape {a.shape}, expected ({hml.DIM},) finite values (HumanML3D's 263 features; "
                f"KIT's 251 are not supported)"
            )
        out.append(torch.as_tensor(a, dtype=torch.float32))
    if (out[1] <= 0).any():
        raise PriorError(f"{os.path.join(folder, 'Std.npy')}: has values <= 0; expected HumanML3D's Std.npy")
    return out[0], out[1]


def official_config(args: dict, text_dim: int) -> MDMConfig:
    return MDMConfig(
        nfeats=hml.DIM,
        latent_dim=int(args.get("latent_dim", 512)),
        ff_size=1024,
        num_layers=int(args.get("layers", 8)),
        num_heads=4,
        dropout=0.1,
        activation="gelu",
        text_dim=text_dim,
        cond_mask_prob=float(args.get("cond_mask_prob", 0.1)),
        max_len=int(args.get("pos_embed_max_len", 5000)),
    )


class OfficialMDM(MotionPrior):
    """An official HumanML3D MDM as the motion prior (see the module docstring)."""

    layout = "humanml3d-263"

    def features(self, X: torch.Tensor, body) -> torch.Tensor:
        from ..body.motion import joint_positions

        J = joint_positions(X.reshape(-1, X.shape[-1]), body)[:, : hml.JOINTS]
        return self.normalise(humanml3d_features(J.reshape(*X.shape[:-1], hml.JOINTS, 3)))

    def skeleton_scale(self, body) -> float:
        return skeleton_scale(body)

    def foot_rest_heights(self, body) -> torch.Tensor:
        # HumanML3D puts its floor at the lowest joint (a toe), not under the soles
        rest = body.rest_joints()[list(hml.FOOT_JOINTS), 1].detach().float()
        return (rest - rest.min()) * self.skeleton_scale(body)

    def decode(
        self, f: torch.Tensor, body, fit_iters: int = 60, heading: float = 0.0, origin=(0.0, 0.0)
    ) -> torch.Tensor:
        hml.check_features(f)
        J = hml.recover_joints(f.detach().double()) / self.skeleton_scale(body)
        return hml.joints_to_motion(J, body, None, fit_iters, heading, origin)


def load_official(path: str, text_encoder: TextEncoder | None, stats: str | None) -> OfficialMDM:
    """An official MDM checkpoint ``path`` (``args.json`` beside it), its CLIP text encoder and
    HumanML3D's statistics folder; every missing or inconsistent file is named in the error."""
    args = read_args(path)
    if text_encoder is None or getattr(text_encoder, "dim", None) != 512:
        raise PriorError(
            f"{path}: an official MDM checkpoint is conditioned on CLIP ViT-B/32 (512-d); give "
            f"--text-encoder clip:PATH (OpenAI's ViT-B-32.pt, as `clip.load` saves it)"
        )
    if not stats:
        raise PriorError(
            f"{path}: an official MDM checkpoint needs HumanML3D's feature statistics; give "
            f"--humanml3d-stats DIR (Mean.npy and Std.npy from {HML_REPO})"
        )
    mean, std = read_stats(stats)
    from ..safeload import UnsafeFileError, load_torch

    try:
        state = load_torch(path, "MDM checkpoint")
    except UnsafeFileError as e:
        raise PriorError(str(e)) from None
    if not isinstance(state, dict):
        raise PriorError(f"{path}: expected a state dict or {{'model', 'model_avg'}} as MDM's trainer saves it")
    model = MDM(official_config(args, text_encoder.dim))
    try:
        missing, unexpected = load_official_state_dict(model, state)
    except RuntimeError as e:  # shape mismatches
        raise PriorError(f"{path}: does not match its args.json ({str(e).splitlines()[1].strip()})") from None
    missing = [k for k in missing if not k.endswith(".pe")]
    if missing or unexpected:
        raise PriorError(
            f"{path}: not an MDM checkpoint of the architecture in its args.json (missing "
            f"{missing[:3]}, unexpected {unexpected[:3]})"
        )
    T = int(args.get("diffusion_steps", 1000))
    schedule = Schedule.cosine(T)
    info = {
        "source": "official MDM",
        "checkpoint": os.path.abspath(path),
        "diffusion_steps": T,
        "latent_dim": model.cfg.latent_dim,
        "layers": model.cfg.num_layers,
    }
    return OfficialMDM(Denoiser(model, schedule), mean, std, MAX_FRAMES, text_encoder, info, schedule=schedule)
