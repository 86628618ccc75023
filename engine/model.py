"""The EgoPriMo network: a Triple-stream DiT predicting the flow-matching velocity.

Read top to bottom: the config and its presets, the conditions the network takes,
the helpers (sinusoidal embeddings, RoPE, attention), the blocks, the embedders of
the conditions, and the two models:

- `TripleStreamDiT` (the paper's model, sec. 3.3): motion / image / text streams,
  each with its own input projection, QKV, output projection and MLP, exchanging
  information through joint attention over the concatenated q/k/v; then
  single-stream blocks over the concatenated tokens; the fused motion tokens give
  the velocity (B, T, 205).
- `SingleStreamConcatDiT` (the ablation of table "single-stream concat"): the same
  embedders, all tokens concatenated from the input, single-stream blocks only.

Token positions. Motion token t sits at position t (motion frames, 30 fps). An
image frame taken at time s seconds sits at position s * 30 (fractional allowed,
e.g. the 10 fps ego frames fall on every third motion frame); every token of that
frame (pooled vector and grid cells) shares it. Both get 1D RoPE on the time axis;
text tokens get none (angle 0, the identity rotation) and keep the positional
structure of the language encoder.

Hidden and missing conditions. Every one is replaced by a learned token, so a
hidden value cannot reach the output:
- motion frames: the clean frames given as conditions enter through their own
  projection, `motion_cond_in(x_clean)`, at visible frames and a learned
  `motion_mask_token` elsewhere (the sum of projections is a Linear over the
  concatenation [x_tau, x_clean * vis, vis] with the hidden slot learned);
- per-frame head cues: `head_in(cue)` at visible frames, `head_mask_token` elsewhere;
- image tokens: `image_mask_token`, per token;
- text: `text_mask_token` at every token position with only the first attended,
  and a learned "no sentence" vector in place of the pooled embedding;
- the head-cue summary of the global vector: a learned "no head cue" vector when
  no frame's cue is visible.
Padded frames (padding_mask False) are never attended; their outputs are junk
that the loss (p_t) removes.

The global vector: MLP(sinusoidal(1000 tau)) + Linear(mean visible head cue)
+ Linear(sinusoidal(duration in frames)) + Linear(pooled sentence embedding). It
modulates every block by AdaLN-Zero (shift / scale / gate, per stream in the
triple-stream blocks). Modulations and the final layer start at zero, so the
untrained network outputs exactly zero.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from dataclasses import replace as dataclass_replace

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from engine.errors import EgoPriMoError
from engine.motion import FEATURE_DIM, HEAD_CUE_DIM

MOTION_FPS = 30.0  # motion frames per second: the time axis of RoPE
IMAGE_FPS = 10.0  # egocentric frames per second
TEXT_DIM = 384  # MiniLM tokens and pooled sentence embedding (engine.encoders.text)
IMAGE_DIM = 1280  # EfficientNet-Lite0 features (engine.encoders.image)


class ModelConfigError(EgoPriMoError, ValueError):
    """A ModelConfig whose numbers do not fit together."""


class ConditionsError(EgoPriMoError, ValueError):
    """Conditions whose shapes do not match the model or each other."""


# ----------------------------------------------------------------------------- config


@dataclass(frozen=True)
class ModelConfig:
    """Sizes of the network. `width` is the token width; head dim = width / heads."""

    width: int = 192
    heads: int = 6
    n_triple_blocks: int = 2
    n_single_blocks: int = 2
    mlp_ratio: float = 4.0
    motion_dim: int = FEATURE_DIM  # features per motion frame (egoprimo-motion-v1)
    head_cue_dim: int = HEAD_CUE_DIM  # per-frame head-pose cue (engine.motion.head_cue)
    text_dim: int = TEXT_DIM
    # text tokens also carry MiniLM's embedding-layer features (engine.encoders.text): left vs right
    text_word_tokens: bool = False
    image_dim: int = IMAGE_DIM
    image_grid: int = 0  # g: each image frame adds g*g grid tokens to its pooled token; 0 = pooled only
    # image features are standardised per channel (buffers embed.image_mean / image_std, the
    # training data's statistics, set by engine.train) before the image projection
    image_standardize: bool = False
    t_max: int = 240  # motion frames per window (8 s at 30 fps)
    max_image_frames: int = 80  # ego frames per window (8 s at 10 fps)
    rope_theta: float = 10_000.0
    qk_norm: bool = True

    def __post_init__(self) -> None:
        positive = ("width", "heads", "motion_dim", "head_cue_dim", "text_dim", "image_dim", "t_max",
                    "max_image_frames")
        for name in positive:
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ModelConfigError(f"ModelConfig.{name} must be a positive int, got {value!r}")
        for name in ("n_triple_blocks", "n_single_blocks", "image_grid"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 0:
                raise ModelConfigError(f"ModelConfig.{name} must be an int >= 0, got {value!r}")
        if self.image_grid > 7:
            raise ModelConfigError(f"ModelConfig.image_grid={self.image_grid}: the image encoder's final map is 7 x 7, "
                                   f"so a grid has at most 7 x 7 cells")
        if self.n_triple_blocks + self.n_single_blocks < 1:
            raise ModelConfigError("ModelConfig needs at least one block, got n_triple_blocks=0 and n_single_blocks=0")
        if self.width % self.heads:
            raise ModelConfigError(
                f"ModelConfig.width={self.width} is not divisible by heads={self.heads} "
                f"(remainder {self.width % self.heads}); pick a width that is a multiple of heads"
            )
        if self.head_dim % 2:
            raise ModelConfigError(
                f"head dim width/heads = {self.width}/{self.heads} = {self.head_dim} is odd; "
                f"RoPE rotates pairs of channels and needs an even head dim"
            )
        if not self.mlp_ratio > 0 or int(self.width * self.mlp_ratio) < 1:
            raise ModelConfigError(f"ModelConfig.mlp_ratio must be > 0, got {self.mlp_ratio!r}")
        if not self.rope_theta > 1:
            raise ModelConfigError(f"ModelConfig.rope_theta must be > 1, got {self.rope_theta!r}")

    @property
    def text_token_dim(self) -> int:
        """Features per text token: MiniLM's last layer, then its embedding layer when text_word_tokens."""
        return self.text_dim * (2 if self.text_word_tokens else 1)

    @property
    def head_dim(self) -> int:
        return self.width // self.heads

    @property
    def mlp_width(self) -> int:
        return int(self.width * self.mlp_ratio)

    @property
    def image_tokens_per_frame(self) -> int:
        return 1 + self.image_grid**2  # pooled + grid cells

    @property
    def max_image_tokens(self) -> int:
        return self.max_image_frames * self.image_tokens_per_frame

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> ModelConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ModelConfigError(f"unknown ModelConfig fields {unknown}; known fields are {sorted(known)}")
        return cls(**values)


