"""Model checkpoints: one folder per checkpoint.

    model.safetensors     the weights to generate with (the EMA weights when written by
                          the trainer); float32, or float16 for shipping; with
                          image_standardize, the image features' per-channel mean and
                          std are among them (embed.image_mean, embed.image_std)
    config.json           format "egoprimo-checkpoint-v1", the model class, its
                          config (the class's `config_class`: ModelConfig for the
                          DiTs, UniEgoMotionConfig for the baseline), the training
                          config, the step, the encoders
    stats.safetensors     the motion normalisation (engine.motion.Normalizer)
    training_state.pt     (optional, to resume) the raw weights, the optimizer and the
                          random-number states; drop it to ship the checkpoint

Loading is strict: a weight the config does not expect, or one it expects and the
file lacks, is a CheckpointError naming the file and the tensor.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn

from engine.baselines import BASELINES, UniEgoMotionConfig
from engine.versioned import read_versioned_json
from engine.errors import CheckpointError, StatsFormatError
from engine.model import MODELS, ModelConfig, ModelConfigError
from engine.motion import Normalizer

CHECKPOINT_FORMAT = "egoprimo-checkpoint-v1"
WEIGHTS_NAME = "model.safetensors"
CONFIG_NAME = "config.json"
STATS_NAME = "stats.safetensors"
TRAINING_STATE_NAME = "training_state.pt"
ALL_MODELS: dict[str, type[nn.Module]] = {**MODELS, **BASELINES}  # by `egoprimo train --model` name
MODEL_CLASSES: dict[str, type[nn.Module]] = {cls.__name__: cls for cls in ALL_MODELS.values()}
SHIPPED_CHECKPOINT = "small"  # assets/checkpoints/<name>: what `generate` and the app load by default


@dataclass(frozen=True)
class LoadedCheckpoint:
    """A checkpoint read back: the model (eval mode, on the device) and what goes with it."""

    path: Path
    model: nn.Module
    normalizer: Normalizer
    model_config: ModelConfig | UniEgoMotionConfig
    step: int
    train_config: dict = field(default_factory=dict)
    encoders: dict = field(default_factory=dict)  # e.g. {"text": "all-MiniLM-L6-v2@53aa...", "image": ...}
    dtype: str = "float32"

    @property
    def has_training_state(self) -> bool:
        return (self.path / TRAINING_STATE_NAME).is_file()


def save_checkpoint(
    directory: str | os.PathLike[str],
    model: nn.Module,
    normalizer: Normalizer,
    *,
    step: int = 0,
    train_config: dict | None = None,
    encoders: dict | None = None,
    half: bool = False,
    training_state: dict | None = None,
) -> Path:
    """Write a checkpoint folder (created if needed; files replaced atomically).

    model: one of MODEL_CLASSES (its `config` is saved);
    half: store the weights as float16 (for shipping; loading gives float32 back);
    training_state: anything torch.save takes (optimizer, raw weights, rng states) for resuming.
    """
    from safetensors.torch import save_file

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    class_name = type(model).__name__
    if class_name not in MODEL_CLASSES:
        raise CheckpointError(directory / CONFIG_NAME, "model_class",
                              f"'{class_name}' is not a model class this version saves ({sorted(MODEL_CLASSES)})")
    dtype = torch.float16 if half else torch.float32
    weights = {name: t.detach().to("cpu", dtype).contiguous() for name, t in model.state_dict().items()}
    config = {
        "format": CHECKPOINT_FORMAT,
        "model_class": class_name,
        "model_config": model.config.to_dict(),
        "train_config": train_config or {},
        "step": int(step),
        "encoders": encoders or {},
        "dtype": "float16" if half else "float32",
    }
    _atomic(directory / WEIGHTS_NAME, lambda p: save_file(weights, str(p), metadata={"format": CHECKPOINT_FORMAT}))
    _atomic(directory / STATS_NAME, lambda p: normalizer.save(p))
    if training_state is not None:
        _atomic(directory / TRAINING_STATE_NAME, lambda p: torch.save(training_state, p))
    else:
        (directory / TRAINING_STATE_NAME).unlink(missing_ok=True)
    _atomic(directory / CONFIG_NAME, lambda p: p.write_text(json.dumps(config, indent=1)))  # last: marks it complete
    return directory


def _atomic(path: Path, write) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    write(tmp)
    os.replace(tmp, path)


def read_checkpoint_config(directory: str | os.PathLike[str]) -> dict:
    """config.json of a checkpoint folder, checked for its format and model class."""
    directory = Path(directory)
    if not directory.is_dir():
        raise CheckpointError(directory, "<folder>",
                              "no such checkpoint folder; pass a folder written by `egoprimo train`")
    path = directory / CONFIG_NAME
    config = read_versioned_json(
        path, "checkpoint", CHECKPOINT_FORMAT, CheckpointError,
        "missing; a checkpoint folder holds config.json, model.safetensors and stats.safetensors")
    if config.get("model_class") not in MODEL_CLASSES:
        raise CheckpointError(path, "model_class",
                              f"'{config.get('model_class')}' is not a known model class ({sorted(MODEL_CLASSES)})")
    if not isinstance(config.get("model_config"), dict):
        raise CheckpointError(path, "model_config", "missing or not an object of the model's config fields")
    return config


def read_fitting_weights(weights_path: Path, model: nn.Module, error: type, *, folder: str, fitted: str,
                         config_field: str, kind: str) -> dict[str, torch.Tensor]:
    """The tensors of a safetensors file, checked to be exactly `model`'s (names and shapes).

    error(path, field, problem) is raised naming the file and the first tensor that does not
    fit; folder / fitted / config_field / kind word the messages ("the checkpoint",
    "TripleStreamDiT", "model_config", "models")."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    if not weights_path.is_file():
        raise error(weights_path, "<file>", f"missing; {folder} has no weights")
    try:
        weights = load_file(str(weights_path))
    except (SafetensorError, OSError, ValueError) as exc:
        raise error(weights_path, "<file>", f"not a readable safetensors file ({exc})") from None
    expected = model.state_dict()
    missing, unexpected = sorted(set(expected) - set(weights)), sorted(set(weights) - set(expected))
    if missing or unexpected:
        raise error(
            weights_path, (missing or unexpected)[0],
            f"the weights do not fit config.json's {fitted} ({len(missing)} missing: {missing[:3]}, "
            f"{len(unexpected)} unexpected: {unexpected[:3]}); config.json and model.safetensors come from "
            f"different {kind}")
    for name, tensor in weights.items():
        if tuple(tensor.shape) != tuple(expected[name].shape):
            raise error(
                weights_path, name,
                f"shape {tuple(tensor.shape)}, but config.json's {config_field} needs {tuple(expected[name].shape)}; "
                f"config.json and model.safetensors come from different {kind}")
    return weights


