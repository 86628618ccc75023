"""The trainer: flow matching (eq. 1) on a dataset mixture, with EMA weights and checkpoints.

One step: draw a batch (engine.batching), x0 ~ N(0, I), tau ~ U(0, 1),
x_tau = hold_visible(interpolate(x0, x1, tau), motion_visible, x1) (exactly what the
samplers feed the network), loss = flow_matching_loss (plus, when
`frame_difference_weight` > 0, that weight times engine.flow.frame_difference_loss),
AdamW with gradient clipping, then the EMA update. bf16 autocast on CUDA only.

The model class's `objective` picks the loss: "flow_matching" (the DiTs) as above,
"ddpm_x0" (the UniEgoMotion baseline, engine.ddpm) with the same draws read as
DDPM ones: x0 is the noise eps, t = floor(1000 tau) an integer timestep uniform in
[0, 1000), x_t = hold_visible(q_sample(x1, t, eps), motion_visible, x1) and the loss
ddpm_x0_loss (eq. 1's form on the predicted clean motion).

A run folder holds:

    checkpoint/      the latest checkpoint (engine.checkpoint): EMA weights, stats,
                     config, and training_state.pt to resume
    loss.csv         step, loss (mean since the last line), samples/s, elapsed seconds
    loss.png         the loss curve
    train_config.json

Under torchrun (RANK / WORLD_SIZE / LOCAL_RANK set) the same function runs DDP: gloo
on CPU, nccl on GPU; every rank draws the same global batch and collates its share,
and only rank 0 writes.
"""

from __future__ import annotations

import copy
import csv
import json
import math
import os
import time
import dataclasses
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from engine.baselines import UniEgoMotionConfig
from engine.batching import Batch, DataSource, TrainingData
from engine.checkpoint import (
    CONFIG_NAME, MODEL_CLASSES, load_checkpoint, load_training_state, save_checkpoint,
)
from engine.ddpm import N_STEPS, ddpm_x0_loss, q_sample
from engine.errors import CheckpointError, EgoPriMoError
from engine.flow import flow_matching_loss, frame_difference_loss, hold_visible, interpolate
from engine.model import ModelConfig
from engine.motion import Normalizer

CHECKPOINT_DIR = "checkpoint"
LOG_NAME = "loss.csv"
PLOT_NAME = "loss.png"
CONFIG_JSON = "train_config.json"
LR_SCHEDULES = ("constant", "cosine")


