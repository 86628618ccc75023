"""One motion from a checkpoint: generation, reconstruction or forecasting of one window.

`generate_motion` poses the task on a single window exactly as training poses it
(engine.batching: the clip's window record, then `TrainingData.collate`, so the
masks of engine.tasks, the normalisation and the ego-frame times are the trainer's),
samples eq. 1's flow from noise with Euler or Heun (visible frames held, optional
classifier-free guidance on text and ego), denormalises, and maps the features back
to SMPL motion in the world through the window's canonical frame. A model whose
objective is "ddpm_x0" (the UniEgoMotion baseline) samples with the DDPM sampler
instead (`ddpm`, `steps` respaced timesteps of its 1000, no guidance).

    task      needs from the clip               sees
    gen       nothing (no clip is fine)         the prompt, the clip's first 1 s of ego frames if given
    recon     ego frames (head poses: best)     the prompt, every head pose and ego frame
                                                (covers min(duration, the clip's length));
                                                without head poses their cue is masked
    forecast  >= 2 s of motion (60 frames)      the prompt, the first 2 s of motion / head / ego

The window's canonical frame is the clip's first head pose (else its SMPL head
joint, as in training); without a clip it is the identity (the world origin).

A forecast's generated frames start where the model puts them, which is not exactly
where the visible past ends: the `small` checkpoints' first generated root lands a
median 6 cm (synthetic held-out clips) and up to 0.85 m (a walk the model generated
itself) off the past's last frame. `continue_root` (on by default) slides the
generated frames along the floor by one constant offset, so that their root continues
the past's last root at the past's own speed; their shape, heading and height are the
model's. The streaming engine depends on it: a jump there is a jump the robot sees.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from engine.batching import DataSource, SampleSpec, TextTable, TrainingData, ego_tokens, window_record
from engine.checkpoint import LoadedCheckpoint
from engine.data.clip import Clip, TextSegment, validate_clip
from engine.data.dataset import Window, slice_clip, window_features
from engine.data.resample import resample_clip
from engine.ddpm import N_STEPS, sample_ddpm
from engine.errors import EgoPriMoError
from engine.flow import guided_velocity, sample_euler, sample_heun
from engine.motion import features_to_motion
from engine.tasks import GEN_EGO_SECONDS, MOTION_FPS, TASKS, forecast_frames

SAMPLERS = {"euler": sample_euler, "heun": sample_heun}  # flow matching: (velocity, x0, steps, mask, values)
DDPM_SAMPLERS = {"ddpm": sample_ddpm}  # ddpm_x0: (x0_fn, x_T, steps, mask, values, generator)
SAMPLERS_BY_OBJECTIVE = {"flow_matching": SAMPLERS, "ddpm_x0": DDPM_SAMPLERS}
DEFAULT_SAMPLER = {"flow_matching": "euler", "ddpm_x0": "ddpm"}


@dataclass(frozen=True)
class SamplerSetting:
    """How to sample: the sampler, its steps and the classifier-free guidance scale."""

    sampler: str
    steps: int
    guidance: float = 1.0

    def __str__(self) -> str:
        return f"{self.sampler} {self.steps} steps, guidance {self.guidance:g}"


EVALUATION_SAMPLER = SamplerSetting("euler", 50)  # the paper's, and every table's
# Classifier-free guidance by task when none is asked for: 2.5 makes generation and
# forecasting follow the prompt far better (`bench/prompt_response.py`), while
# reconstruction, held by the head cue, is more accurate without it (`egoprimo bench`).
DEFAULT_GUIDANCE = {"gen": 2.5, "forecast": 2.5, "recon": 1.0}
# The interactive defaults (the app, `generate --fast`): 8 s of motion in under 300 ms on
# 2 cores. Measured against 50 Euler steps by `egoprimo bench` (quality vs steps); the
# numbers are in the shipped model card. Heun loses to Euler at equal model calls here.
INTERACTIVE_SAMPLER = {
    "gen": SamplerSetting("euler", 5, 2.5),  # 10 model calls as 5 batches of 2
    "forecast": SamplerSetting("euler", 5, 2.5),
    "recon": SamplerSetting("euler", 8, 1.0),
}
SOURCE = "egoprimo-generate"


class GenerateError(EgoPriMoError, ValueError):
    """A generation request that cannot be served (the message says what to pass instead)."""


class NonFiniteOutputError(GenerateError):
    """The model produced NaN or infinite motion; nothing is written."""


class GenerationCancelled(EgoPriMoError):
    """`cancelled()` turned True while sampling: the caller no longer wants this motion."""


def generate_motion(
    checkpoint: LoadedCheckpoint,
    prompt: str | None,
    clip: Clip | None,
    task: str = "gen",
    steps: int = 50,
    sampler: str | None = None,
    seed: int = 0,
    duration_s: float = 8.0,
    guidance: float = 1.0,
    text_encoder=None,
    image_encoder=None,
    timings: dict | None = None,
    cancelled: Callable[[], bool] | None = None,
    bf16: bool = False,
    continue_root: bool = True,
) -> Clip:
    """Sample one motion of `duration_s` seconds (30 fps) for `task`; returns a canonical Clip.

    sampler: euler or heun for a flow-matching model, ddpm for a DDPM one (None: the
    model's default, euler or ddpm). prompt: what the person does (None or "": no
    text; UniEgoMotion ignores it). clip: the conditioning clip (see the module doc
    for what each task needs). guidance: CFG scale on text and
    ego (1 = conditional model only). text_encoder / image_encoder: built on demand
    (all-MiniLM-L6-v2, EfficientNet-Lite0) unless given. timings: if a dict, filled
    with "conditions_s" and "sampling_s" (seconds). cancelled: asked before every model
    call; True stops the sampling with GenerationCancelled (the streaming engine drops a
    re-plan that a new prompt made stale). bf16: run the network under bfloat16 autocast
    (the live app on CPUs with native bf16 matrix units; evaluation stays float32).
    continue_root: a forecast's generated frames are slid on the floor to continue the
    visible past (see the module doc); False returns the model's root as sampled."""
    config = checkpoint.model_config
    objective = getattr(type(checkpoint.model), "objective", "flow_matching")
    sampler = DEFAULT_SAMPLER[objective] if sampler is None else sampler
    _check_request(task, steps, sampler, duration_s, guidance, config.t_max, objective)
    n = min(config.t_max, max(1, int(round(duration_s * MOTION_FPS))))
    started = time.perf_counter()

    window = None
    if clip is not None:
        clip = resample_clip(clip, MOTION_FPS)
        _check_clip(task, clip, n, config.t_max)
        if task == "recon":
            n = min(n, clip.n_frames)  # reconstruction covers the frames the clip has
        window = Window(slice_clip(clip, 0, min(n, clip.n_frames)), 0, config.t_max)
    elif task != "gen":
        raise GenerateError(f"--task {task} needs --clip CLIP: {_NEEDS[task]}; without a clip use --task gen")

    # the window as training sees it: record (features, head cue, ego) -> collate (masks, normalisation)
    texts = _text_table(prompt, text_encoder)
    if window is not None:
        def image_factory():
            nonlocal image_encoder
            if image_encoder is None:
                from engine.encoders import ImageEncoder

                image_encoder = ImageEncoder()
            return image_encoder

        seen = _visible_ego_clip(window.clip, task, config.t_max)  # only the ego frames the task shows are encoded
        seen_window = Window(seen, 0, config.t_max)
        ego = ego_tokens(seen, image_factory, config.image_grid)
        record = window_record(seen_window, seen, ego, {}, "<clip>", crops=False)
        T_world_canon = window_features(window).T_world_canon
    else:
        record = None
        T_world_canon = np.eye(4)
    record = _padded_record(record, n, config.motion_dim, texts)
    data = TrainingData((DataSource("<clip>"),), [[record]], texts, t_max=config.t_max)
    spec = SampleSpec(0, 0, task, 0 if record.text_ids else None, show_ego=True)
    device = next(checkpoint.model.parameters()).device
    batch = data.collate([spec], checkpoint.normalizer, config).to(device)
    cond = batch.cond.without_padded_tail()  # (1, n', ...): only the frames asked for are computed
    x1 = batch.x1[:, :cond.padding_mask.shape[1]]
    uncond = cond.replace(text_visible=torch.zeros_like(cond.text_visible),
                          image_visible=torch.zeros_like(cond.image_visible))
    conditions_s = time.perf_counter() - started

    # flow from noise (tau = 0) to motion (tau = 1), or DDPM's reverse chain
    generator = torch.Generator().manual_seed(int(seed))
    x0 = torch.randn(batch.x1.shape, generator=generator)[:, :x1.shape[1]].to(device)  # the same noise as untrimmed
    model = checkpoint.model
    started = time.perf_counter()
    with torch.no_grad():
        def network(x, tau, conditions):
            if cancelled is not None and cancelled():
                raise GenerationCancelled("generation cancelled by its caller")
            if bf16:
                with torch.autocast(device.type, dtype=torch.bfloat16):
                    return model(x, tau, conditions).float()
            return model(x, tau, conditions)

        if objective == "ddpm_x0":
            x = DDPM_SAMPLERS[sampler](lambda x, t: network(x, t, cond), x0, steps, cond.motion_visible, x1,
                                       generator)
        else:
            velocity = guided_velocity(network, cond, uncond, float(guidance))
            x = SAMPLERS[sampler](velocity, x0, steps, cond.motion_visible, x1)
    sampling_s = time.perf_counter() - started
    if timings is not None:
        timings.update(conditions_s=conditions_s, sampling_s=sampling_s)

    features = checkpoint.normalizer.denormalize(x[0, :n].float().cpu()).numpy().astype(np.float64)
    if not np.isfinite(features).all():
        bad = int(np.argmax(~np.isfinite(features).all(axis=1)))
        raise NonFiniteOutputError(
            f"the model produced non-finite motion (first at frame {bad}) with checkpoint {checkpoint.path}; "
            f"nothing was written. Try another --seed, fewer --guidance, or a checkpoint that trained without NaNs")
    pose_aa, trans = features_to_motion(features, T_world_canon)
    if not (np.isfinite(pose_aa).all() and np.isfinite(trans).all()):
        raise NonFiniteOutputError(
            f"the model's features do not map to finite SMPL motion (checkpoint {checkpoint.path}); nothing was written")
    if task == "forecast" and continue_root:
        trans = root_continued(trans, min(forecast_frames(config.t_max), n))
    return _output_clip(pose_aa, trans, prompt, window.clip if window is not None else None)


