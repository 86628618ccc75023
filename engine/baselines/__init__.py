"""Baselines the paper compares with, rebuilt so that they train and sample through
the same trainer, checkpoints and generate_motion as the Triple-stream DiT.

BASELINES maps the name `egoprimo train --model` takes to the class; engine.checkpoint
registers them beside engine.model.MODELS."""

from engine.baselines.uniegomotion import UNIEGOMOTION_PRESETS, UniEgoMotion, UniEgoMotionConfig

BASELINES = {"uniegomotion": UniEgoMotion}

__all__ = ["BASELINES", "UNIEGOMOTION_PRESETS", "UniEgoMotion", "UniEgoMotionConfig"]