def read_model_config(directory: str | os.PathLike[str], config: dict | None = None) -> ModelConfig:
    """The model's config of a checkpoint folder, without loading its weights."""
    directory = Path(directory)
    config = read_checkpoint_config(directory) if config is None else config
    config_class = getattr(MODEL_CLASSES[config["model_class"]], "config_class", ModelConfig)
    try:
        return config_class.from_dict(config["model_config"])
    except (ModelConfigError, TypeError) as exc:
        raise CheckpointError(directory / CONFIG_NAME, "model_config", str(exc)) from None


def load_checkpoint(directory: str | os.PathLike[str], device: str | torch.device = "cpu") -> LoadedCheckpoint:
    """Rebuild the model of a checkpoint folder with its weights (strict) and its normaliser."""
    directory = Path(directory)
    config = read_checkpoint_config(directory)
    model_config = read_model_config(directory, config)

    model = MODEL_CLASSES[config["model_class"]](model_config)
    weights = read_fitting_weights(directory / WEIGHTS_NAME, model, CheckpointError, folder="the checkpoint",
                                   fitted=config["model_class"], config_field="model_config", kind="models")
    model.load_state_dict({k: v.float() for k, v in weights.items()}, strict=True)
    model.to(device).eval()

    stats_path = directory / STATS_NAME
    if not stats_path.is_file():
        raise CheckpointError(stats_path, "<file>", "missing; the checkpoint has no normalisation statistics")
    try:
        normalizer = Normalizer.load(stats_path)
    except StatsFormatError as exc:
        raise CheckpointError(stats_path, exc.field, exc.problem) from None
    if normalizer.mean.shape != (model_config.motion_dim,):
        raise CheckpointError(stats_path, "mean",
                              f"shape {normalizer.mean.shape}, the model's motion_dim is {model_config.motion_dim}")
    return LoadedCheckpoint(
        path=directory, model=model, normalizer=normalizer, model_config=model_config, step=int(config.get("step", 0)),
        train_config=config.get("train_config") or {}, encoders=config.get("encoders") or {},
        dtype=config.get("dtype", "float32"),
    )


def load_training_state(directory: str | os.PathLike[str]) -> dict:
    """The resume state of a checkpoint folder (see save_checkpoint's training_state)."""
    path = Path(directory) / TRAINING_STATE_NAME
    if not path.is_file():
        raise CheckpointError(path, "<file>",
                              "missing; this checkpoint cannot be resumed (it was shipped without its training state)")
    return torch.load(path, map_location="cpu", weights_only=False)


def shipped_checkpoint_dir(name: str = SHIPPED_CHECKPOINT) -> Path:
    """The checkpoint folder shipped in assets/checkpoints/ (the default of `generate` and the app)."""
    from assets import asset_path

    try:
        return asset_path("checkpoints", name)
    except FileNotFoundError:
        raise CheckpointError(Path("assets/checkpoints") / name, "<folder>",
                              "the shipped checkpoint is missing from this install; pass --checkpoint RUN/checkpoint "
                              "(a folder written by `egoprimo train`)") from None


def export_checkpoint(source: str | os.PathLike[str], destination: str | os.PathLike[str], half: bool = True) -> Path:
    """Copy a checkpoint for shipping: the same model and statistics, float16 weights by
    default, no training state (it cannot be resumed, only used or fine-tuned with --init)."""
    loaded = load_checkpoint(source)
    return save_checkpoint(destination, loaded.model, loaded.normalizer, step=loaded.step,
                           train_config=loaded.train_config, encoders=loaded.encoders, half=half)