def root_continued(trans: np.ndarray, n_visible: int, speed_frames: int = 3) -> np.ndarray:
    """trans (T, 3) m, world, z up, whose first n_visible frames are the given past: the
    frames after them moved by one horizontal offset, so that the first of them lies one
    step of the past's mean velocity (over its last `speed_frames` steps) beyond the
    past's last frame. Heights and the past are unchanged; a copy is returned."""
    trans = np.array(trans, dtype=np.float64)
    if not 1 <= n_visible < len(trans):
        return trans
    k = min(speed_frames, n_visible - 1)
    step = (trans[n_visible - 1] - trans[n_visible - 1 - k]) / k if k > 0 else np.zeros(3)
    offset = trans[n_visible - 1] + step - trans[n_visible]
    trans[n_visible:, :2] += offset[:2]
    return trans


# ----------------------------------------------------------------------------- checks

_NEEDS = {
    "recon": "reconstruction follows the clip's head poses and egocentric frames",
    "forecast": "forecasting continues the clip's first quarter of a window (2 s) of motion",
}


def _check_request(task, steps, sampler, duration_s, guidance, t_max, objective="flow_matching") -> None:
    if task not in TASKS:
        raise GenerateError(f"unknown task {task!r}; use one of {list(TASKS)}")
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise GenerateError(f"--steps must be an integer >= 1, got {steps!r} (50 is the paper's default)")
    samplers = SAMPLERS_BY_OBJECTIVE[objective]
    if sampler not in samplers:
        known = sorted(name for table in SAMPLERS_BY_OBJECTIVE.values() for name in table)
        if sampler not in known:
            raise GenerateError(f"unknown sampler {sampler!r}; use one of {sorted(samplers)}")
        kind = "a DDPM (x0-prediction)" if objective == "ddpm_x0" else "a flow-matching"
        raise GenerateError(
            f"--sampler {sampler} does not fit this checkpoint: it holds {kind} model; use --sampler "
            f"{' or '.join(sorted(samplers))}")
    if objective == "ddpm_x0":
        if steps > N_STEPS:
            raise GenerateError(
                f"--steps {steps} is more than the DDPM schedule's {N_STEPS} timesteps; use 1..{N_STEPS} "
                f"(50, the default, respaces the schedule; {N_STEPS} is the full one)")
        if guidance != 1.0:
            raise GenerateError(
                f"--guidance {guidance!r}: this DDPM baseline samples without classifier-free guidance (as "
                f"UniEgoMotion does); leave --guidance at 1")
    max_s = t_max / MOTION_FPS
    if not (isinstance(duration_s, (int, float, np.floating)) and np.isfinite(duration_s)) or not 0 < duration_s <= max_s + 1e-9:
        raise GenerateError(
            f"--duration must be in (0, {max_s:g}] seconds (the model's window is {t_max} frames at 30 fps), "
            f"got {duration_s!r}")
    if duration_s * MOTION_FPS < 0.5:
        raise GenerateError(f"--duration {duration_s!r} s is less than one frame at 30 fps; ask for at least 1/30 s")
    if not np.isfinite(guidance):
        raise GenerateError(f"--guidance must be a finite number (1 = no guidance), got {guidance!r}")