PRESETS: dict[str, ModelConfig] = {
    "tiny": ModelConfig(width=32, heads=2, n_triple_blocks=1, n_single_blocks=1, text_word_tokens=True,
                        image_standardize=True),  # tests
    # the CPU default; wider than the 205 motion features, so the output layer can span them all
    "small": ModelConfig(width=256, heads=8, n_triple_blocks=2, n_single_blocks=2, text_word_tokens=True,
                         image_standardize=True),
    "paper": ModelConfig(width=1024, heads=16, n_triple_blocks=16, n_single_blocks=16,  # sec. 4.1
                         text_word_tokens=True, image_standardize=True),
}

# The single-stream ablation at the Triple-stream DiT's parameter count, as an equal-budget
# comparison asks: the same width and embedders, every block single-stream and more of them
# (a triple block holds three streams' weights, so the same depth would have half the
# parameters: 5.1 M against 10.2 M at small).
SINGLE_CONCAT_PRESETS: dict[str, ModelConfig] = {
    "tiny": PRESETS["tiny"],  # tests: the same depth
    "small": dataclass_replace(PRESETS["small"], n_triple_blocks=0, n_single_blocks=9),  # 10.0 M (DiT 10.2 M)
    "paper": dataclass_replace(PRESETS["paper"], n_triple_blocks=0, n_single_blocks=74),  # 1171 M (DiT 1165 M)
}


# ----------------------------------------------------------------------------- conditions


_PER_FRAME_FIELDS = ("padding_mask", "motion_visible", "motion_values", "head_cue", "head_visible")  # (B, T, ...)


