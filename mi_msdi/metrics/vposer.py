"""The plausibility judge: a pose VAE in VPoser v2's layout (Pavlakos et al. 2019,
``human_body_prior``), scoring each frame by the KL divergence of its pose posterior to N(0, I).

The paper judges plausibility with VPoser: a body pose the VAE's encoder places far from the
prior (large KL) is one it has not seen the like of. The judge is independent of the motion prior
MSDS optimises against, and of the text. Written from the layout of ``human_body_prior``'s
``VPoser`` (our own code); the state-dict keys are the official ones, so official weights load.

=================  =============================================================================
part               layout
=================  =============================================================================
input              21 SMPL(-X) body joints (1..21) as axis-angle, (B,63)
``encoder_net``    flatten, BatchNorm(63), Linear(63,H), LeakyReLU, BatchNorm(H), Dropout(0.1),
                   Linear(H,H), Linear(H,H), then ``mu``/``logvar`` Linear(H,Z): q(z|pose) =
                   N(mu, softplus(logvar)) (VPoser calls the std head "logvar")
``decoder_net``    Linear(Z,H), LeakyReLU, Dropout(0.1), Linear(H,H), LeakyReLU, Linear(H,126),
                   6D -> rotation matrices (two *columns*, Gram-Schmidt)
sizes              H = 512 neurons, Z = 32 latent dimensions (VPoser v2.05)
=================  =============================================================================

The shipped judge (``mi_msdi/data/vposer.pt``) is this layout trained on the corpus poses
(``mi-msdi train-vposer``); official VPoser v2 weights (``V02_05``: a PyTorch Lightning ``.ckpt``
with ``vp_model.`` keys, or its experiment folder with ``snapshots/*.ckpt``) load with
``--vposer PATH``.
"""

from __future__ import annotations

import glob
import io
import math
import os
import time
from dataclasses import dataclass
from importlib.resources import files

import numpy as np
import torch
import torch.nn.functional as Fn
from torch import nn

from ..config import MAX_SEED, bounded, check_ranges
from ..body.rotations import quaternion_to_axis_angle, rotation_6d_to_axis_angle
from ..errors import UserError

DEFAULT = "vposer.pt"
FORMAT = "mi_msdi-vposer-1"
KL_WEIGHT = 0.005  # VPoser's loss_kl_wt
STILL_SPREAD = 0.25  # rad: std of the rotations given in training to joints the corpus never moves
JITTER = 0.03  # rad: std of the noise added to every training pose


class VPoserError(UserError):
    pass


class _Flatten(nn.Module):
    def forward(self, x):
        return x.reshape(x.shape[0], -1)


class _NormalHead(nn.Module):
    """q(z | features) = N(mu, softplus(logvar)) as VPoser's ``NormalDistDecoder``."""

    def __init__(self, n: int, latent: int):
        super().__init__()
        self.mu = nn.Linear(n, latent)
        self.logvar = nn.Linear(n, latent)

    def forward(self, h):
        return torch.distributions.Normal(self.mu(h), Fn.softplus(self.logvar(h)), validate_args=False)


class _ColumnsTo3x3(nn.Module):
    """(B,126) -> (B*21,3,3): each 6 numbers are a 3x2 matrix's two columns, Gram-Schmidt."""

    def forward(self, x):
        m = x.reshape(-1, 3, 2)
        b1 = Fn.normalize(m[:, :, 0], dim=1)
        b2 = Fn.normalize(m[:, :, 1] - (b1 * m[:, :, 1]).sum(1, keepdim=True) * b1, dim=-1)
        return torch.stack([b1, b2, torch.cross(b1, b2, dim=1)], -1)


class VPoser(nn.Module):
    """``kl(pose_aa (B,63)) -> (B,)``; ``posterior`` and ``decode`` as VPoser's encode/decode."""

    joints = 21

    def __init__(self, neurons: int = 512, latent: int = 32):
        super().__init__()
        n = self.joints * 3
        self.latent = latent
        self.encoder_net = nn.Sequential(
            _Flatten(),
            nn.BatchNorm1d(n),
            nn.Linear(n, neurons),
            nn.LeakyReLU(),
            nn.BatchNorm1d(neurons),
            nn.Dropout(0.1),
            nn.Linear(neurons, neurons),
            nn.Linear(neurons, neurons),
            _NormalHead(neurons, latent),
        )
        self.decoder_net = nn.Sequential(
            nn.Linear(latent, neurons),
            nn.LeakyReLU(),
            nn.Dropout(0.1),
            nn.Linear(neurons, neurons),
            nn.LeakyReLU(),
            nn.Linear(neurons, self.joints * 6),
            _ColumnsTo3x3(),
        )

    def posterior(self, pose_aa: torch.Tensor) -> torch.distributions.Normal:
        return self.encoder_net(pose_aa)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """(B,Z) -> body joint rotations (B,21,3,3)."""
        return self.decoder_net(z).reshape(len(z), self.joints, 3, 3)

    def kl(self, pose_aa: torch.Tensor) -> torch.Tensor:
        """KL(q(z | pose) || N(0, I)) per pose, summed over the latent dimensions (nats)."""
        q = self.posterior(pose_aa)
        s = q.scale.clamp_min(1e-12)
        return (0.5 * (s**2 + q.loc**2 - 1) - torch.log(s)).sum(-1)


