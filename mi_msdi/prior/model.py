"""The motion diffusion model: MDM's architecture (Tevet et al. 2023), configurable.

Input linear -> sinusoidal positions -> transformer encoder (sequence-first, as in MDM), with one
extra token in front = timestep embedding (pe[t] -> Linear -> SiLU -> Linear) + projected text
embedding; the output drops that token and a linear layer predicts x0. With
``MDMConfig.official()`` (latent 512, ff 1024, 8 layers, 4 heads, 263 features, CLIP 512) the
state-dict keys and shapes are the official ones (``input_process.poseEmbedding``,
``seqTransEncoder.layers.{i}...``, ``embed_timestep.time_embed.{0,2}``, ``embed_text``,
``output_process.poseFinal``, ``sequence_pos_encoder.pe``) so official checkpoints load.

Shapes: B batch, T frames, F features (135 for our X), D latent.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Literal

import torch
from torch import nn


@dataclass
class MDMConfig:
    nfeats: int = 135  # features per frame (HumanML3D: 263)
    latent_dim: int = 256  # transformer width
    ff_size: int = 1024  # feed-forward width of each layer
    num_layers: int = 4  # transformer encoder layers
    num_heads: int = 4  # attention heads
    dropout: float = 0.1  # dropout in the layers and on the positional encoding (MDM: 0.1)
    activation: Literal["gelu", "relu"] = "gelu"  # feed-forward activation ("gelu" or "relu")
    text_dim: int = 384  # all-MiniLM-L6-v2; CLIP ViT-B/32 is 512
    cond_mask_prob: float = 0.1  # share of training samples without their text (classifier-free guidance)
    max_len: int = 5000  # positional-encoding table length

    @classmethod
    def official(cls) -> "MDMConfig":
        """The official HumanML3D MDM configuration."""
        return cls(nfeats=263, latent_dim=512, ff_size=1024, num_layers=8, num_heads=4, text_dim=512)

    def to_dict(self) -> dict:
        return asdict(self)


class PositionalEncoding(nn.Module):
    def __init__(self, d: int, dropout: float, max_len: int):
        super().__init__()
        self.dropout = nn.Dropout(p=dropout)
        pos = torch.arange(max_len, dtype=torch.float32)[:, None]
        div = torch.exp(torch.arange(0, d, 2, dtype=torch.float32) * (-math.log(10000.0) / d))
        pe = torch.zeros(max_len, d)
        pe[:, 0::2] = torch.sin(pos * div)
        pe[:, 1::2] = torch.cos(pos * div)
        self.register_buffer("pe", pe[:, None, :], persistent=True)  # (max_len,1,D)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # x (S,B,D)
        return self.dropout(x + self.pe[: x.shape[0]])


class TimestepEmbedder(nn.Module):
    def __init__(self, d: int, pos: PositionalEncoding):
        super().__init__()
        self.sequence_pos_encoder = pos
        self.time_embed = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))

    def forward(self, t: torch.Tensor) -> torch.Tensor:  # (B,) -> (1,B,D)
        return self.time_embed(self.sequence_pos_encoder.pe[t]).permute(1, 0, 2)


class InputProcess(nn.Module):
    def __init__(self, nfeats: int, d: int):
        super().__init__()
        self.poseEmbedding = nn.Linear(nfeats, d)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B,T,F) -> (T,B,D)
        return self.poseEmbedding(x.permute(1, 0, 2))


class OutputProcess(nn.Module):
    def __init__(self, nfeats: int, d: int):
        super().__init__()
        self.poseFinal = nn.Linear(d, nfeats)

    def forward(self, h: torch.Tensor) -> torch.Tensor:  # (T,B,D) -> (B,T,F)
        return self.poseFinal(h).permute(1, 0, 2)


class MDM(nn.Module):
    """x0-predicting motion denoiser: ``forward(x_t (B,T,F), t (B,), text (B,text_dim),
    uncond (B,) bool)`` -> x0 (B,T,F). ``uncond`` drops the text (classifier-free guidance);
    in training the text is also dropped at random with ``cond_mask_prob``."""

    def __init__(self, cfg: MDMConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or MDMConfig()
        d = cfg.latent_dim
        self.input_process = InputProcess(cfg.nfeats, d)
        self.sequence_pos_encoder = PositionalEncoding(d, cfg.dropout, cfg.max_len)
        layer = nn.TransformerEncoderLayer(d, cfg.num_heads, cfg.ff_size, cfg.dropout, cfg.activation)
        self.seqTransEncoder = nn.TransformerEncoder(layer, cfg.num_layers, enable_nested_tensor=False)
        self.embed_timestep = TimestepEmbedder(d, self.sequence_pos_encoder)
        self.embed_text = nn.Linear(cfg.text_dim, d)
        self.output_process = OutputProcess(cfg.nfeats, d)

    def forward(
        self,
        x: torch.Tensor,
        t: torch.Tensor,
        text: torch.Tensor | None = None,
        uncond: torch.Tensor | None = None,
        pad_mask: torch.Tensor | None = None,
        token_bias: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``token_bias`` (B,T,D), optional, is added to the frame tokens before the positional
        encoding (how :class:`mi_msdi.prior.prior.Denoiser` marks known channels)."""
        B = x.shape[0]
        emb = self.embed_timestep(t)  # (1,B,D)
        if text is not None:
            keep = torch.ones(B, 1, device=x.device)
            if uncond is not None:
                keep = keep * (~uncond).float()[:, None]
            if self.training and self.cfg.cond_mask_prob > 0:
                keep = keep * (torch.rand(B, 1, device=x.device) >= self.cfg.cond_mask_prob).float()
            emb = emb + self.embed_text(text * keep)[None]
        tokens = self.input_process(x)  # (T,B,D)
        if token_bias is not None:
            tokens = tokens + token_bias.permute(1, 0, 2)
        h = torch.cat([emb, tokens], 0)  # (1+T,B,D)
        h = self.sequence_pos_encoder(h)
        if pad_mask is not None:  # (B,T) True = padding
            pad_mask = torch.cat([torch.zeros(B, 1, dtype=torch.bool, device=x.device), pad_mask], 1)
        h = self.seqTransEncoder(h, src_key_padding_mask=pad_mask)[1:]
        return self.output_process(h)


def load_official_state_dict(model: MDM, state: dict) -> tuple[list[str], list[str]]:
    """Load an official MDM checkpoint the way its loader does: EMA checkpoints hold
    ``{'model', 'model_avg'}`` (the average is used), ``clip_model.*`` and the positional
    encodings are dropped, then ``strict=False``. Returns (missing, unexpected) keys."""
    if "model_avg" in state:
        state = state["model_avg"]
    elif "model" in state and isinstance(state["model"], dict):
        state = state["model"]
    state = {
        k: v
        for k, v in state.items()
        if not k.startswith("clip_model.")
        and k not in ("sequence_pos_encoder.pe", "embed_timestep.sequence_pos_encoder.pe")
    }
    res = model.load_state_dict(state, strict=False)
    return list(res.missing_keys), list(res.unexpected_keys)