@dataclass(frozen=True)
class Conditions:
    """Everything the velocity field is conditioned on (y of eq. 1), batched.

    Bool masks are True where a value is visible (or, for padding_mask, real).
    Values under a False mask are ignored: they never reach the output.
    """

    padding_mask: Tensor  # (B, T) bool, True on real frames (p_t); the duration is its sum / 30 fps
    motion_visible: Tensor  # (B, T) bool, frames given as clean conditions
    motion_values: Tensor  # (B, T, F) clean motion x1, read where motion_visible
    head_cue: Tensor  # (B, T, 18) per-frame head-pose cue, read where head_visible
    head_visible: Tensor  # (B, T) bool
    image_pooled: Tensor  # (B, N, 1280) one vector per ego frame, read where image_visible
    image_times_s: Tensor  # (B, N) float, seconds from the window's first frame
    image_visible: Tensor  # (B, N) bool
    text_tokens: Tensor  # (B, L, Dt) token features (Dt = config.text_token_dim), read where text_visible
    text_token_mask: Tensor  # (B, L) bool, True on real tokens
    text_pooled: Tensor  # (B, 384) sentence embedding, read where text_visible
    text_visible: Tensor  # (B,) bool
    image_grid: Tensor | None = None  # (B, N, g, g, 1280) spatial features when config.image_grid > 0

    @property
    def batch(self) -> int:
        return self.padding_mask.shape[0]

    @classmethod
    def hidden(
        cls, config: ModelConfig, batch: int, n_valid: int | None = None, n_images: int | None = None,
        text_len: int = 1, device: torch.device | str = "cpu",
    ) -> Conditions:
        """Conditions with every stream hidden (unconditional generation of n_valid frames).

        Image slots sit at the 10 fps ego-frame times; fill in what a task shows."""
        T = config.t_max
        n_valid = T if n_valid is None else n_valid
        n_images = config.max_image_frames if n_images is None else n_images
        g = config.image_grid
        frames = torch.arange(T, device=device)
        return cls(
            padding_mask=(frames < n_valid).expand(batch, T).clone(),
            motion_visible=torch.zeros(batch, T, dtype=torch.bool, device=device),
            motion_values=torch.zeros(batch, T, config.motion_dim, device=device),
            head_cue=torch.zeros(batch, T, config.head_cue_dim, device=device),
            head_visible=torch.zeros(batch, T, dtype=torch.bool, device=device),
            image_pooled=torch.zeros(batch, n_images, config.image_dim, device=device),
            image_times_s=(torch.arange(n_images, device=device) / IMAGE_FPS).expand(batch, n_images).clone(),
            image_visible=torch.zeros(batch, n_images, dtype=torch.bool, device=device),
            text_tokens=torch.zeros(batch, text_len, config.text_token_dim, device=device),
            text_token_mask=torch.ones(batch, text_len, dtype=torch.bool, device=device),
            text_pooled=torch.zeros(batch, config.text_dim, device=device),
            text_visible=torch.zeros(batch, dtype=torch.bool, device=device),
            image_grid=torch.zeros(batch, n_images, g, g, config.image_dim, device=device) if g else None,
        )

    def replace(self, **changes) -> Conditions:
        """A copy with some fields changed."""
        return dataclass_replace(self, **changes)

    def without_padded_tail(self) -> Conditions:
        """The same conditions cut after the last frame that is real in any sample: (B, T' <= T).
        Exact, not an approximation: padded frames are never attended (key_mask), and RoPE
        positions count from the first frame, so the real frames' velocities do not change;
        a short window then costs what its length costs (sampling a 4 s answer, not 8 s)."""
        real = self.padding_mask.any(dim=0).nonzero()
        T = int(real.max()) + 1 if len(real) else self.padding_mask.shape[1]
        return self.replace(**{name: getattr(self, name)[:, :T] for name in _PER_FRAME_FIELDS})

    @staticmethod
    def cat(parts: list[Conditions]) -> Conditions:
        """Conditions of equal shapes stacked along the batch: (B1 + B2 + ..., ...)."""
        fields = {}
        for name in Conditions.__dataclass_fields__:
            values = [getattr(p, name) for p in parts]
            fields[name] = None if any(v is None for v in values) else torch.cat(values, dim=0)
        return Conditions(**fields)

    def check(self, config: ModelConfig, x_tau: Tensor) -> None:
        """Raise ConditionsError naming the first field whose shape does not fit."""
        B, T, Fm = x_tau.shape
        N = self.image_pooled.shape[1] if self.image_pooled.ndim == 3 else -1
        L = self.text_tokens.shape[1] if self.text_tokens.ndim == 3 else -1
        g, D_img = config.image_grid, config.image_dim
        expected = {
            "padding_mask": (B, T), "motion_visible": (B, T), "motion_values": (B, T, config.motion_dim),
            "head_cue": (B, T, config.head_cue_dim), "head_visible": (B, T),
            "image_pooled": (B, N, D_img), "image_times_s": (B, N), "image_visible": (B, N),
            "text_tokens": (B, L, config.text_token_dim), "text_token_mask": (B, L),
            "text_pooled": (B, config.text_dim), "text_visible": (B,),
        }
        if Fm != config.motion_dim or T > config.t_max:
            raise ConditionsError(
                f"x_tau has shape {tuple(x_tau.shape)}; the model takes (B, T <= {config.t_max}, {config.motion_dim})"
            )
        for name, shape in expected.items():
            got = tuple(getattr(self, name).shape)
            if got != shape:
                raise ConditionsError(
                    f"Conditions.{name} has shape {got}, expected {shape} (B={B}, T={T}, N={N}, L={L})")
        if N > config.max_image_frames:
            raise ConditionsError(f"{N} image frames given, the model takes at most {config.max_image_frames}")
        if g and (self.image_grid is None or tuple(self.image_grid.shape) != (B, N, g, g, D_img)):
            got = None if self.image_grid is None else tuple(self.image_grid.shape)
            raise ConditionsError(
                f"Conditions.image_grid is {got}, the model (image_grid={g}) needs {(B, N, g, g, D_img)}")
        if L < 1:
            raise ConditionsError("Conditions.text_tokens needs at least one token slot (L >= 1), got L=0")
        if not bool(self.padding_mask.any(dim=1).all()):
            raise ConditionsError("every sample needs at least one real frame; a padding_mask row is all False")