class TrainConfigError(EgoPriMoError, ValueError):
    """Training options that do not fit together."""


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on; saved as JSON beside each checkpoint.

    preset names a size in the model class's own table (`presets`: engine.model.PRESETS
    for the DiTs, UNIEGOMOTION_PRESETS for UniEgoMotion). ego_windows_only: draw only
    windows that have ego frames (datasets without any leave the mixture, the others
    keep their weights); None follows the model class (`ego_windows_only`: True for
    UniEgoMotion, which the paper retrains on the egocentric clips only, False for
    the DiTs). The normalisation statistics then come from those windows too."""

    data: tuple[DataSource, ...]
    preset: str = "small"
    model_class: str = "TripleStreamDiT"
    steps: int = 10_000
    batch_size: int = 16  # global, over every DDP rank
    lr: float = 5e-5
    lr_schedule: str = "constant"  # or "cosine": from lr down to 0 at `steps`
    weight_decay: float = 0.01
    grad_clip: float = 1.0
    ema_decay: float = 0.999  # with warm-up: min(ema_decay, (1 + step) / (10 + step))
    text_dropout: float = 0.1  # classifier-free guidance
    ego_dropout: float = 0.1
    seed: int = 0
    device: str = "cpu"
    threads: int | None = None
    log_every: int = 10
    ckpt_every: int = 1000
    cache_dir: str | None = None  # feature cache; None: engine.encoders.default_cache_dir()
    model: ModelConfig | UniEgoMotionConfig | None = None  # an explicit network size instead of the preset's
    ego_windows_only: bool | None = None  # None: the model class's rule (see above)
    mirror_left_right: bool = True  # add left <-> right mirrored copies of windows whose text says left or right
    frame_difference_weight: float = 0.0  # 0: eq. 1 exactly; > 0 adds engine.flow.frame_difference_loss (less jitter)

    @property
    def model_config(self) -> ModelConfig | UniEgoMotionConfig:
        return self.model if self.model is not None else MODEL_CLASSES[self.model_class].presets[self.preset]

    @property
    def draws_ego_windows_only(self) -> bool:
        if self.ego_windows_only is not None:
            return self.ego_windows_only
        return bool(getattr(MODEL_CLASSES[self.model_class], "ego_windows_only", False))

    def __post_init__(self) -> None:
        if self.model_class not in MODEL_CLASSES:
            raise TrainConfigError(f"unknown model class {self.model_class!r}; known: {sorted(MODEL_CLASSES)}")
        model_cls = MODEL_CLASSES[self.model_class]
        if self.preset not in model_cls.presets:
            raise TrainConfigError(
                f"unknown preset {self.preset!r} of {self.model_class}; the presets are {sorted(model_cls.presets)}")
        if self.model is not None and not isinstance(self.model, model_cls.config_class):
            raise TrainConfigError(
                f"TrainConfig.model is a {type(self.model).__name__}, but {self.model_class} is sized by a "
                f"{model_cls.config_class.__name__}")
        for name in ("steps", "batch_size", "log_every", "ckpt_every"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise TrainConfigError(f"TrainConfig.{name} must be an int >= 1, got {getattr(self, name)!r}")
        if not self.lr > 0 or self.weight_decay < 0 or not self.grad_clip > 0 or not 0 <= self.ema_decay < 1:
            raise TrainConfigError(
                f"need lr > 0, weight_decay >= 0, grad_clip > 0, 0 <= ema_decay < 1; got lr={self.lr}, "
                f"weight_decay={self.weight_decay}, grad_clip={self.grad_clip}, ema_decay={self.ema_decay}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise TrainConfigError(f"unknown lr_schedule {self.lr_schedule!r}; choose one of {LR_SCHEDULES}")
        if not self.frame_difference_weight >= 0:
            raise TrainConfigError(f"TrainConfig.frame_difference_weight must be >= 0, got {self.frame_difference_weight}")
        if self.frame_difference_weight > 0 and getattr(model_cls, "objective", "flow_matching") != "flow_matching":
            raise TrainConfigError(f"frame_difference_weight is a flow-matching term; {self.model_class} trains "
                                   f"{model_cls.objective}: leave it at 0")
        if not (0 <= self.text_dropout <= 1 and 0 <= self.ego_dropout <= 1):
            raise TrainConfigError(
                f"dropout probabilities must be in [0, 1], got text {self.text_dropout}, ego {self.ego_dropout}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["data"] = [{"path": s.path, "weight": s.weight} for s in self.data]
        return d


@dataclass(frozen=True)
class TrainResult:
    run_dir: Path
    checkpoint: Path
    log: Path
    plot: Path
    step: int
    last_loss: float
    samples_per_s: float
    losses: list[float] = field(default_factory=list)  # every step's loss of this call (rank 0)


# ----------------------------------------------------------------------------- the parts


@dataclass
class Distributed:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def setup_distributed(device: str) -> Distributed:
    """Initialise the process group when torchrun's environment variables are set."""
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        return Distributed()
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.startswith("cuda") else "gloo")
    return Distributed(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")))


def learning_rate(config: TrainConfig, step: int) -> float:
    """The learning rate of optimizer step `step` (0-based)."""
    if config.lr_schedule == "cosine":
        return 0.5 * config.lr * (1 + math.cos(math.pi * min(step, config.steps) / config.steps))
    return config.lr


def ema_update(ema: nn.Module, model: nn.Module, decay: float) -> None:
    with torch.no_grad():
        for e, p in zip(ema.parameters(), model.parameters(), strict=True):
            e.lerp_(p.detach(), 1 - decay)


def draw_noise(generator: torch.Generator, global_batch: int, frames: int, features: int,
               rank: int = 0, world_size: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """x0 ~ N(0, I) (B, T, F) and tau ~ U(0, 1) (B,) of the global batch, this rank's share
    (every world_size-th sample, as engine.batching splits the batch): the run is the
    same whatever the number of ranks."""
    x0 = torch.randn((global_batch, frames, features), generator=generator)  # (B, T, F)
    tau = torch.rand(global_batch, generator=generator)  # (B,)
    return x0[rank::world_size], tau[rank::world_size]


def objective(model: nn.Module) -> str:
    """The training objective of a model (or of the one a DDP wrapper holds)."""
    return getattr(type(getattr(model, "module", model)), "objective", "flow_matching")


def training_loss(model: nn.Module, batch: Batch, x0: torch.Tensor, tau: torch.Tensor,
                  frame_difference_weight: float = 0.0) -> torch.Tensor:
    """Eq. 1 on one batch: x_tau = hold_visible(interpolate(x0, x1, tau), motion_visible, x1),
    plus frame_difference_weight times engine.flow.frame_difference_loss when > 0; for a
    "ddpm_x0" model the DDPM loss on the same draws (see the module doc)."""
    x1 = batch.x1
    x0, tau = x0.to(x1.device), tau.to(x1.device)
    if objective(model) == "ddpm_x0":
        t = (tau * N_STEPS).long().clamp(max=N_STEPS - 1)  # (B,) uniform in [0, 1000)
        x_t = hold_visible(q_sample(x1, t, x0), batch.cond.motion_visible, x1)
        with torch.autocast("cuda", dtype=torch.bfloat16, enabled=x1.device.type == "cuda"):
            x1_hat = model(x_t, t, batch.cond)
        return ddpm_x0_loss(x1_hat.float(), x1, batch.predict_mask, batch.padding_mask)
    x_tau = hold_visible(interpolate(x0, x1, tau), batch.cond.motion_visible, x1)
    with torch.autocast("cuda", dtype=torch.bfloat16, enabled=x1.device.type == "cuda"):
        v = model(x_tau, tau, batch.cond).float()
    loss = flow_matching_loss(v, x0, x1, batch.predict_mask, batch.padding_mask)
    if frame_difference_weight > 0:
        loss = loss + frame_difference_weight * frame_difference_loss(
            v, x0, x1, batch.predict_mask, batch.padding_mask)
    return loss


def loss_label(objective_name: str, frame_difference_weight: float = 0.0) -> str:
    """What the logged loss is, for the plot's axis."""
    if objective_name == "ddpm_x0":
        return "DDPM x0 loss"
    if frame_difference_weight > 0:
        return f"eq. 1 + {frame_difference_weight:g} x frame-difference loss"
    return "flow-matching loss (eq. 1)"


def plot_losses(log_path: Path, plot_path: Path, ylabel: str = "flow-matching loss (eq. 1)") -> Path:
    """loss.csv -> loss.png (log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(log_path) as f:
        rows = list(csv.DictReader(f))
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    ax.plot([int(r["step"]) for r in rows], [float(r["loss"]) for r in rows])
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(plot_path)
    plt.close(fig)
    return plot_path


# ----------------------------------------------------------------------------- fine-tuning


def can_init_from(source: ModelConfig, target: ModelConfig) -> bool:
    """Whether a model of config `source` can start a model of config `target`: the same
    config, or one that only adds MiniLM's embedding-layer text features (text_word_tokens)
    and/or image grid cells to a model without them (image_grid 0 -> g)."""
    if type(source) is not type(target):
        return False
    if not isinstance(source, ModelConfig):  # other model classes have neither
        return source == target
    widened = dataclasses.replace(source, text_word_tokens=target.text_word_tokens, image_grid=target.image_grid,
                                  image_standardize=target.image_standardize)
    return widened == target and source.text_word_tokens <= target.text_word_tokens and (
        source.image_grid in (0, target.image_grid)) and source.image_standardize <= target.image_standardize


def fitted_state(state: dict, source: ModelConfig, target: ModelConfig,
                 image_stats: tuple[np.ndarray, np.ndarray] | None = None) -> dict:
    """A state dict of `source` fitted to `target` (see can_init_from). The text input
    projection gains zero columns for the embedding-layer features, so the fine-tune starts
    from the source model's reading of the text; new grid cells start with the frame
    token's slot embedding (they go through the same image projection), as if each cell
    were the frame seen again, and learn their own. A source that read raw image features
    gets image_stats (mean, std) as its standardisation, folded into the image projection
    (W' = W diag(std), b' = b + W mean), so it computes exactly what it did."""
    if not isinstance(source, ModelConfig):
        return state
    state = dict(state)
    if target.image_standardize and not source.image_standardize:
        if image_stats is None:
            raise TrainConfigError("fitting a model to image standardisation needs the data's image statistics")
        mean, std = (torch.as_tensor(a, dtype=torch.float32) for a in image_stats)  # (1280,) each
        weight, bias = state["embed.image_in.weight"].float(), state["embed.image_in.bias"].float()  # (D, 1280), (D,)
        state["embed.image_in.weight"] = weight * std
        state["embed.image_in.bias"] = bias + weight @ mean
        state["embed.image_mean"], state["embed.image_std"] = mean, std
    if source.text_token_dim != target.text_token_dim:
        weight = state["embed.text_in.weight"]  # (D, 384)
        state["embed.text_in.weight"] = torch.cat(
            (weight, weight.new_zeros(weight.shape[0], target.text_token_dim - source.text_token_dim)), dim=1)
    if source.image_tokens_per_frame != target.image_tokens_per_frame:
        slot = state["embed.image_slot_embed"]  # (1, D)
        state["embed.image_slot_embed"] = slot[:1].expand(target.image_tokens_per_frame, -1).clone()  # (1 + g*g, D)
    return state


# ----------------------------------------------------------------------------- train


def train(config: TrainConfig, out_dir: str | os.PathLike[str], resume: bool = False,
          init: str | os.PathLike[str] | None = None, progress: bool = True,
          data: TrainingData | None = None) -> TrainResult:
    """Train (or resume, or fine-tune from `init`) and write the run folder `out_dir`.

    data: already loaded TrainingData (else read from config.data)."""
    out_dir = Path(out_dir)
    ckpt_dir = out_dir / CHECKPOINT_DIR
    if resume and init is not None:
        raise TrainConfigError("--resume continues a run from its own checkpoint; it cannot be combined with --init")
    if resume and not (ckpt_dir / CONFIG_NAME).is_file():
        raise CheckpointError(ckpt_dir, "<folder>",
                              "no checkpoint to resume in this run folder; train without --resume first")
    if config.threads:
        torch.set_num_threads(config.threads)
    dist_info = setup_distributed(config.device)
    if config.batch_size % dist_info.world_size:
        raise TrainConfigError(f"batch_size={config.batch_size} does not split over {dist_info.world_size} ranks")
    device = torch.device(f"cuda:{dist_info.local_rank}" if config.device == "cuda" and dist_info.world_size > 1
                          else config.device)

    # model, normaliser, optimizer
    model_config = config.model_config
    torch.manual_seed(config.seed)
    model = MODEL_CLASSES[config.model_class](model_config)
    normalizer: Normalizer | None = None
    if init is not None:
        loaded = load_checkpoint(init)
        if not can_init_from(loaded.model_config, model_config) or type(loaded.model) is not type(model):
            raise CheckpointError(Path(init) / CONFIG_NAME, "model_config",
                                  f"--init has a {type(loaded.model).__name__} {loaded.model_config}, not the "
                                  f"--preset {config.preset} {config.model_class}; pass the checkpoint's preset")
        normalizer = loaded.normalizer  # fine-tuning keeps the statistics the weights were trained with
    if data is None:
        from engine.encoders import FeatureCache

        data = TrainingData.load(config.data, t_max=model_config.t_max, progress=progress and dist_info.is_main,
                                 cache=FeatureCache(config.cache_dir), mirror=config.mirror_left_right,
                                 image_grid=model_config.image_grid)
    # the data's image statistics, where the model does not bring its own (a resume or a standardising --init does)
    needs_image_stats = getattr(model_config, "image_standardize", False) and not resume and (
        init is None or not loaded.model_config.image_standardize)
    image_stats = data.image_stats() if needs_image_stats else None
    if init is not None:
        model.load_state_dict(fitted_state(loaded.model.state_dict(), loaded.model_config, model_config, image_stats))
    elif needs_image_stats:
        model.embed.image_mean.copy_(torch.from_numpy(image_stats[0]))
        model.embed.image_std.copy_(torch.from_numpy(image_stats[1]))
    model.to(device)
    ema = copy.deepcopy(model).requires_grad_(False).eval()
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    rng = np.random.default_rng(config.seed)
    generator = torch.Generator().manual_seed(config.seed + 1)  # the same on every rank (see draw_noise)
    step = 0
    if resume:
        loaded = load_checkpoint(ckpt_dir, device)
        state = load_training_state(ckpt_dir)
        model.load_state_dict(state["model"])
        ema.load_state_dict(loaded.model.state_dict())
        optimizer.load_state_dict(state["optimizer"])
        rng.bit_generator.state = state["numpy_rng"]
        generator.set_state(state["torch_rng"])
        if "torch_global_rng" in state:  # dropout's draws (UniEgoMotion); absent in older checkpoints
            torch.set_rng_state(state["torch_global_rng"])
        if "cuda_rng" in state and device.type == "cuda":
            torch.cuda.set_rng_state(state["cuda_rng"], device)
        step, normalizer = int(state["step"]), loaded.normalizer
    ego_only = config.draws_ego_windows_only
    if normalizer is None:
        normalizer = data.normalizer(ego_windows_only=ego_only)

    net: nn.Module = model
    if dist_info.world_size > 1:
        from torch.nn.parallel import DistributedDataParallel

        net = DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)

    log_path, plot_path = out_dir / LOG_NAME, out_dir / PLOT_NAME
    elapsed_before = 0.0  # seconds trained before a resume, so elapsed_s runs on
    if dist_info.is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / CONFIG_JSON).write_text(json.dumps(config.to_dict(), indent=1))
        header = "step,loss,samples_per_s,elapsed_s\n"
        if resume and log_path.is_file():  # keep the lines up to the checkpoint, drop those logged after it
            lines = log_path.read_text().splitlines(keepends=True)[1:]
            kept = [line for line in lines if int(line.split(",")[0]) <= step]
            log_path.write_text(header + "".join(kept))
            elapsed_before = float(kept[-1].split(",")[3]) if kept else 0.0
        else:
            log_path.write_text(header)

    def write_checkpoint() -> None:
        if not dist_info.is_main:
            return
        save_checkpoint(
            ckpt_dir, ema, normalizer, step=step, train_config=config.to_dict(), encoders=data.encoders,
            training_state={"model": model.state_dict(), "optimizer": optimizer.state_dict(), "step": step,
                            "numpy_rng": rng.bit_generator.state, "torch_rng": generator.get_state(),
                            "torch_global_rng": torch.get_rng_state(),
                            **({"cuda_rng": torch.cuda.get_rng_state(device)} if device.type == "cuda" else {})},
        )

    losses: list[float] = []
    interval, interval_start, t_start = [], time.perf_counter(), time.perf_counter()
    samples_per_s = 0.0
    bar = tqdm(total=config.steps, initial=step, desc="training", unit="step",
               disable=not (progress and dist_info.is_main))
    model.train()
    while step < config.steps:
        batch = data.sample_batch(rng, config.batch_size, normalizer, model_config, config.text_dropout,
                                  config.ego_dropout, dist_info.rank, dist_info.world_size,
                                  ego_windows_only=ego_only).to(device)
        x0, tau = draw_noise(generator, config.batch_size, model_config.t_max, model_config.motion_dim,
                             dist_info.rank, dist_info.world_size)
        loss = training_loss(net, batch, x0, tau, config.frame_difference_weight)
        optimizer.zero_grad(set_to_none=True)
        for group in optimizer.param_groups:
            group["lr"] = learning_rate(config, step)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        optimizer.step()
        step += 1
        ema_update(ema, model, min(config.ema_decay, (1 + step) / (10 + step)))
        value = _global_mean(loss.detach(), dist_info)
        losses.append(value)
        interval.append(value)
        bar.update(1)
        if step % config.log_every == 0 or step == config.steps:
            now = time.perf_counter()
            samples_per_s = len(interval) * config.batch_size / max(now - interval_start, 1e-9)
            if dist_info.is_main:
                with open(log_path, "a") as f:
                    elapsed = elapsed_before + now - t_start
                    f.write(f"{step},{np.mean(interval):.6g},{samples_per_s:.4g},{elapsed:.2f}\n")
            bar.set_postfix(loss=f"{np.mean(interval):.4f}", samples_s=f"{samples_per_s:.1f}")
            interval, interval_start = [], now
        if step % config.ckpt_every == 0 and step < config.steps:
            write_checkpoint()
    bar.close()
    write_checkpoint()
    if dist_info.is_main:
        plot_losses(log_path, plot_path, loss_label(objective(model), config.frame_difference_weight))
    if dist_info.world_size > 1:  # leave together: a rank that exits while another still talks aborts gloo
        import torch.distributed as dist

        dist.barrier()
    return TrainResult(out_dir, ckpt_dir, log_path, plot_path, step, losses[-1] if losses else float("nan"),
                       samples_per_s, losses)


def _global_mean(loss: torch.Tensor, dist_info: Distributed) -> float:
    if dist_info.world_size > 1:
        import torch.distributed as dist

        loss = loss.clone()
        dist.all_reduce(loss)
        loss /= dist_info.world_size
    return float(loss)
