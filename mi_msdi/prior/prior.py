"""The motion prior: an MDM denoiser with its normalisation, schedule and text encoder, plus
training (``mi-msdi train-prior``) and sampling with root-trajectory inpainting.

The shipped checkpoint (``mi_msdi/data/prior.pt``) is loaded by default; a user's official MDM
checkpoint loads into ``MDMConfig.official()`` with :func:`mi_msdi.prior.model.load_official_state_dict`
(it then also needs HumanML3D features and CLIP: not the X representation used here).
"""

from __future__ import annotations

import copy
import io
import math
import os
import time
from dataclasses import asdict, dataclass
from importlib.resources import files

import numpy as np
import torch

from ..body.motion import DIM, FPS, canonical_6d
from .diffusion import Inpaint, Schedule, guided_x0, sample
from .model import MDM, MDMConfig
from .text import MiniLMEncoder, TextEncoder

DEFAULT_CHECKPOINT = "prior.pt"


class PriorError(RuntimeError):
    pass


def default_checkpoint() -> str:
    return str(files("mi_msdi") / "data" / DEFAULT_CHECKPOINT)


@dataclass
class TrainConfig:
    steps: int = 6000
    batch: int = 64
    lr: float = 2e-4
    weight_decay: float = 0.0
    warmup: int = 200
    ema: float = 0.999
    seed: int = 0
    log_every: int = 100
    grad_clip: float = 1.0


class MotionPrior:
    """A trained denoiser over normalised X windows."""

    def __init__(self, model: MDM, mean: torch.Tensor, std: torch.Tensor, window: int,
                 text_encoder: TextEncoder | None = None, info: dict | None = None):
        self.model = model.eval()
        self.mean, self.std = mean.float(), std.float()
        self.window = int(window)
        self.schedule = Schedule.cosine(1000)
        self._text = text_encoder
        self.info = info or {}

    # -- text ------------------------------------------------------------------------------------
    @property
    def text_encoder(self) -> TextEncoder:
        if self._text is None:
            self._text = MiniLMEncoder()
        return self._text

    def embed(self, texts: list[str]) -> torch.Tensor:
        return self.text_encoder(texts)

    # -- normalisation ---------------------------------------------------------------------------
    def normalise(self, X: torch.Tensor) -> torch.Tensor:
        return (X - self.mean) / self.std

    def denormalise(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.std + self.mean

    # -- denoising -------------------------------------------------------------------------------
    def denoise(self, x_t: torch.Tensor, t: torch.Tensor, text_emb: torch.Tensor | None,
                guidance: float = 2.5) -> torch.Tensor:
        """x0 prediction (normalised) for x_t (B,T,F) at timesteps t (B,)."""
        return guided_x0(self.model, x_t, t, text_emb, guidance)

    def sample(self, text: str | list[str], frames: int | None = None, n: int = 1, guidance: float = 2.5,
               steps: int = 50, eta: float = 0.0, trajectory: torch.Tensor | None = None,
               trajectory_mask=(1.0, 0.0, 1.0), seed: int | None = 0,
               init: torch.Tensor | None = None, init_t: int | None = None) -> torch.Tensor:
        """Sample n motions X (n,frames,135). ``trajectory`` (frames,3) imposes the root
        translation with weights ``trajectory_mask`` — per axis (3,) or per frame and axis
        (frames,3); default x and z fixed, height free — at every step (PriorMDM-style
        inpainting)."""
        frames = frames or self.window
        texts = [text] * n if isinstance(text, str) else list(text)
        emb = self.embed(texts)
        gen = torch.Generator().manual_seed(seed) if seed is not None else None
        inpaint = None
        if trajectory is not None:
            traj = torch.as_tensor(trajectory, dtype=torch.float32)
            if traj.shape != (frames, 3):
                raise PriorError(f"trajectory must have shape ({frames}, 3), got {tuple(traj.shape)}")
            value = torch.zeros(len(texts), frames, DIM)
            value[..., :3] = traj
            mask = torch.zeros(len(texts), frames, DIM)
            mask[..., :3] = torch.as_tensor(trajectory_mask, dtype=torch.float32).expand(frames, 3)
            inpaint = Inpaint(self.normalise(value) * (mask > 0), mask)
        init_n = self.normalise(init) if init is not None else None
        x = sample(self.model, self.schedule, (len(texts), frames, DIM), emb, guidance=guidance, steps=steps,
                   eta=eta, inpaint=inpaint, init=init_n, init_t=init_t, generator=gen)
        X = self.denormalise(x)
        return torch.stack([canonical_6d(m) for m in X])

    # -- files -----------------------------------------------------------------------------------
    def save(self, path: str) -> None:
        from ..io import atomic_write_bytes

        buf = io.BytesIO()
        state = {k: v.half() if v.is_floating_point() else v for k, v in self.model.state_dict().items()
                 if k not in ("sequence_pos_encoder.pe", "embed_timestep.sequence_pos_encoder.pe")}
        torch.save({"format": "mi_msdi-prior-1", "config": self.model.cfg.to_dict(), "state_dict": state,
                    "mean": self.mean, "std": self.std, "window": self.window, "fps": FPS,
                    "text_encoder": getattr(self._text, "name", "all-MiniLM-L6-v2"), "info": self.info}, buf)
        atomic_write_bytes(path, buf.getvalue())

    @classmethod
    def load(cls, path: str | None = None, text_encoder: TextEncoder | None = None) -> "MotionPrior":
        path = path or default_checkpoint()
        if not os.path.isfile(path):
            raise PriorError(f"{path}: prior checkpoint not found; train one with `mi-msdi train-prior` or "
                             f"reinstall mi_msdi (it ships mi_msdi/data/prior.pt)")
        try:
            ck = torch.load(path, map_location="cpu", weights_only=False)
        except Exception as e:  # noqa: BLE001
            raise PriorError(f"{path}: not a readable prior checkpoint ({e})") from None
        if not isinstance(ck, dict) or ck.get("format") != "mi_msdi-prior-1":
            raise PriorError(f"{path}: not an mi_msdi prior checkpoint (for official MDM checkpoints use "
                             f"mi_msdi.prior.model.load_official_state_dict)")
        model = MDM(MDMConfig(**ck["config"]))
        missing, unexpected = model.load_state_dict({k: v.float() for k, v in ck["state_dict"].items()},
                                                    strict=False)
        missing = [k for k in missing if not k.endswith(".pe")]
        if missing or unexpected:
            raise PriorError(f"{path}: checkpoint does not match its config (missing {missing[:3]}, "
                             f"unexpected {unexpected[:3]})")
        return cls(model, ck["mean"], ck["std"], ck["window"], text_encoder, ck.get("info", {}))


# ---------------------------------------------------------------------------------------------
# training
# ---------------------------------------------------------------------------------------------

def _lr_at(step: int, cfg: TrainConfig) -> float:
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    p = (step - cfg.warmup) / max(1, cfg.steps - cfg.warmup)
    return cfg.lr * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * p)))