def random_poses(n: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """(n,63) body poses with every joint rotation uniform over SO(3) (random unit quaternions)."""
    q = Fn.normalize(torch.randn(n, 21, 4, generator=generator), dim=-1)
    return quaternion_to_axis_angle(q).reshape(n, 63)


def body_pose_aa(X: torch.Tensor) -> torch.Tensor:
    """Motion X (N,135) -> body pose (N,63) axis-angle of joints 1..21."""
    return rotation_6d_to_axis_angle(X[:, 9:].reshape(len(X), 21, 6)).reshape(len(X), 63)


@torch.no_grad()
def pose_kl(X: torch.Tensor, judge: VPoser) -> torch.Tensor:
    """Per-frame KL (N,) of motion X's body poses under ``judge``: the plausibility metric."""
    return judge.eval().kl(body_pose_aa(X.detach().float()))


# -- files ----------------------------------------------------------------------------------------


def default_path() -> str:
    return str(files("mi_msdi") / "data" / DEFAULT)


def _checkpoint_file(path: str) -> str:
    """An official VPoser v2 experiment folder's newest ``snapshots/*.ckpt`` (a file: itself)."""
    if os.path.isdir(path):
        ckpts = sorted(glob.glob(os.path.join(path, "snapshots", "*.ckpt")) + glob.glob(os.path.join(path, "*.ckpt")))
        if not ckpts:
            raise VPoserError(
                f"{path}: no snapshots/*.ckpt inside; give the VPoser v2 folder (e.g. V02_05) or its .ckpt"
            )
        return ckpts[-1]
    return path


def load_vposer(path: str | None = None) -> VPoser:
    """The shipped judge (``path`` None), an mi_msdi judge file, or official VPoser v2 weights (a
    Lightning ``.ckpt`` or its experiment folder), read as data only (:mod:`mi_msdi.safeload`)."""
    from ..safeload import UnsafeFileError, load_torch

    path = path or default_path()
    if not os.path.exists(path):
        raise VPoserError(
            f"{path}: VPoser weights not found; give an official VPoser v2 .ckpt (or its folder), "
            f"or train one with `mi-msdi train-vposer`"
        )
    file = _checkpoint_file(path)
    try:
        ck = load_torch(file, "VPoser weights")
    except UnsafeFileError as e:
        raise VPoserError(str(e)) from None
    if isinstance(ck, dict) and ck.get("format") == FORMAT and isinstance(ck.get("state_dict"), dict):
        state, info = ck["state_dict"], ck.get("info", {})
    else:  # official: a Lightning checkpoint, the weights under vp_model.
        if isinstance(ck, dict) and isinstance(ck.get("state_dict"), dict):
            ck = ck["state_dict"]
        if not isinstance(ck, dict):
            raise VPoserError(f"{file}: expected a state dict (VPoser v2 checkpoint)")
        state = {
            k.removeprefix("vp_model."): v
            for k, v in ck.items()
            if isinstance(k, str) and k.removeprefix("vp_model.").startswith(("encoder_net.", "decoder_net."))
        }
        info = {"source": "official VPoser v2", "path": os.path.abspath(file)}
    if not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise VPoserError(f"{file}: its state dict holds values that are not tensors; not VPoser v2 weights")
    state = {k: v.float() for k, v in state.items()}
    try:
        neurons, latent = state["encoder_net.2.weight"].shape[0], state["encoder_net.8.mu.weight"].shape[0]
    except KeyError:
        raise VPoserError(f"{path}: not VPoser v2 weights (no encoder_net.2 / encoder_net.8.mu)") from None
    model = VPoser(neurons, latent)
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as e:
        raise VPoserError(f"{path}: does not match VPoser v2's layout ({str(e).splitlines()[1].strip()})") from None
    model.info = info
    return model.eval()


def save_vposer(model: VPoser, path: str, info: dict | None = None) -> None:
    from ..io import atomic_write_bytes

    buf = io.BytesIO()
    sd = {k: v.half() if v.is_floating_point() else v for k, v in model.state_dict().items()}
    torch.save({"format": FORMAT, "state_dict": sd, "info": info or {}}, buf)
    atomic_write_bytes(path, buf.getvalue())


# -- training -------------------------------------------------------------------------------------


def corpus_poses(corpus: str, holdout: bool = False) -> torch.Tensor:
    """Every frame's body pose (M,63) of the corpus' training (or held-out) segments."""
    d = np.load(corpus)
    keep = d["holdout"] == holdout
    X, L = d["X"][keep], d["lengths"][keep]
    frames = np.concatenate([x[:n] for x, n in zip(X, L)])
    return body_pose_aa(torch.as_tensor(frames, dtype=torch.float32))


@dataclass
class VPoserTrainConfig:
    steps: int = bounded(6000, ge=1, le=10_000_000)  # Adam steps (~3.5 min on the 2 CPU cores)
    batch: int = bounded(512, ge=1, le=1_000_000)  # poses per step
    lr: float = bounded(1e-3, gt=0, le=10)  # Adam learning rate (cosine decay to 0)
    seed: int = bounded(0, ge=0, le=MAX_SEED)  # seed of initialisation and batches

    def __post_init__(self):
        try:
            check_ranges(self)
        except ValueError as e:
            raise VPoserError(f"train-vposer: {e}") from None


def train_vposer(corpus: str, out: str, cfg: VPoserTrainConfig | None = None, log=print) -> dict:
    """Fit the VPoser layout to the corpus' training poses: reconstruction of the joint rotations
    (squared Frobenius error per joint) + ``KL_WEIGHT`` x KL, Adam with cosine decay. Writes
    ``out`` and returns the held-out figures (mean KL of held-out vs. uniformly random poses).

    The retargeted captures never rotate some joints (toes, head, wrists: their skeletons have no
    such bones), which would make any rotation of them look impossible. Those joints get random
    rotations (``STILL_SPREAD``) in training, so the judge neither rewards nor punishes them, and
    every pose gets a little noise (``JITTER``) so that the KL grows smoothly away from the data."""
    cfg = cfg or VPoserTrainConfig()
    steps, batch, lr, seed = cfg.steps, cfg.batch, cfg.lr, cfg.seed
    torch.manual_seed(seed)
    poses = corpus_poses(corpus)
    held = corpus_poses(corpus, holdout=True)
    still = (poses.std(0) < 1e-3).float()  # (63,) components that never move in the corpus
    model = VPoser()
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    g = torch.Generator().manual_seed(seed)
    t0 = time.time()
    from ..body.rotations import axis_angle_to_matrix

    for step in range(steps):
        for group in opt.param_groups:
            group["lr"] = lr * 0.5 * (1 + math.cos(math.pi * step / steps))
        aa = poses[torch.randint(len(poses), (batch,), generator=g)]
        aa = aa + torch.randn(aa.shape, generator=g) * (JITTER + STILL_SPREAD * still)
        q = model.posterior(aa)
        rec = model.decode(q.rsample())
        target = axis_angle_to_matrix(aa.reshape(-1, 21, 3))
        loss_rec = ((rec - target) ** 2).sum((-1, -2)).mean()
        loss_kl = (0.5 * (q.scale**2 + q.loc**2 - 1) - torch.log(q.scale.clamp_min(1e-12))).sum(-1).mean()
        loss = loss_rec + KL_WEIGHT * loss_kl
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % 1000 == 0 or step == steps - 1:
            log(
                f"train-vposer: step {step}/{steps} rec {loss_rec.item():.4f} kl {loss_kl.item():.2f} "
                f"({time.time() - t0:.0f} s)"
            )
    model.eval()
    with torch.no_grad():
        rand = random_poses(len(held), g)
        info = {
            "corpus": os.path.basename(corpus),
            "frames": len(poses),
            "steps": steps,
            "still_joints": sorted({int(i) // 3 + 1 for i in still.nonzero()}),
            "seconds": round(time.time() - t0, 1),
            "kl_heldout": float(model.kl(held).mean()),
            "kl_train": float(model.kl(poses[: len(held)]).mean()),
            "kl_random": float(model.kl(rand).mean()),
        }
    save_vposer(model, out, info)
    log(f"train-vposer: wrote {out} ({info})")
    return info
