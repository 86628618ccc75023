"""Quality against sampler steps: the shipped checkpoint on held-out synthetic clips.

For each sampler setting (Euler at 50 / 10 / 8 / 4 steps, Heun at 4 / 3 / 2), on clips of
the synthetic world's held-out family (test split, all streams):

  recon_mpjpe_mm      reconstruction (head poses + ego frames + text given) against the
                      clip's true body: global MPJPE over the 22 body joints, mm
  gen_drift_mm        generation from the clip's narration, against the 50-step Euler
                      sample from the same noise: how far fewer steps move the result, mm
  sampling_ms         the median time of one 8 s sample (sampling only), ms

Numbers depend on the checkpoint; the clips are deterministic (seed 0 of the world).
"""

from __future__ import annotations

import statistics

import numpy as np

SETTINGS: tuple[tuple[str, int], ...] = (
    ("euler", 50), ("euler", 10), ("euler", 8), ("euler", 4), ("heun", 4), ("heun", 3), ("heun", 2),
)
WORLD_SEED = 0


def heldout_clips(n: int, world_seed: int = WORLD_SEED):
    """The first n clips of the synthetic world's test split (held-out family), every stream shown."""
    from engine.synth.world import clip_split, synthesize_clip

    clips, index = [], 0
    while len(clips) < n:
        if clip_split(world_seed, index) == "test":
            clips.append(synthesize_clip(world_seed, index, streams="full").clip)
        index += 1
    return clips


def _joints(clip) -> np.ndarray:
    from engine.skeleton import joints_from_pose

    return joints_from_pose(clip.pose_aa, clip.trans)  # (T, 24, 3)


def bench_quality(n_clips: int, checkpoint=None, settings=SETTINGS) -> dict[str, float]:
    """Quality and time of each sampler setting on `n_clips` held-out clips (see the module doc)."""
    from engine.checkpoint import load_checkpoint, shipped_checkpoint_dir
    from engine.encoders import FeatureCache, ImageEncoder, TextEncoder
    from engine.generate import generate_motion
    from engine.metrics import mpjpe_m

    loaded = load_checkpoint(checkpoint or shipped_checkpoint_dir())
    cache = FeatureCache()
    text_encoder, image_encoder = TextEncoder(cache=cache), ImageEncoder(cache=cache)
    recon: dict[tuple, list[float]] = {s: [] for s in settings}
    drift: dict[tuple, list[float]] = {s: [] for s in settings}
    times: dict[tuple, list[float]] = {s: [] for s in settings}
    for i, clip in enumerate(heldout_clips(n_clips)):
        prompt = clip.texts[0].text if clip.texts else None
        truth = _joints(clip)
        reference = None
        for setting in settings:
            sampler, steps = setting
            timings: dict = {}
            out = generate_motion(loaded, prompt, clip, task="recon", steps=steps, sampler=sampler, seed=i,
                                  text_encoder=text_encoder, image_encoder=image_encoder, timings=timings)
            joints = _joints(out)
            recon[setting].append(1e3 * mpjpe_m(joints, truth[: len(joints)]))
            times[setting].append(1e3 * timings["sampling_s"])
            gen = _joints(generate_motion(loaded, prompt, None, task="gen", steps=steps, sampler=sampler, seed=i,
                                          text_encoder=text_encoder))
            if reference is None:
                reference = gen  # the first setting (Euler 50) is the reference
            drift[setting].append(1e3 * mpjpe_m(gen, reference))
    results: dict[str, float] = {"quality_checkpoint_step": float(loaded.step), "quality_clips": float(n_clips)}
    for setting in settings:
        name = f"{setting[0]}{setting[1]}"
        results[f"{name}_recon_mpjpe_mm"] = float(np.mean(recon[setting]))
        results[f"{name}_gen_drift_mm"] = float(np.mean(drift[setting]))
        results[f"{name}_sampling_ms"] = float(statistics.median(times[setting]))
    return results