def train_prior(corpus: str, out: str, model_cfg: MDMConfig | None = None, cfg: TrainConfig | None = None,
                text_encoder: TextEncoder | None = None, progress: bool = True, log=print,
                checkpoint_every: int = 500) -> MotionPrior:
    """Train on a corpus built by :mod:`mi_msdi.prior.corpus`; deterministic for a seed (on CPU,
    single thread count). Writes ``out`` (EMA weights) and ``out + '.log.json'``; resumes from
    ``out + '.resume'`` when it exists."""
    import json

    cfg = cfg or TrainConfig()
    model_cfg = model_cfg or MDMConfig()
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    d = np.load(corpus)
    train = ~d["holdout"]
    X = torch.from_numpy(d["X"][train])  # (M,T,F)
    texts = [t.split("|") for t in d["texts"][train]]
    mean = X.reshape(-1, DIM).mean(0)
    std = X.reshape(-1, DIM).std(0).clamp_min(1e-2)
    vocab = sorted({p for ts in texts for p in ts})
    enc = text_encoder or MiniLMEncoder()
    table = enc(vocab)
    vocab_idx = {p: i for i, p in enumerate(vocab)}
    choices = [[vocab_idx[p] for p in ts] for ts in texts]
    model = MDM(model_cfg)
    ema = copy.deepcopy(model).eval()
    for p in ema.parameters():
        p.requires_grad_(False)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = Schedule.cosine(1000)
    gen = torch.Generator().manual_seed(cfg.seed)
    start, history = 0, []
    resume = out + ".resume"
    if os.path.isfile(resume):
        st = torch.load(resume, map_location="cpu", weights_only=False)
        model.load_state_dict(st["model"])
        ema.load_state_dict(st["ema"])
        opt.load_state_dict(st["opt"])
        gen.set_state(st["gen"])
        torch.set_rng_state(st["torch_rng"])
        start, history = st["step"], st["history"]
        log(f"train-prior: resuming at step {start}")
    xn = (X - mean) / std
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.steps, initial=start, desc="train-prior", unit="step")
    t0, running = time.time(), None
    model.train()
    for step in range(start, cfg.steps):
        idx = torch.randint(0, len(xn), (cfg.batch,), generator=gen)
        x0 = xn[idx]
        pick = [choices[i][int(torch.randint(0, len(choices[i]), (1,), generator=gen))] for i in idx.tolist()]
        emb = table[pick]
        t = torch.randint(0, sched.T, (cfg.batch,), generator=gen)
        noise = torch.randn(x0.shape, generator=gen)
        pred = model(sched.q_sample(x0, t, noise), t, emb)
        loss = torch.nn.functional.mse_loss(pred, x0)
        for g in opt.param_groups:
            g["lr"] = _lr_at(step, cfg)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        opt.step()
        with torch.no_grad():
            for pe, pm in zip(ema.parameters(), model.parameters()):
                pe.mul_(cfg.ema).add_(pm.detach(), alpha=1 - cfg.ema)
        running = loss.item() if running is None else 0.98 * running + 0.02 * loss.item()
        if bar is not None:
            bar.update()
            bar.set_postfix(loss=f"{running:.4f}")
        if (step + 1) % cfg.log_every == 0:
            history.append({"step": step + 1, "loss": running, "seconds": time.time() - t0})
        if checkpoint_every and (step + 1) % checkpoint_every == 0 and step + 1 < cfg.steps:
            buf = io.BytesIO()
            torch.save({"model": model.state_dict(), "ema": ema.state_dict(), "opt": opt.state_dict(),
                        "gen": gen.get_state(), "torch_rng": torch.get_rng_state(), "step": step + 1,
                        "history": history}, buf)
            from ..io import atomic_write_bytes

            atomic_write_bytes(resume, buf.getvalue())
    if bar is not None:
        bar.close()
    info = {"corpus": os.path.basename(corpus), "train_windows": int(len(X)), "steps": cfg.steps,
            "train": asdict(cfg), "history": history, "final_loss": running,
            "text_vocab": len(vocab)}
    prior = MotionPrior(ema, mean, std, int(d["window"]), enc, info)
    prior.save(out)
    with open(out + ".log.json", "w") as f:
        json.dump(info, f, indent=1)
    if os.path.isfile(resume):
        os.unlink(resume)
    log(f"train-prior: {cfg.steps} steps, final loss {running:.4f} -> {out}")
    return prior
