"""`egoprimo generate`: load the checkpoint (and the clip), sample one motion, write it (npz, BVH, mp4)."""

from __future__ import annotations

from pathlib import Path

import torch

from engine.checkpoint import load_checkpoint, shipped_checkpoint_dir
from engine.data.clip import read_clip, write_clip
from engine.generate import DEFAULT_SAMPLER, generate_motion


def generate_command(prompt: str, checkpoint: Path | None, out: Path, clip: Path | None = None, task: str = "gen",
                     steps: int = 50, sampler: str | None = None, seed: int = 0, duration: float = 8.0,
                     guidance: float = 1.0, bvh: Path | None = None, video: Path | None = None,
                     device: str = "cpu", threads: int | None = None) -> int:
    if threads:
        torch.set_num_threads(threads)
    loaded = load_checkpoint(checkpoint or shipped_checkpoint_dir(), device=device)
    given = read_clip(clip) if clip is not None else None
    sampler = sampler or DEFAULT_SAMPLER[getattr(type(loaded.model), "objective", "flow_matching")]
    timings: dict = {}
    motion = generate_motion(loaded, prompt, given, task=task, steps=steps, sampler=sampler, seed=seed,
                             duration_s=duration, guidance=guidance, timings=timings)
    print(f"sampled {motion.n_frames} frames ({motion.n_frames / motion.fps:.2f} s, task {task}) with {steps} "
          f"{sampler} steps in {timings['sampling_s']:.2f} s")
    print(f"motion: {write_clip(motion, out)}")
    if bvh is not None:
        from engine.data.export import write_bvh

        print(f"bvh:    {write_bvh(motion.pose_aa, motion.trans, motion.fps, bvh)}")
    if video is not None:
        from app.render import render_clip_video

        print(f"video:  {render_clip_video(motion, video)}")
    return 0