# ----------------------------------------------------------------------------- helpers


def timestep_embedding(t: Tensor, dim: int, max_period: float = 10_000.0, time_factor: float = 1000.0) -> Tensor:
    """Sinusoidal embedding (B,) -> (B, dim) of time_factor * t."""
    t = time_factor * t.float()
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    args = t[:, None] * freqs[None]  # (B, half)
    return torch.cat([torch.cos(args), torch.sin(args)], dim=-1)  # (B, dim)


def rope_angles(positions: Tensor, head_dim: int, theta: float) -> Tensor:
    """Rotation angles (B, S) positions -> (B, 1, S, head_dim/2); position 0 is the identity."""
    freqs = theta ** (-torch.arange(0, head_dim, 2, dtype=torch.float32, device=positions.device) / head_dim)
    return (positions.float()[..., None] * freqs)[:, None]  # (B, 1, S, hd/2)


def apply_rope(x: Tensor, angles: Tensor) -> Tensor:
    """Rotate channel pairs (2i, 2i+1) of x (B, H, S, hd) by angles (B, 1, S, hd/2)."""
    x_pairs = x.float().reshape(*x.shape[:-1], -1, 2)  # (B, H, S, hd/2, 2)
    x_even, x_odd = x_pairs.unbind(-1)
    cos, sin = angles.cos(), angles.sin()
    rotated = torch.stack([x_even * cos - x_odd * sin, x_even * sin + x_odd * cos], dim=-1)  # (B, H, S, hd/2, 2)
    return rotated.flatten(-2).type_as(x)  # (B, H, S, hd)


def attention(q: Tensor, k: Tensor, v: Tensor, angles: Tensor, key_mask: Tensor) -> Tensor:
    """Joint attention: q, k, v (B, H, S, hd), RoPE angles, key_mask (B, S) bool -> (B, S, H*hd)."""
    q, k = apply_rope(q, angles), apply_rope(k, angles)
    x = F.scaled_dot_product_attention(q, k, v, attn_mask=key_mask[:, None, None, :])  # (B, H, S, hd)
    B, H, S, hd = x.shape
    return x.transpose(1, 2).reshape(B, S, H * hd)  # b h s d -> b s (h d)


def split_heads(qkv: Tensor, heads: int) -> tuple[Tensor, Tensor, Tensor]:
    """(B, S, 3*H*hd) -> three (B, H, S, hd)  [b s (k h d) -> k b h s d]."""
    B, S, _ = qkv.shape
    q, k, v = qkv.reshape(B, S, 3, heads, -1).permute(2, 0, 3, 1, 4)
    return q, k, v


def modulate(x: Tensor, shift: Tensor, scale: Tensor) -> Tensor:
    return x * (1 + scale) + shift  # (B, S, D), shift/scale (B, 1, D)


# ----------------------------------------------------------------------------- blocks


@dataclass
class ModulationOut:
    shift: Tensor  # (B, 1, D)
    scale: Tensor  # (B, 1, D)
    gate: Tensor  # (B, 1, D)


