"""`egoprimo train`: parse the mixture, build the TrainConfig, call engine.train, say where it wrote."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from engine.batching import parse_data_source
from engine.checkpoint import ALL_MODELS
from engine.model import ModelConfig
from engine.train import TrainConfig, TrainConfigError, train


def train_command(data: list[str], preset: str, out: Path, steps: int | None, resume: bool, init: Path | None,
                  device: str = "cpu", threads: int | None = None, batch_size: int = 16, lr: float = 5e-5,
                  seed: int = 0, ckpt_every: int = 1000, log_every: int = 10,
                  lr_schedule: str = "constant", model: str = "triple", mirror: bool = True,
                  frame_difference_weight: float = 0.0, image_grid: int | None = None,
                  ego_windows_only: bool = False) -> int:
    sources = tuple(parse_data_source(d) for d in data)
    model_class = ALL_MODELS[model]
    sized = None
    if image_grid is not None:
        if not isinstance(model_class.presets[preset], ModelConfig):
            raise TrainConfigError(f"--image-grid: {model} reads pooled image features only; leave it out")
        sized = dataclasses.replace(model_class.presets[preset], image_grid=image_grid)  # ModelConfig checks G
    config = TrainConfig(data=sources, preset=preset, model_class=model_class.__name__, model=sized,
                         steps=steps or TrainConfig.steps, batch_size=batch_size,
                         lr=lr, lr_schedule=lr_schedule, seed=seed, device=device, threads=threads, ckpt_every=ckpt_every,
                         log_every=log_every, mirror_left_right=mirror,
                         frame_difference_weight=frame_difference_weight,
                         ego_windows_only=True if ego_windows_only else None)
    result = train(config, out, resume=resume, init=init)
    print(f"trained {result.step} steps, last loss {result.last_loss:.4f}, {result.samples_per_s:.1f} samples/s")
    print(f"checkpoint: {result.checkpoint}")
    print(f"loss log:   {result.log}")
    print(f"loss plot:  {result.plot}")
    return 0