def _check_clip(task: str, clip: Clip, n: int, t_max: int) -> None:
    if task == "recon" and not clip.has_ego:  # head poses help a lot but may be missing (a video): masked
        raise GenerateError(
            "--task recon needs a clip with egocentric frames (and, best, head poses); this clip has no "
            "egocentric frames. Use --task gen (prompt only) or --task forecast with it")
    if task == "forecast":
        seen = forecast_frames(t_max)
        if n <= seen:
            raise GenerateError(
                f"--task forecast shows the first {seen} frames ({seen / MOTION_FPS:g} s) and predicts the rest; "
                f"--duration must be longer than that")
        if clip.n_frames < seen:
            raise GenerateError(
                f"--task forecast needs the clip's first {seen} frames ({seen / MOTION_FPS:g} s) of motion; this clip "
                f"has {clip.n_frames} frames at 30 fps. Use a longer clip or --task gen")


# ----------------------------------------------------------------------------- pieces


def _visible_ego_clip(clip: Clip, task: str, t_max: int) -> Clip:
    """The window's clip with only the ego frames `task` shows (engine.tasks): all for
    recon, the first 1 s for gen, the forecast span for forecast."""
    if clip.ego_times_s is None or task == "recon":
        return clip
    limit_s = GEN_EGO_SECONDS if task == "gen" else forecast_frames(t_max) / MOTION_FPS
    keep = clip.ego_times_s * MOTION_FPS < limit_s * MOTION_FPS - 1e-6
    if not keep.any():
        return clip.replace(ego_times_s=None, ego_frames=None, ego_features=None)
    return clip.replace(
        ego_times_s=clip.ego_times_s[keep],
        ego_frames=None if clip.ego_frames is None else clip.ego_frames[keep],
        ego_features=None if clip.ego_features is None else clip.ego_features[keep])