class Modulation(nn.Module):
    """AdaLN-Zero: the global vector (B, D) -> one (double=False) or two (shift, scale, gate)."""

    def __init__(self, width: int, double: bool):
        super().__init__()
        self.multiplier = 6 if double else 3
        self.lin = nn.Linear(width, self.multiplier * width)

    def forward(self, vec: Tensor) -> tuple[ModulationOut, ModulationOut | None]:
        out = self.lin(F.silu(vec))[:, None, :].chunk(self.multiplier, dim=-1)  # each (B, 1, D)
        return ModulationOut(*out[:3]), ModulationOut(*out[3:]) if self.multiplier == 6 else None


class QKNorm(nn.Module):
    """RMS-normalise queries and keys per head (as in flux); identity when disabled."""

    def __init__(self, head_dim: int, enabled: bool):
        super().__init__()
        self.query_norm = nn.RMSNorm(head_dim, eps=1e-6) if enabled else nn.Identity()
        self.key_norm = nn.RMSNorm(head_dim, eps=1e-6) if enabled else nn.Identity()

    def forward(self, q: Tensor, k: Tensor, v: Tensor) -> tuple[Tensor, Tensor]:
        return self.query_norm(q).to(v), self.key_norm(k).to(v)


class StreamAttention(nn.Module):
    """A stream's QKV projection, QK norm and output projection (attention itself is joint)."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.heads = config.heads
        self.qkv = nn.Linear(config.width, 3 * config.width)
        self.norm = QKNorm(config.head_dim, config.qk_norm)
        self.proj = nn.Linear(config.width, config.width)

    def qkv_heads(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        q, k, v = split_heads(self.qkv(x), self.heads)  # each (B, H, S, hd)
        q, k = self.norm(q, k, v)
        return q, k, v


def mlp(config: ModelConfig) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(config.width, config.mlp_width),
        nn.GELU(approximate="tanh"),
        nn.Linear(config.mlp_width, config.width),
    )


def layer_norm(width: int) -> nn.LayerNorm:
    return nn.LayerNorm(width, elementwise_affine=False, eps=1e-6)


class TripleStreamBlock(nn.Module):
    """Motion, image and text streams with their own weights, one joint attention."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        D = config.width
        self.motion_mod = Modulation(D, double=True)
        self.motion_norm1 = layer_norm(D)
        self.motion_attn = StreamAttention(config)
        self.motion_norm2 = layer_norm(D)
        self.motion_mlp = mlp(config)

        self.image_mod = Modulation(D, double=True)
        self.image_norm1 = layer_norm(D)
        self.image_attn = StreamAttention(config)
        self.image_norm2 = layer_norm(D)
        self.image_mlp = mlp(config)

        self.text_mod = Modulation(D, double=True)
        self.text_norm1 = layer_norm(D)
        self.text_attn = StreamAttention(config)
        self.text_norm2 = layer_norm(D)
        self.text_mlp = mlp(config)

    def forward(
        self, motion: Tensor, image: Tensor, text: Tensor, vec: Tensor, angles: Tensor, key_mask: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        # motion (B, T, D), image (B, N, D), text (B, L, D); angles and key_mask over T + N + L
        motion_mod1, motion_mod2 = self.motion_mod(vec)
        image_mod1, image_mod2 = self.image_mod(vec)
        text_mod1, text_mod2 = self.text_mod(vec)

        motion_q, motion_k, motion_v = self.motion_attn.qkv_heads(
            modulate(self.motion_norm1(motion), motion_mod1.shift, motion_mod1.scale))
        image_q, image_k, image_v = self.image_attn.qkv_heads(
            modulate(self.image_norm1(image), image_mod1.shift, image_mod1.scale))
        text_q, text_k, text_v = self.text_attn.qkv_heads(
            modulate(self.text_norm1(text), text_mod1.shift, text_mod1.scale))

        q = torch.cat((motion_q, image_q, text_q), dim=2)  # (B, H, T+N+L, hd)
        k = torch.cat((motion_k, image_k, text_k), dim=2)
        v = torch.cat((motion_v, image_v, text_v), dim=2)
        attn = attention(q, k, v, angles, key_mask)  # (B, T+N+L, D)
        motion_attn, image_attn, text_attn = attn.split([motion.shape[1], image.shape[1], text.shape[1]], dim=1)

        motion = motion + motion_mod1.gate * self.motion_attn.proj(motion_attn)
        motion = motion + motion_mod2.gate * self.motion_mlp(
            modulate(self.motion_norm2(motion), motion_mod2.shift, motion_mod2.scale))
        image = image + image_mod1.gate * self.image_attn.proj(image_attn)
        image = image + image_mod2.gate * self.image_mlp(
            modulate(self.image_norm2(image), image_mod2.shift, image_mod2.scale))
        text = text + text_mod1.gate * self.text_attn.proj(text_attn)
        text = text + text_mod2.gate * self.text_mlp(
            modulate(self.text_norm2(text), text_mod2.shift, text_mod2.scale))
        return motion, image, text


class SingleStreamBlock(nn.Module):
    """A DiT block over the fused tokens, attention and MLP in parallel (as in flux)."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        D, M = config.width, config.mlp_width
        self.heads = config.heads
        self.modulation = Modulation(D, double=False)
        self.pre_norm = layer_norm(D)
        self.linear1 = nn.Linear(D, 3 * D + M)  # qkv and MLP in
        self.norm = QKNorm(config.head_dim, config.qk_norm)
        self.mlp_act = nn.GELU(approximate="tanh")
        self.linear2 = nn.Linear(D + M, D)  # attention out and MLP out
        self.mlp_width = M

    def forward(self, x: Tensor, vec: Tensor, angles: Tensor, key_mask: Tensor) -> Tensor:
        mod, _ = self.modulation(vec)
        qkv, mlp_in = self.linear1(modulate(self.pre_norm(x), mod.shift, mod.scale)).split(
            [3 * x.shape[-1], self.mlp_width], dim=-1)  # (B, S, 3D), (B, S, M)
        q, k, v = split_heads(qkv, self.heads)  # each (B, H, S, hd)
        q, k = self.norm(q, k, v)
        attn = attention(q, k, v, angles, key_mask)  # (B, S, D)
        return x + mod.gate * self.linear2(torch.cat((attn, self.mlp_act(mlp_in)), dim=-1))


class FinalLayer(nn.Module):
    """AdaLN-modulated projection of the motion tokens to the velocity."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.norm_final = layer_norm(config.width)
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(config.width, 2 * config.width))
        self.linear = nn.Linear(config.width, config.motion_dim)

    def forward(self, x: Tensor, vec: Tensor) -> Tensor:
        shift, scale = self.adaLN_modulation(vec)[:, None, :].chunk(2, dim=-1)  # (B, 1, D) each
        return self.linear(modulate(self.norm_final(x), shift, scale))  # (B, T, F)


