"""`egoprimo generate`: load the checkpoint (and the clip), sample one motion, write it (npz, BVH, mp4)."""

from __future__ import annotations

from pathlib import Path

import torch

from engine.checkpoint import load_checkpoint, shipped_checkpoint_dir
from engine.data.clip import read_clip, write_clip
from engine.generate import DEFAULT_GUIDANCE, DEFAULT_SAMPLER, INTERACTIVE_SAMPLER, generate_motion


def generate_command(prompt: str, checkpoint: Path | None, out: Path, clip: Path | None = None, task: str = "gen",
                     steps: int = 50, sampler: str | None = None, seed: int = 0, duration: float = 8.0,
                     guidance: float | None = None, bvh: Path | None = None, video: Path | None = None,
                     device: str = "cpu", threads: int | None = None, fast: bool = False) -> int:
    if threads:
        torch.set_num_threads(threads)
    loaded = load_checkpoint(checkpoint or shipped_checkpoint_dir(), device=device)
    given = read_clip(clip) if clip is not None else None
    objective = getattr(type(loaded.model), "objective", "flow_matching")
    if fast and objective == "flow_matching":
        setting = INTERACTIVE_SAMPLER[task]
        sampler, steps, guidance = setting.sampler, setting.steps, setting.guidance
    sampler = sampler or DEFAULT_SAMPLER[objective]
    if guidance is None:
        guidance = DEFAULT_GUIDANCE.get(task, 1.0) if objective == "flow_matching" else 1.0
    timings: dict = {}
    motion = generate_motion(loaded, prompt, given, task=task, steps=steps, sampler=sampler, seed=seed,
                             duration_s=duration, guidance=guidance, timings=timings)
    print(f"sampled {motion.n_frames} frames ({motion.n_frames / motion.fps:.2f} s, task {task}) with {steps} "
          f"{sampler} steps (guidance {guidance:g}) in {timings['sampling_s']:.2f} s")
    print(f"motion: {write_clip(motion, out)}")
    if bvh is not None:
        from engine.data.export import write_bvh

        print(f"bvh:    {write_bvh(motion.pose_aa, motion.trans, motion.fps, bvh)}")
    if video is not None:
        from app.render import render_clip_video

        print(f"video:  {render_clip_video(motion, video)}")
    return 0
