"""Quality against sampler steps: the shipped checkpoint on held-out synthetic clips.

For each sampler setting (Euler at 50 / 10 / 8 / 4 steps, Heun at 4 / 3 / 2, Euler at
50 / 8 / 5 / 4 steps with classifier-free guidance 2.5, and the interactive defaults), on clips of
the synthetic world's held-out family (test split, all streams):

  recon_mpjpe_mm      reconstruction (head poses + ego frames + text given) against the
                      clip's true body: global MPJPE over the 22 body joints, mm
  gen_drift_mm        generation from the clip's narration, against the 50-step Euler
                      sample of the same guidance from the same noise: how far fewer steps
                      move the result, mm
  sampling_ms         the median time of one 8 s sample (sampling only), ms

Numbers depend on the checkpoint; the clips are deterministic (seed 0 of the world).
"""

from __future__ import annotations

import statistics

import numpy as np

from engine.generate import EVALUATION_SAMPLER, INTERACTIVE_SAMPLER, SamplerSetting

SETTINGS: tuple[SamplerSetting, ...] = tuple(dict.fromkeys((
    EVALUATION_SAMPLER, SamplerSetting("euler", 10), SamplerSetting("euler", 8), SamplerSetting("euler", 4),
    SamplerSetting("heun", 4), SamplerSetting("heun", 3), SamplerSetting("heun", 2),
    SamplerSetting("euler", 50, 2.5), SamplerSetting("euler", 8, 2.5), SamplerSetting("euler", 5, 2.5),
    SamplerSetting("euler", 4, 2.5), *INTERACTIVE_SAMPLER.values(),
)))  # every guidance scale has its 50-step Euler setting: the reference of gen_drift_mm
# `egoprimo bench --quick`: the evaluation sampler and the interactive ones, each beside its 50-step reference
QUICK_SETTINGS: tuple[SamplerSetting, ...] = tuple(dict.fromkeys((
    EVALUATION_SAMPLER, SamplerSetting("euler", 50, 2.5), *INTERACTIVE_SAMPLER.values())))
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
        reference: dict[float, np.ndarray] = {}
        for setting in settings:
            sampler, steps, guidance = setting.sampler, setting.steps, setting.guidance
            timings: dict = {}
            out = generate_motion(loaded, prompt, clip, task="recon", steps=steps, sampler=sampler, seed=i,
                                  guidance=guidance, text_encoder=text_encoder, image_encoder=image_encoder,
                                  timings=timings)
            joints = _joints(out)
            recon[setting].append(1e3 * mpjpe_m(joints, truth[: len(joints)]))
            times[setting].append(1e3 * timings["sampling_s"])
            gen = _joints(generate_motion(loaded, prompt, None, task="gen", steps=steps, sampler=sampler, seed=i,
                                          guidance=guidance, text_encoder=text_encoder))
            if setting.sampler == "euler" and setting.steps == 50:
                reference[setting.guidance] = gen
            drift[setting].append(1e3 * mpjpe_m(gen, reference[setting.guidance]))
    results: dict[str, float] = {"quality_checkpoint_step": float(loaded.step), "quality_clips": float(n_clips)}
    for setting in settings:
        name = f"{setting.sampler}{setting.steps}" + (f"_cfg{setting.guidance:g}" if setting.guidance != 1 else "")
        for task, interactive in INTERACTIVE_SAMPLER.items():
            if setting == interactive:
                name = f"interactive_{task}_{name}"
                break
        results[f"{name}_recon_mpjpe_mm"] = float(np.mean(recon[setting]))
        results[f"{name}_gen_drift_mm"] = float(np.mean(drift[setting]))
        results[f"{name}_sampling_ms"] = float(statistics.median(times[setting]))
    return results