def _text_table(prompt: str | None, text_encoder) -> TextTable:
    if prompt is None or not prompt.strip():
        return TextTable.empty()
    if text_encoder is None:
        from engine.encoders import TextEncoder

        text_encoder = TextEncoder()
    encoded = text_encoder.encode([prompt.strip()])
    return TextTable.from_features(encoded)


def _padded_record(record, n: int, motion_dim: int, texts: TextTable):
    """The window record stretched to n frames (frames past the clip are predicted, so
    their zero features and head cues are never read) and pointing at the prompt."""
    from engine.batching import WindowRecord

    text_ids = (0,) if len(texts.pooled) else ()
    if record is None:
        return WindowRecord(np.zeros((n, motion_dim), np.float32), None, np.zeros(0, np.float32), None, text_ids, "<none>")
    pad = n - record.n_valid
    features = np.concatenate([record.features, np.zeros((pad, record.features.shape[1]), np.float32)])
    cue = record.head_cue
    if cue is not None:
        cue = np.concatenate([cue, np.zeros((pad, cue.shape[1]), np.float32)])
    return dataclasses.replace(record, features=features, head_cue=cue, text_ids=text_ids, segments=())


def _output_clip(pose_aa: np.ndarray, trans: np.ndarray, prompt: str | None, given: Clip | None) -> Clip:
    n = len(pose_aa)
    duration = (n - 1) / MOTION_FPS
    texts = [TextSegment(0.0, duration, prompt.strip())] if prompt and prompt.strip() else []
    if given is None:
        out = Clip(fps=MOTION_FPS, pose_aa=pose_aa.astype(np.float32), trans=trans.astype(np.float32), texts=texts,
                   source=SOURCE)
    else:
        # keep what the video shows (head camera, ego frames, scene, room) where it spans the output
        head = given.head_pose if given.head_pose is not None and len(given.head_pose) == n else None
        out = given.replace(fps=MOTION_FPS, pose_aa=pose_aa.astype(np.float32), trans=trans.astype(np.float32),
                            head_pose=head, texts=texts, labels=[], source=SOURCE)
        if out.ego_times_s is not None:
            keep = out.ego_times_s <= duration + 0.05
            out = out.replace(
                ego_times_s=out.ego_times_s[keep] if keep.any() else None,
                ego_frames=out.ego_frames[keep] if keep.any() and out.ego_frames is not None else None,
                ego_features=out.ego_features[keep] if keep.any() and out.ego_features is not None else None)
    validate_clip(out)
    return out