# ----------------------------------------------------------------------------- embedders


@dataclass
class Tokens:
    """The embedded conditions, ready for the blocks."""

    motion: Tensor  # (B, T, D)
    image: Tensor  # (B, N * tokens_per_frame, D)
    text: Tensor  # (B, L, D)
    vec: Tensor  # (B, D) global conditioning vector
    angles: Tensor  # (B, 1, T+N'+L, hd/2) RoPE angles (0 on text)
    key_mask: Tensor  # (B, T+N'+L) bool, which tokens may be attended


class ConditionEmbedder(nn.Module):
    """Input projections, learned mask tokens and the global vector, shared by both models."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        D = config.width
        # motion stream: noisy motion, clean visible frames, per-frame head cues
        self.motion_in = nn.Linear(config.motion_dim, D)
        self.motion_cond_in = nn.Linear(config.motion_dim, D)
        self.motion_mask_token = nn.Parameter(torch.zeros(D))
        self.head_in = nn.Linear(config.head_cue_dim, D)
        self.head_mask_token = nn.Parameter(torch.zeros(D))
        # image stream: one projection for pooled and grid tokens, a learned slot embedding tells them apart
        self.image_in = nn.Linear(config.image_dim, D)
        if config.image_standardize:  # EfficientNet's pooled features: half their energy is a per-channel offset
            self.register_buffer("image_mean", torch.zeros(config.image_dim))
            self.register_buffer("image_std", torch.ones(config.image_dim))
        self.image_slot_embed = nn.Parameter(torch.zeros(config.image_tokens_per_frame, D))
        self.image_mask_token = nn.Parameter(torch.zeros(D))
        # text stream
        self.text_in = nn.Linear(config.text_token_dim, D)
        self.text_mask_token = nn.Parameter(torch.zeros(D))
        # global vector
        self.time_in = nn.Sequential(nn.Linear(256, D), nn.SiLU(), nn.Linear(D, D))
        self.head_summary_in = nn.Linear(config.head_cue_dim, D)
        self.no_head_cue = nn.Parameter(torch.zeros(D))
        self.duration_in = nn.Linear(256, D)
        self.sentence_in = nn.Linear(config.text_dim, D)
        self.no_sentence = nn.Parameter(torch.zeros(D))

    def forward(self, x_tau: Tensor, tau: Tensor, cond: Conditions) -> Tokens:
        cfg = self.config
        cond.check(cfg, x_tau)
        B, T, _ = x_tau.shape
        padding = cond.padding_mask.bool()

        # motion tokens (B, T, D): hidden values are replaced with torch.where, never multiplied
        motion_vis = (cond.motion_visible.bool() & padding)[..., None]  # (B, T, 1)
        head_vis = (cond.head_visible.bool() & padding)[..., None]  # (B, T, 1)
        motion = (
            self.motion_in(x_tau)
            + torch.where(motion_vis, self.motion_cond_in(torch.where(motion_vis, cond.motion_values, 0.0)),
                          self.motion_mask_token)
            + torch.where(head_vis, self.head_in(torch.where(head_vis, cond.head_cue, 0.0)), self.head_mask_token)
        )

        # image tokens (B, N * (1 + g*g), D), every token of a frame at the frame's time
        n_frames, per_frame = cond.image_pooled.shape[1], cfg.image_tokens_per_frame
        image_feats = cond.image_pooled[:, :, None]  # (B, N, 1, 1280)
        if cfg.image_grid:
            grid = cond.image_grid.flatten(2, 3)  # b n g h c -> b n (g h) c
            image_feats = torch.cat((image_feats, grid), dim=2)  # (B, N, 1 + g*g, 1280)
        if cfg.image_standardize:
            image_feats = (image_feats - self.image_mean) / self.image_std
        image_vis = cond.image_visible.bool()[:, :, None, None]  # (B, N, 1, 1)
        image = torch.where(image_vis, self.image_in(torch.where(image_vis, image_feats, 0.0)) + self.image_slot_embed,
                            self.image_mask_token)  # (B, N, 1 + g*g, D)
        image = image.reshape(B, n_frames * per_frame, -1)  # b n k d -> b (n k) d
        image_pos = (cond.image_times_s.float() * MOTION_FPS)[:, :, None].expand(B, n_frames, per_frame)
        image_pos = image_pos.reshape(B, n_frames * per_frame)  # b n k -> b (n k)

        # text tokens (B, L, D): hidden text is L mask tokens of which only the first is attended
        text_vis = cond.text_visible.bool()  # (B,)
        text_vis3 = text_vis[:, None, None]  # (B, 1, 1)
        text = torch.where(text_vis3, self.text_in(torch.where(text_vis3, cond.text_tokens, 0.0)), self.text_mask_token)
        first_only = torch.zeros_like(cond.text_token_mask, dtype=torch.bool)
        first_only[:, 0] = True
        text_keys = torch.where(text_vis[:, None], cond.text_token_mask.bool(), first_only)  # (B, L)
        text_keys[:, 0] |= ~text_keys.any(dim=1)  # a visible but empty text keeps one slot

        # global vector (B, D)
        n_valid = padding.sum(dim=1)  # (B,) frames: the duration
        head_frames = head_vis.float()  # (B, T, 1)
        head_count = head_frames.sum(dim=1)  # (B, 1)
        head_mean = torch.where(head_vis, cond.head_cue, 0.0).sum(dim=1) / head_count.clamp(min=1)  # (B, 18)
        sentence_vis = text_vis[:, None]
        vec = (
            self.time_in(timestep_embedding(tau, 256))
            + torch.where(head_count > 0, self.head_summary_in(head_mean), self.no_head_cue)
            + self.duration_in(timestep_embedding(n_valid.float(), 256, time_factor=1.0))
            + torch.where(sentence_vis, self.sentence_in(torch.where(sentence_vis, cond.text_pooled, 0.0)),
                          self.no_sentence)
        )

        motion_pos = torch.arange(T, device=x_tau.device, dtype=torch.float32).expand(B, T)
        text_pos = torch.zeros(text.shape[:2], device=x_tau.device)  # no RoPE on text
        angles = rope_angles(torch.cat((motion_pos, image_pos, text_pos), dim=1), cfg.head_dim, cfg.rope_theta)
        image_keys = torch.ones(image.shape[:2], dtype=torch.bool, device=x_tau.device)
        key_mask = torch.cat((padding, image_keys, text_keys), dim=1)  # (B, T+N'+L)
        return Tokens(motion, image, text, vec, angles, key_mask)


def _initialize(model: nn.Module) -> None:
    """All weight initialisation of both models (DiT recipe): xavier Linears, small
    mask tokens and time MLP, and zero AdaLN modulations and final layer, so the
    initial output is exactly zero."""

    def basic_init(module: nn.Module) -> None:
        if isinstance(module, nn.Linear):
            nn.init.xavier_uniform_(module.weight)
            nn.init.zeros_(module.bias)

    model.apply(basic_init)
    embed: ConditionEmbedder = model.embed
    for token in (embed.motion_mask_token, embed.head_mask_token, embed.image_slot_embed, embed.image_mask_token,
                  embed.text_mask_token, embed.no_head_cue, embed.no_sentence):
        nn.init.normal_(token, std=0.02)
    nn.init.normal_(embed.time_in[0].weight, std=0.02)
    nn.init.normal_(embed.time_in[2].weight, std=0.02)
    for module in model.modules():
        if isinstance(module, Modulation):
            nn.init.zeros_(module.lin.weight)
            nn.init.zeros_(module.lin.bias)
    nn.init.zeros_(model.final_layer.adaLN_modulation[-1].weight)
    nn.init.zeros_(model.final_layer.adaLN_modulation[-1].bias)
    nn.init.zeros_(model.final_layer.linear.weight)
    nn.init.zeros_(model.final_layer.linear.bias)


# ----------------------------------------------------------------------------- models


class TripleStreamDiT(nn.Module):
    """v_theta(x_tau, tau, y): (B, T, F) noisy motion, (B,) flow time, Conditions -> (B, T, F) velocity."""

    objective = "flow_matching"  # engine.flow: eq. 1, sampled by Euler or Heun
    config_class = ModelConfig
    presets = PRESETS
    ego_windows_only = False  # trains on every window of the mixture (text-only ones too)

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        self.embed = ConditionEmbedder(config)
        self.triple_blocks = nn.ModuleList([TripleStreamBlock(config) for _ in range(config.n_triple_blocks)])
        self.single_blocks = nn.ModuleList([SingleStreamBlock(config) for _ in range(config.n_single_blocks)])
        self.final_layer = FinalLayer(config)
        self.initialize_weights()

    def initialize_weights(self) -> None:
        _initialize(self)

    def forward(self, x_tau: Tensor, tau: Tensor, cond: Conditions) -> Tensor:
        tok = self.embed(x_tau, tau, cond)
        motion, image, text = tok.motion, tok.image, tok.text  # (B, T, D), (B, N', D), (B, L, D)
        for block in self.triple_blocks:
            motion, image, text = block(motion, image, text, tok.vec, tok.angles, tok.key_mask)
        x = torch.cat((motion, image, text), dim=1)  # (B, T+N'+L, D)
        for block in self.single_blocks:
            x = block(x, tok.vec, tok.angles, tok.key_mask)
        return self.final_layer(x[:, : motion.shape[1]], tok.vec)  # (B, T, F)


class SingleStreamConcatDiT(nn.Module):
    """The ablation: the same embedders, every token concatenated from the input and
    processed by n_triple_blocks + n_single_blocks single-stream blocks (its presets,
    SINGLE_CONCAT_PRESETS, give it the DiT's parameter count)."""

    objective = "flow_matching"
    config_class = ModelConfig
    presets = SINGLE_CONCAT_PRESETS
    ego_windows_only = False

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        self.embed = ConditionEmbedder(config)
        n_blocks = config.n_triple_blocks + config.n_single_blocks
        self.single_blocks = nn.ModuleList([SingleStreamBlock(config) for _ in range(n_blocks)])
        self.final_layer = FinalLayer(config)
        self.initialize_weights()

    def initialize_weights(self) -> None:
        _initialize(self)

    def forward(self, x_tau: Tensor, tau: Tensor, cond: Conditions) -> Tensor:
        tok = self.embed(x_tau, tau, cond)
        x = torch.cat((tok.motion, tok.image, tok.text), dim=1)  # (B, T+N'+L, D)
        for block in self.single_blocks:
            x = block(x, tok.vec, tok.angles, tok.key_mask)
        return self.final_layer(x[:, : tok.motion.shape[1]], tok.vec)  # (B, T, F)


# the networks of this file by the name `egoprimo train --model` takes; engine.checkpoint adds engine.baselines
MODELS: dict[str, type[nn.Module]] = {"triple": TripleStreamDiT, "single_concat": SingleStreamConcatDiT}


def parameter_count(config, model_cls: type[nn.Module] = TripleStreamDiT) -> int:
    """Number of parameters of model_cls(config), counted on the meta device (nothing allocated)."""
    with torch.device("meta"):
        model = model_cls(config)
    return sum(p.numel() for p in model.parameters())
