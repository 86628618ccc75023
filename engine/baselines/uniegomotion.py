"""UniEgoMotion (Akada et al.), the paper's baseline, rebuilt at our parameter counts.

Rebuilt from the paper and the public description of its network
(REFERENCES.md): a transformer decoder trained as a Gaussian DDPM with x0
prediction (engine.ddpm), pre-LN, dropout 0.1, no AdaLN. Per block

    x = x + SelfAttn(LN(x), keys/values x)               over [timestep token, motion tokens]
    x = x + CrossAttn(LN(x), keys/values context)        context = [timestep token, image tokens]
    x = x + FFN(x)   with FFN = LN, Linear(D, 2D), GELU, Linear(2D, D)

Keys and values are not normalised (only the queries pass the block's LayerNorm),
as in the public code, and there is no final LayerNorm before the output Linear.

What enters, from our Conditions (the same inputs every model receives):
- motion tokens: Linear(205 -> D)(x_t) + sinusoidal position of the frame (30 fps axis)
  + the head cue, Linear(18 -> D)(head_cue) where head_visible, a learned head mask
  embedding elsewhere (UniEgoMotion's "trajectory" condition, added per frame)
  + the clean visible motion frames, Linear(205 -> D)(motion_values) where
  motion_visible, a learned motion mask embedding elsewhere. They are *added* (our
  addition to the public network, which sees visible frames only through inpainting:
  the samplers and the trainer also hold x_t at the clean values there, engine.ddpm).
- image tokens: Linear(1280 -> D)(pooled ego features) where image_visible, a learned
  image mask embedding elsewhere, + the sinusoidal position of the frame's time on the
  30 fps motion axis (image_times_s * 30, fractional allowed).
- the timestep token: MLP(sinusoidal(t)) of the DDPM timestep t (0..999), first in both
  the self-attention sequence and the cross-attention context.
- text: none. UniEgoMotion has no text input; every text field is ignored.
Dropout 0.1 follows the positional encodings and sits in attention, after each
attention and in the FFN. Padded motion frames (padding_mask False) are never
attended; their outputs are junk that the loss removes.

Output: x1_hat (B, T, 205), the predicted clean motion (DDPM's x_0).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import torch
from torch import Tensor, nn

from engine.model import IMAGE_DIM, MOTION_FPS, TEXT_DIM, Conditions, ModelConfigError
from engine.motion import FEATURE_DIM, HEAD_CUE_DIM


class UniEgoMotionConfigError(ModelConfigError):
    """A UniEgoMotionConfig whose numbers do not fit together."""


@dataclass(frozen=True)
class UniEgoMotionConfig:
    """Sizes of the baseline. `width` is the token width; head dim = width / heads; FFN width = ff_mult * width."""

    width: int = 256
    heads: int = 4
    n_blocks: int = 12
    ff_mult: int = 2
    dropout: float = 0.1
    motion_dim: int = FEATURE_DIM
    head_cue_dim: int = HEAD_CUE_DIM
    text_dim: int = TEXT_DIM  # only to check the (ignored) text fields of Conditions
    image_dim: int = IMAGE_DIM
    t_max: int = 240
    max_image_frames: int = 80

    def __post_init__(self) -> None:
        for name in ("width", "heads", "n_blocks", "ff_mult", "motion_dim", "head_cue_dim", "text_dim", "image_dim",
                     "t_max", "max_image_frames"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise UniEgoMotionConfigError(f"UniEgoMotionConfig.{name} must be a positive int, got {value!r}")
        if self.width % self.heads:
            raise UniEgoMotionConfigError(
                f"UniEgoMotionConfig.width={self.width} is not divisible by heads={self.heads} "
                f"(remainder {self.width % self.heads}); pick a width that is a multiple of heads")
        if self.width % 2:
            raise UniEgoMotionConfigError(
                f"UniEgoMotionConfig.width={self.width} is odd; the sinusoidal encodings pair sin and cos channels")
        if not 0 <= self.dropout < 1:
            raise UniEgoMotionConfigError(f"UniEgoMotionConfig.dropout must be in [0, 1), got {self.dropout!r}")

    @property
    def image_grid(self) -> int:
        return 0  # pooled image features only (what Conditions.check and batching ask)

    @property
    def image_tokens_per_frame(self) -> int:
        return 1

    @property
    def text_token_dim(self) -> int:
        return self.text_dim  # MiniLM's last layer only (the text is ignored anyway)

    @property
    def head_dim(self) -> int:
        return self.width // self.heads

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> UniEgoMotionConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise UniEgoMotionConfigError(
                f"unknown UniEgoMotionConfig fields {unknown}; known fields are {sorted(known)}")
        return cls(**values)


UNIEGOMOTION_PRESETS: dict[str, UniEgoMotionConfig] = {
    "tiny": UniEgoMotionConfig(width=32, heads=2, n_blocks=2),  # tests
    # 10.1M parameters, within 1% of TripleStreamDiT small; head dim 64 as in the paper's network
    "small": UniEgoMotionConfig(width=256, heads=4, n_blocks=12),
    "paper": UniEgoMotionConfig(width=768, heads=12, n_blocks=12),  # the public network's size
}


def sinusoidal(positions: Tensor, dim: int) -> Tensor:
    """(...,) float positions -> (..., dim) encodings, sin on even and cos on odd channels,
    frequencies 10000^(-2i/dim) (the transformer's; fractional positions allowed)."""
    freqs = torch.exp(-math.log(10_000.0) * torch.arange(0, dim, 2, dtype=torch.float32,
                                                           device=positions.device) / dim)
    args = positions.float()[..., None] * freqs  # (..., dim/2)
    return torch.stack((args.sin(), args.cos()), dim=-1).flatten(-2)  # (..., dim/2, 2) -> (..., dim)


class Attention(nn.Module):
    """Pre-LN multi-head attention: LayerNorm on the queries only, keys/values as given."""

    def __init__(self, config: UniEgoMotionConfig):
        super().__init__()
        self.norm = nn.LayerNorm(config.width)
        self.attn = nn.MultiheadAttention(config.width, config.heads, dropout=config.dropout, batch_first=True)
        self.out_dropout = nn.Dropout(config.dropout)

    def forward(self, x: Tensor, kv: Tensor, key_mask: Tensor) -> Tensor:
        # x (B, S, D), kv (B, S', D), key_mask (B, S') bool True where attended
        out = self.attn(self.norm(x), kv, kv, key_padding_mask=~key_mask, need_weights=False)[0]
        return self.out_dropout(out)  # (B, S, D)


class DecoderBlock(nn.Module):
    """Self-attention over motion, cross-attention to the context, FFN; each a residual."""

    def __init__(self, config: UniEgoMotionConfig):
        super().__init__()
        D, p = config.width, config.dropout
        self.self_attn = Attention(config)
        self.cross_attn = Attention(config)
        self.ffn = nn.Sequential(
            nn.LayerNorm(D), nn.Linear(D, config.ff_mult * D), nn.GELU(), nn.Dropout(p),
            nn.Linear(config.ff_mult * D, D), nn.Dropout(p),
        )

    def forward(self, x: Tensor, x_mask: Tensor, context: Tensor, context_mask: Tensor) -> Tensor:
        x = x + self.self_attn(x, x, x_mask)  # (B, 1+T, D)
        x = x + self.cross_attn(x, context, context_mask)
        return x + self.ffn(x)


class UniEgoMotion(nn.Module):
    """x1_hat(x_t, t, y): (B, T, F) noisy motion, (B,) DDPM timesteps, Conditions -> (B, T, F) clean motion."""

    objective = "ddpm_x0"  # engine.ddpm: trained on x_t = q_sample(x1, t, eps), sampled by sample_ddpm
    config_class = UniEgoMotionConfig
    presets = UNIEGOMOTION_PRESETS
    ego_windows_only = True  # trained only on windows with ego frames, as the paper retrains it (engine.train)

    def __init__(self, config: UniEgoMotionConfig):
        super().__init__()
        self.config = config
        D = config.width
        self.motion_in = nn.Linear(config.motion_dim, D)
        self.motion_cond_in = nn.Linear(config.motion_dim, D)
        self.head_in = nn.Linear(config.head_cue_dim, D)
        self.image_in = nn.Linear(config.image_dim, D)
        self.time_in = nn.Sequential(nn.Linear(D, D), nn.SiLU(), nn.Linear(D, D))
        self.motion_mask_token = nn.Parameter(torch.randn(D) * 0.05)
        self.head_mask_token = nn.Parameter(torch.randn(D) * 0.05)
        self.image_mask_token = nn.Parameter(torch.randn(D) * 0.05)
        self.pos_dropout = nn.Dropout(config.dropout)
        self.blocks = nn.ModuleList([DecoderBlock(config) for _ in range(config.n_blocks)])
        self.out = nn.Linear(D, config.motion_dim)

    def forward(self, x_t: Tensor, t: Tensor, cond: Conditions) -> Tensor:
        cfg = self.config
        cond.check(cfg, x_t)
        B, T, _ = x_t.shape
        D = cfg.width
        padding = cond.padding_mask.bool()
        t = torch.as_tensor(t, device=x_t.device).reshape(-1).expand(B)

        # motion tokens (B, T, D): hidden values are replaced with torch.where, never multiplied
        motion_vis = (cond.motion_visible.bool() & padding)[..., None]  # (B, T, 1)
        head_vis = (cond.head_visible.bool() & padding)[..., None]  # (B, T, 1)
        frames = torch.arange(T, device=x_t.device, dtype=torch.float32)
        motion = self.pos_dropout(self.motion_in(x_t) + sinusoidal(frames, D))
        motion = (
            motion
            + torch.where(head_vis, self.head_in(torch.where(head_vis, cond.head_cue, 0.0)), self.head_mask_token)
            + torch.where(motion_vis, self.motion_cond_in(torch.where(motion_vis, cond.motion_values, 0.0)),
                          self.motion_mask_token)
        )

        # image tokens (B, N, D) at their times on the motion axis
        image_vis = cond.image_visible.bool()[..., None]  # (B, N, 1)
        image = torch.where(image_vis, self.image_in(torch.where(image_vis, cond.image_pooled, 0.0)),
                            self.image_mask_token)
        image = self.pos_dropout(image + sinusoidal(cond.image_times_s.float() * MOTION_FPS, D))

        time_token = self.time_in(sinusoidal(t.float(), D))[:, None]  # (B, 1, D)
        x = torch.cat((time_token, motion), dim=1)  # (B, 1+T, D)
        context = torch.cat((time_token, image), dim=1)  # (B, 1+N, D)
        always = torch.ones(B, 1, dtype=torch.bool, device=x_t.device)
        x_mask = torch.cat((always, padding), dim=1)  # (B, 1+T)
        context_mask = torch.ones(context.shape[:2], dtype=torch.bool, device=x_t.device)  # every slot (masked or not)
        for block in self.blocks:
            x = block(x, x_mask, context, context_mask)
        return self.out(x[:, 1:])  # (B, T, F)
