"""Evaluation of checkpoints on a dataset split: the paper's tables as numbers (issue 5).

`evaluate(methods, data_dir, config)` runs every task of `config.tasks` for every
method (a named checkpoint) on every clip of the split, `config.seeds` times, with
`engine.generate.generate_motion` (a DDPM checkpoint samples with its DDPM sampler;
a model without a text stream ignores the prompt), and measures each sample with the
metric functions of `engine.metrics`:

    metric             per     better   source
    mpjpe_m            sample  lower    UniEgoMotion (global, no alignment), m
    pa_mpjpe_m         sample  lower    UniEgoMotion (per-frame similarity Procrustes), m
    air_ratio          sample  lower    UniEgoMotion (frames with every body point > 4 cm up)
    slide              sample  lower    EgoEgo foot sliding (weighted mm per 1/30 s frame)
    penetration        sample  lower    frames with a foot sole > 1 cm below the floor
    sem_sim            sample  higher   cos(pred, gt) / 2 + 0.5 in the evaluator's latent
    m_fid              set     lower    Frechet distance of unit embeddings (pred vs gt)
    r_precision_top1/3 sample  higher   HumanML3D: text ranks its own motion in a batch (gen)
    diversity          set     ->gt     mean distance of 300 random pairs (gen; gt beside it)
    object_accuracy    sample  higher   effector within 15 cm of the contact point
    object_error_m     sample  lower    effector's closest approach to the contact point, m
    head_position_m    sample  lower    generated head joint vs observed head (recon)
    head_velocity_m_per_s sample lower  their velocities (recon)

Frames measured: the frames the task predicts. Reconstruction and generation predict
the whole window (min(clip length, the model's t_max) frames); forecasting shows the
first quarter of the model's window (2 s of 8 s) and is measured on the frames after it.

Prompt: the clip's narrations in time order joined by ", then " (none: no prompt).

Object-directed ground truth. Clip files do not store the moments of contact, so:
- a synthetic dataset (its folder holds `synth.json`, clips named clip_NNNNNN.npz) has
  each clip's motion composed again with `engine.synth.world.synthesize_clip(seed,
  index, config, streams="text")` (no rendering, ~40 ms) and, when its motion is the
  stored one, its `interactions` (time, effector joint, object) are the contacts;
- otherwise, for each labelled segment of an object-directed skill (kick_ball: toes
  to the ball, reach_table: a hand to the table, pick_box: a hand to the box), the
  object is the clip's scene object that the segment's skill placed (the synthetic
  world lists each skill's target first, in plan order) and the contact is the
  (frame, effector) of the ground truth's closest approach to the object's box
  within the segment, kept when it comes within 15 cm.
The contact point is where the ground-truth effector is at contact; a sample's error is
its effector's closest approach to that point within the labelled segment (timing within
the segment is free: a generated kick may come a little earlier or later).

Bootstrap: percentile intervals (95 %, 1000 resamples, seeded) over samples; a set
metric (M-FID, diversity) is recomputed on each resample. Per-skill breakdowns put a clip
under every skill its labels name ("stand" fillers aside).
"""

from __future__ import annotations

import dataclasses
import json
import re
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from engine import metrics as M
from engine import skeleton as sk
from engine.checkpoint import LoadedCheckpoint, load_checkpoint
from engine.data.clip import Clip, read_clip
from engine.data.dataset import SPLITS, read_manifest
from engine.data.resample import resample_clip
from engine.errors import EgoPriMoError
from engine.generate import DEFAULT_SAMPLER, GenerateError, generate_motion
from engine.tasks import MOTION_FPS, TASKS, forecast_frames

DEFAULT_METHOD = "EgoPriMo"
GROUND_TRUTH = "Ground truth"  # the data measured by the same code: MPJPE 0, SemSim 1
TASK_TITLES = {"recon": "Reconstruction", "gen": "Generation", "forecast": "Forecasting"}
QUICK_SAMPLES = 4  # --quick: at most this many clips
QUICK_STEPS = 10  # --quick: at most this many sampling steps
CONTACT_SKILLS: dict[str, tuple[str, ...]] = {
    "kick_ball": ("left_foot", "right_foot"),  # toes to the ball
    "reach_table": ("left_hand", "right_hand"),
    "pick_box": ("left_hand", "right_hand"),
}
FILLER_SKILLS = ("stand",)
NO_EVALUATOR = "n/a (no evaluator: train one with `egoprimo train-evaluator`)"


class EvaluationError(EgoPriMoError, ValueError):
    """An evaluation request that cannot run: the message names what was wrong."""


@dataclass(frozen=True)
class MetricSpec:
    key: str
    label: str
    better: str  # "lower", "higher" or "gt" (closest to the ground truth's)
    unit: str = ""
    per: str = "sample"  # or "set": recomputed on each bootstrap resample
    evaluator: bool = False  # needs the text-motion evaluator
    digits: int = 3  # decimals the report prints (means that print alike are a tie)

    @property
    def arrow(self) -> str:
        return {"lower": "↓", "higher": "↑", "gt": "→gt"}[self.better]

    def shortfall(self, value: float, gt: float | None) -> float | None:
        """How far `value` is from the best: lower is better for every metric (None: a
        "closest to the ground truth" metric without the ground truth's value)."""
        if self.better == "lower":
            return value
        if self.better == "higher":
            return -value
        return None if gt is None else abs(value - gt)


METRICS: tuple[MetricSpec, ...] = (
    MetricSpec("mpjpe_m", "MPJPE", "lower", "m"),
    MetricSpec("pa_mpjpe_m", "PA-MPJPE", "lower", "m"),
    MetricSpec("air_ratio", "Air", "lower"),
    MetricSpec("m_fid", "M-FID", "lower", per="set", evaluator=True),
    MetricSpec("sem_sim", "SemSim", "higher", evaluator=True),
    MetricSpec("slide", "Slide", "lower", "mm/frame", digits=2),
    MetricSpec("penetration", "Penetration", "lower"),
    MetricSpec("r_precision_top1", "R-prec top-1", "higher", evaluator=True),
    MetricSpec("r_precision_top3", "R-prec top-3", "higher", evaluator=True),
    MetricSpec("diversity", "Diversity", "gt", per="set", evaluator=True),
    MetricSpec("object_accuracy", "Object acc.", "higher"),
    MetricSpec("object_error_m", "Object err.", "lower", "m"),
    MetricSpec("head_position_m", "Head pos.", "lower", "m"),
    MetricSpec("head_velocity_m_per_s", "Head vel.", "lower", "m/s"),
)
METRIC = {m.key: m for m in METRICS}
PAPER_COLUMNS = ("mpjpe_m", "pa_mpjpe_m", "air_ratio", "m_fid", "sem_sim", "slide")  # tables 1 and 2
ABLATION_COLUMNS = ("mpjpe_m", "pa_mpjpe_m", "air_ratio", "slide")  # table 3

# The paper's own numbers (seed/egoprimo-paper.tex, tables 1-3; REFERENCES.md): Nymeria and
# EgoExo4D, real data; context only, not comparable with numbers measured here.
PAPER_TABLE1 = {  # (dataset, method) -> columns of PAPER_COLUMNS
    ("Nymeria", "UniEgoMotion"): (1.040, 0.125, 0.035, 0.023, 0.807, 4.35),
    ("Nymeria", "EgoPriMo"): (0.477, 0.113, 0.024, 0.032, 0.855, 1.26),
    ("EgoExo4D", "UniEgoMotion"): (0.488, 0.116, 0.055, 0.041, 0.836, 1.84),
    ("EgoExo4D", "EgoPriMo"): (0.454, 0.108, 0.046, 0.040, 0.848, 4.42),
}
PAPER_TABLE2 = {  # (task, method) -> columns of PAPER_COLUMNS, Nymeria
    ("recon", "UniEgoMotion"): (1.591, 0.131, 0.256, 0.070, 0.812, 1.48),
    ("recon", "EgoPriMo"): (0.301, 0.106, 0.026, 0.026, 0.874, 1.35),
    ("gen", "UniEgoMotion"): (1.040, 0.125, 0.035, 0.023, 0.807, 4.35),
    ("gen", "EgoPriMo"): (0.477, 0.113, 0.024, 0.032, 0.855, 1.26),
    ("forecast", "UniEgoMotion"): (0.888, 0.124, 0.079, 0.066, 0.801, 2.72),
    ("forecast", "EgoPriMo"): (0.456, 0.111, 0.026, 0.029, 0.860, 1.24),
}
PAPER_TABLE3 = {  # (architecture, data / recipe) -> columns of ABLATION_COLUMNS, Nymeria generation
    ("Triple-stream DiT", "Nymeria-only"): (0.560, 0.109, 0.045, 3.92),
    ("Single-stream concat", "Full mixture"): (0.497, 0.118, 0.038, 1.39),
    ("Triple-stream DiT", "Full mixture"): (0.477, 0.113, 0.024, 1.26),
}
ARCHITECTURES = {"TripleStreamDiT": "Triple-stream DiT", "SingleStreamConcatDiT": "Single-stream concat",
                 "UniEgoMotion": "UniEgoMotion decoder"}


# ----------------------------------------------------------------------------- requests


@dataclass(frozen=True)
class Method:
    """A checkpoint under the name its rows carry in the tables."""

    name: str
    checkpoint: Path
    steps: int | None = None  # sampling steps for this method alone; None: the EvalConfig's


def parse_method(spec: str) -> Method:
    """`NAME=CKPT` or `NAME=CKPT@STEPS` (a --compare entry) -> Method; the folder must exist.
    STEPS samples this method alone with that many steps (e.g. a DDPM's whole 1000-step chain)."""
    name, sep, path = spec.partition("=")
    if not sep or not name.strip() or not path.strip():
        raise EvaluationError(f"--compare {spec!r}: expected NAME=CHECKPOINT[@STEPS], e.g. "
                              f"UniEgoMotion=runs/uem/checkpoint or 'UniEgoMotion 1000=runs/uem/checkpoint@1000'")
    path, steps = path.strip(), None
    if "@" in path:
        path, _, steps_text = path.rpartition("@")
        if not steps_text.isdigit() or int(steps_text) < 1:
            raise EvaluationError(f"--compare {spec!r}: the steps after '@' must be an integer >= 1, "
                                  f"got {steps_text!r}")
        steps = int(steps_text)
    checkpoint = Path(path)
    if not checkpoint.is_dir():
        raise EvaluationError(f"--compare {spec!r}: no checkpoint folder {checkpoint} (pass a folder written by "
                              f"`egoprimo train`)")
    return Method(name.strip(), checkpoint, steps)


def parse_tasks(text: str | Sequence[str]) -> tuple[str, ...]:
    """"recon,gen,forecast" -> ("recon", "gen", "forecast"), in the order given, no repeats."""
    items = [t.strip() for t in (text.split(",") if isinstance(text, str) else text) if t.strip()]
    unknown = [t for t in items if t not in TASKS]
    if unknown or not items:
        raise EvaluationError(f"--tasks {','.join(items) if items else text!r}: unknown task "
                              f"{', '.join(map(repr, unknown)) or '(none given)'}; use a comma-separated subset of "
                              f"{','.join(TASKS)}")
    return tuple(dict.fromkeys(items))


@dataclass(frozen=True)
class EvalConfig:
    """What an evaluation runs. samples: at most this many clips of the split (None: all).
    quick: at most QUICK_SAMPLES clips and QUICK_STEPS sampling steps (a CI-sized run)."""

    tasks: tuple[str, ...] = TASKS
    split: str = "test"
    steps: int = 50  # the paper's 50 Euler steps; DDPM models: 50 respaced steps
    samples: int | None = None
    seeds: int = 1
    resamples: int = 1000
    ci: float = 0.95
    bootstrap_seed: int = 0
    quick: bool = False

    def __post_init__(self) -> None:
        parse_tasks(self.tasks)
        if self.split not in SPLITS:
            raise EvaluationError(f"--split {self.split!r}: use one of {', '.join(SPLITS)}")
        for name in ("steps", "seeds", "resamples"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise EvaluationError(f"--{name} must be an integer >= 1, got {value!r}")
        if self.samples is not None and (isinstance(self.samples, bool) or not isinstance(self.samples, int)
                                         or self.samples < 1):
            raise EvaluationError(f"--samples must be an integer >= 1 (or left out for all clips), got {self.samples!r}")
        if not 0 < self.ci < 1:
            raise EvaluationError(f"the confidence level must be in (0, 1), got {self.ci}")

    @property
    def effective_steps(self) -> int:
        return self.steps_for(None)

    def steps_for(self, method_steps: int | None) -> int:
        """Sampling steps of a method (its own, else --steps), capped at QUICK_STEPS in quick mode."""
        steps = method_steps or self.steps
        return min(steps, QUICK_STEPS) if self.quick else steps

    @property
    def effective_samples(self) -> int | None:
        if not self.quick:
            return self.samples
        return min(self.samples or QUICK_SAMPLES, QUICK_SAMPLES)


# ----------------------------------------------------------------------------- clips and contacts


@dataclass(frozen=True)
class Contact:
    """An object-directed moment of a clip: `joint` (SMPL index) meets `point_xyz` (world m,
    where the ground-truth effector is then) at `frame` (30 fps) during the labelled
    segment [start, stop) of `skill`. source: "synth" (the world's own interaction) or
    "closest approach" (found in the ground truth)."""

    skill: str
    joint: int
    frame: int
    point_xyz: np.ndarray
    start: int
    stop: int
    source: str


@dataclass
class EvalClip:
    """A clip of the split at 30 fps, ready to condition on (ego frames encoded once)."""

    name: str
    clip: Clip  # its ego frames replaced by their pooled features
    gt_joints: np.ndarray  # (T, 24, 3) world m
    prompt: str | None
    skills: tuple[str, ...]
    contacts: tuple[Contact, ...]
    ego_cells: dict[int, np.ndarray] = dataclasses.field(default_factory=dict)  # grid g -> (N, g, g, 1280)

    def for_grid(self, grid: int) -> Clip:
        """The clip as a model with image_grid `grid` reads it (engine.batching.ego_tokens)."""
        if not grid or grid not in self.ego_cells:
            return self.clip
        return self.clip.replace(ego_features=self.ego_cells[grid])


def prompt_of(clip: Clip) -> str | None:
    texts = sorted(clip.texts, key=lambda s: s.start_s)
    return ", then ".join(t.text.strip() for t in texts if t.text.strip()) or None


def skills_of(clip: Clip) -> tuple[str, ...]:
    return tuple(dict.fromkeys(label.text for label in clip.labels if label.text not in FILLER_SKILLS))


def _segment_frames(start_s: float, end_s: float, n_frames: int) -> tuple[int, int]:
    start = max(0, int(np.floor(start_s * MOTION_FPS + 1e-6)))
    return start, max(start + 1, min(n_frames, int(np.ceil(end_s * MOTION_FPS - 1e-6)) + 1))


def _box_distance_m(points: np.ndarray, obj) -> np.ndarray:
    """(..., 3) world points -> (...,) distance to the object's oriented box, m (0 inside)."""
    from engine import rotations as rot

    R = np.asarray(rot.quat_wxyz_to_matrix(np.asarray(obj.quat_wxyz, np.float64)), np.float64)
    local = (points - np.asarray(obj.pos)) @ R  # R^T (p - pos), row vectors
    outside = np.maximum(np.abs(local) - np.asarray(obj.size) / 2.0, 0.0)
    return np.linalg.norm(outside, axis=-1)


def _synth_interactions(root: Path, name: str, clip: Clip):
    """The interactions of a synthetic clip composed again from its dataset's seed and config,
    or None when the folder is not a synthetic dataset or the motion differs."""
    match = re.fullmatch(r"clip_(\d+)\.npz", Path(name).name)
    info_path = root / "synth.json"
    if match is None or not info_path.is_file():
        return None
    try:
        from engine.synth.world import SynthConfig, synthesize_clip

        info = json.loads(info_path.read_text())
        values = {k: tuple(v) if isinstance(v, list) else v for k, v in info["config"].items()}
        made = synthesize_clip(int(info["seed"]), int(match.group(1)), SynthConfig(**values), streams="text")
    except (KeyError, TypeError, ValueError, OSError):
        return None
    same = made.clip.pose_aa.shape == clip.pose_aa.shape and np.allclose(made.clip.pose_aa, clip.pose_aa, atol=1e-4)
    return made.interactions if same else None


def find_contacts(clip: Clip, gt_joints: np.ndarray, interactions=None) -> tuple[Contact, ...]:
    """The object-directed contacts of a clip at 30 fps (see the module doc). interactions:
    the synthetic world's (engine.synth.skills.Interaction), or None to search the ground
    truth for the closest approach to each target object."""
    n = len(gt_joints)
    segments = [(label.text, *_segment_frames(label.start_s, label.end_s, n)) for label in clip.labels]
    contacts = []
    if interactions is not None:
        for inter in interactions:
            frame = round(inter.time_s * MOTION_FPS)
            owner = [s for s in segments if s[1] <= frame < s[2] and s[0] in CONTACT_SKILLS]
            if not owner or inter.joint not in sk.JOINT_INDEX or not 0 <= frame < n:
                continue
            skill, start, stop = owner[0]
            joint = sk.JOINT_INDEX[inter.joint]
            contacts.append(Contact(skill, joint, frame, gt_joints[frame, joint].copy(), start, stop, "synth"))
        return tuple(contacts)
    from engine.synth.skills import SKILLS

    targets = iter(clip.scene)  # the synthetic world lists each skill's target first, in plan order
    for skill, start, stop in segments:
        needs = SKILLS[skill].needs if skill in SKILLS else None
        if needs is None:
            continue
        obj = next(targets, None)
        if obj is None:
            break
        if skill not in CONTACT_SKILLS:
            continue
        joints = [sk.JOINT_INDEX[j] for j in CONTACT_SKILLS[skill]]
        dist = _box_distance_m(gt_joints[start:stop][:, joints], obj)  # (F, J)
        f, j = np.unravel_index(int(np.argmin(dist)), dist.shape)
        if dist[f, j] <= M.OBJECT_CONTACT_THRESHOLD_M:
            frame = start + int(f)
            contacts.append(Contact(skill, joints[j], frame, gt_joints[frame, joints[j]].copy(), start, stop,
                                    "closest approach"))
    return tuple(contacts)


def load_eval_clips(data_dir: str | Path, split: str = "test", samples: int | None = None,
                    image_encoder=None, progress: bool = True, image_grids: tuple[int, ...] = ()) -> list[EvalClip]:
    """The clips of a dataset's split (the first `samples` in manifest order), at 30 fps,
    their ego frames encoded once (pooled EfficientNet-Lite0 features, and the cells of
    each grid in `image_grids`, for models with image grid tokens) so every method, task
    and seed reuses them."""
    from tqdm import tqdm

    root = Path(data_dir)
    if not root.exists():
        raise EvaluationError(f"--data {root}: no such dataset folder")
    manifest = read_manifest(root)
    entries = manifest.split(split)
    if not entries:
        counts = {s: len(manifest.split(s)) for s in SPLITS}
        raise EvaluationError(f"--data {root}: the {split!r} split is empty (clips per split: {counts}); pass "
                              f"--split with one that has clips")
    entries = entries[:samples] if samples else entries
    out = []
    for entry in tqdm(entries, desc=f"clips of {root.name}/{split}", unit="clip", disable=not progress):
        clip = resample_clip(read_clip(manifest.clip_path(entry)), MOTION_FPS)
        cells = {}
        if clip.ego_frames is not None and clip.ego_features is None:
            if image_encoder is None:
                from engine.encoders import ImageEncoder

                image_encoder = ImageEncoder()
            encoded = {g: image_encoder.encode(clip.ego_frames, grid=g) for g in sorted({g for g in image_grids if g})}
            cells = {g: np.asarray(e.grid, np.float32) for g, e in encoded.items()}  # each (N, g, g, 1280)
            # a grid pass carries the pooled features too: the frames go through the network once per grid
            pooled = (next(iter(encoded.values())) if encoded else image_encoder.encode(clip.ego_frames)).pooled
            clip = clip.replace(ego_frames=None, ego_features=np.asarray(pooled, np.float32))
        gt = np.asarray(sk.joints_from_pose(clip.pose_aa.astype(np.float64), clip.trans.astype(np.float64)))
        interactions = _synth_interactions(manifest.root, entry.path, clip)
        out.append(EvalClip(entry.path, clip, gt, prompt_of(clip), skills_of(clip),
                            find_contacts(clip, gt, interactions), cells))
    return out


# ----------------------------------------------------------------------------- per-sample metrics


def sample_metrics(pred_joints: np.ndarray, gt_joints: np.ndarray, observed_head_xyz: np.ndarray | None = None,
                   contacts: Sequence[Contact] = (), pred_full: np.ndarray | None = None,
                   first_frame: int = 0) -> dict[str, float]:
    """The per-sample metrics of one prediction, on the frames measured.

    pred_joints, gt_joints: (F, 24, 3) world m, the measured frames. observed_head_xyz: (F, 3)
    the observed head positions there (reconstruction), or None. contacts: the clip's; those
    whose frame lies in the measured frames [first_frame, first_frame + F) count, measured
    on pred_full (the whole predicted window, (T, 24, 3); default pred_joints) within their
    segment. Metrics without data (no contact, no head) are absent."""
    out = {
        "mpjpe_m": M.mpjpe_m(pred_joints, gt_joints),
        "pa_mpjpe_m": M.pa_mpjpe_m(pred_joints, gt_joints),
        "air_ratio": float(M.air_ratio(pred_joints)),
        "slide": float(M.foot_sliding_egoego(pred_joints)),
        "penetration": M.ground_penetration(pred_joints).frame_fraction,
    }
    if observed_head_xyz is not None and len(pred_joints) >= 2:
        head = M.head_consistency(pred_joints[:, M.HEAD_JOINT], observed_head_xyz)
        out["head_position_m"] = head["position_m"]
        out["head_velocity_m_per_s"] = head["velocity_m_per_s"]
    full = pred_joints if pred_full is None else pred_full
    last = first_frame + len(pred_joints)
    errors = [M.object_contact_error_m(full[max(c.start, first_frame):min(c.stop, len(full))], c.joint, c.point_xyz)
              for c in contacts if first_frame <= c.frame < min(last, len(full))]
    if errors:
        out["object_error_m"] = float(np.mean(errors))
        out["object_accuracy"] = M.object_directed_accuracy(errors)
    return out


@dataclass
class Sample:
    """One prediction and its measurements."""

    method: str
    task: str
    clip: str
    seed: int
    skills: tuple[str, ...]
    first_frame: int  # the measured frames are [first_frame, n_frames) of the window
    n_frames: int
    metrics: dict[str, float]
    pred_pose_aa: np.ndarray | None = None  # (n_frames, 24, 3) the whole predicted window (for filmstrips)
    pred_trans: np.ndarray | None = None
    pred_emb: np.ndarray | None = None  # (D,) evaluator latent of the measured frames
    gt_emb: np.ndarray | None = None
    text_emb: np.ndarray | None = None


@dataclass(frozen=True)
class MethodInfo:
    name: str
    checkpoint: str
    step: int
    model_class: str
    architecture: str
    objective: str
    sampler: str
    data: str
    t_max: int
    steps: int  # sampling steps used
    parameters: int  # the network's, for the equal-budget comparison (within 20 %)


def describe(name: str, loaded: LoadedCheckpoint, steps: int) -> MethodInfo:
    """The header line and table 3's columns of a method. data: the mixture it was trained on,
    with "ego windows only" when its training drew only windows with ego frames."""
    cls = type(loaded.model).__name__
    objective = getattr(type(loaded.model), "objective", "flow_matching")
    sources = loaded.train_config.get("data") or []
    data = ", ".join(f"{Path(str(s.get('path', s))).name}:{s.get('weight', 1):g}" if isinstance(s, dict) else str(s)
                     for s in sources) or "unknown"
    ego_only = loaded.train_config.get("ego_windows_only")
    if ego_only is None:  # the model class's rule, as engine.train.TrainConfig.draws_ego_windows_only
        ego_only = bool(getattr(type(loaded.model), "ego_windows_only", False))
    if ego_only:
        data += " (ego windows only)"
    return MethodInfo(name, str(loaded.path), int(loaded.step), cls, ARCHITECTURES.get(cls, cls), objective,
                      DEFAULT_SAMPLER.get(objective, "euler"), data, int(loaded.model_config.t_max), steps,
                      sum(p.numel() for p in loaded.model.parameters()))


def measure(task: str, clip: EvalClip, pred: Clip | None, t_max: int) -> tuple[int, int, dict, np.ndarray | None]:
    """(first_frame, n, metrics, pred joints of the whole window) of a prediction (None: the
    ground truth itself, measured as if predicted by a perfect model)."""
    if pred is None:
        n = min(clip.clip.n_frames, t_max)
        pred_full = clip.gt_joints[:n]
    else:
        pred_full = np.asarray(sk.joints_from_pose(pred.pose_aa.astype(np.float64), pred.trans.astype(np.float64)))
        n = len(pred_full)
    first = forecast_frames(t_max) if task == "forecast" else 0
    gt = clip.gt_joints[first:n]
    head = None
    if task == "recon" and clip.clip.head_pose is not None:
        head = np.asarray(clip.clip.head_pose[first:n, :3], np.float64)
    return first, n, sample_metrics(pred_full[first:n], gt, head, clip.contacts, pred_full, first), pred_full


# ----------------------------------------------------------------------------- bootstrap


@dataclass(frozen=True)
class Summary:
    """A metric over samples: the point value and its bootstrap interval [lo, hi]; or,
    with `missing`, why there is no number."""

    mean: float | None
    lo: float | None = None
    hi: float | None = None
    n: int = 0
    missing: str = ""

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def bootstrap_ci(values, statistic: Callable[[np.ndarray], float] | None = None, resamples: int = 1000,
                 ci: float = 0.95, seed: int = 0) -> tuple[float, float, float]:
    """(point, lo, hi): the statistic of `values` (N,) or (N, ...) rows and its percentile
    bootstrap interval: `resamples` resamples of N rows drawn with replacement (seeded),
    the (1 - ci) / 2 and (1 + ci) / 2 quantiles of the statistic over them. statistic:
    None is the mean (computed for all resamples at once), else rows -> float."""
    values = np.asarray(values, np.float64)
    if len(values) == 0:
        raise ValueError("bootstrap_ci: no values")
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(values), (resamples, len(values)))  # (B, N)
    if statistic is None:
        point = float(values.mean())
        stats = values[idx].reshape(resamples, len(values), -1).mean(axis=1)[:, 0]
    else:
        point = float(statistic(values))
        stats = np.array([statistic(values[i]) for i in idx])
    lo, hi = np.quantile(stats, [(1 - ci) / 2, (1 + ci) / 2])
    return point, float(lo), float(hi)


def summarize(values: Sequence[float], config: EvalConfig, statistic=None) -> Summary:
    values = [v for v in values if v is not None and np.isfinite(v)] if statistic is None else values
    if len(values) == 0:
        return Summary(None, missing="n/a (no sample)")
    point, lo, hi = bootstrap_ci(values, statistic, config.resamples, config.ci, config.bootstrap_seed)
    return Summary(point, lo, hi, len(values))


def fast_m_fid(pred_emb: np.ndarray, gt_emb: np.ndarray) -> float:
    """`metrics.m_fid`, computed in the span of the (unit) embeddings when they are fewer than
    their dimension: the Frechet distance is invariant to an orthonormal change of basis, and
    the means and covariances of both sets lie in that span, so the number is the same."""
    pred = pred_emb / np.linalg.norm(pred_emb, axis=-1, keepdims=True)
    gt = gt_emb / np.linalg.norm(gt_emb, axis=-1, keepdims=True)
    both = np.concatenate([pred, gt])
    if len(both) < both.shape[1]:
        Q, _ = np.linalg.qr(both.T)  # (D, N+M) orthonormal basis of the span
        pred, gt = pred @ Q, gt @ Q
    with warnings.catch_warnings():  # few samples: singular covariances, which sqrtm warns about
        warnings.filterwarnings("ignore", message="Matrix is singular")
        return M.frechet_distance(pred, gt)


def r_precision_hits(text_emb: np.ndarray, motion_emb: np.ndarray, k: int, batch: int, seed: int = 0) -> np.ndarray:
    """(N,) 0/1 per text: its own motion ranks in the top k of its batch, by the rule of
    `metrics.r_precision` (same shuffle, cosine, ties against the match, the last
    incomplete batch dropped: those texts get NaN). Their mean is r_precision's top-k."""
    text = text_emb / np.linalg.norm(text_emb, axis=-1, keepdims=True)
    motion = motion_emb / np.linalg.norm(motion_emb, axis=-1, keepdims=True)
    order = np.random.default_rng(seed).permutation(len(text))
    n_batches = len(text) // batch
    idx = order[: n_batches * batch].reshape(n_batches, batch)
    sim = np.einsum("bid,bjd->bij", text[idx], motion[idx])
    rank = (sim >= np.diagonal(sim, axis1=-2, axis2=-1)[..., None]).sum(axis=-1) - 1
    hits = np.full(len(text), np.nan)
    hits[idx.reshape(-1)] = (rank < k).reshape(-1).astype(np.float64)
    return hits


# ----------------------------------------------------------------------------- standings


@dataclass(frozen=True)
class Standing:
    """One metric of one task: our method's mean against another method's."""

    task: str
    metric: str
    other: str
    ours: float
    theirs: float
    verdict: str  # "ahead", "tied" (the same number as the report prints it) or "behind"
    overlap: bool | None  # whether the two 95 % intervals overlap (None: an interval is missing)


def standings(result: EvaluationResult, ours: str, keys: Sequence[str]) -> list[Standing]:
    """`ours` against every other method on each task's `keys` (metrics without a number on
    either side are left out), so the report can say where it is not ahead."""
    out = []
    for task in result.config.tasks:
        for key in keys:
            spec = METRIC.get(key)
            mine = result.summary(ours, task, key)
            if spec is None or mine.mean is None:
                continue
            gt = result.summary(GROUND_TRUTH, task, key).mean
            for other in result.method_names:
                theirs = result.summary(other, task, key)
                if other == ours or theirs.mean is None:
                    continue
                a, b = spec.shortfall(mine.mean, gt), spec.shortfall(theirs.mean, gt)
                if a is None or b is None:
                    continue
                if f"{mine.mean:.{spec.digits}f}" == f"{theirs.mean:.{spec.digits}f}":
                    verdict = "tied"
                else:
                    verdict = "ahead" if a < b else "behind"
                overlap = None
                if None not in (mine.lo, mine.hi, theirs.lo, theirs.hi) and mine.n > 1 and theirs.n > 1:
                    overlap = not (mine.hi < theirs.lo or theirs.hi < mine.lo)
                out.append(Standing(task, key, other, mine.mean, theirs.mean, verdict, overlap))
    return out


# ----------------------------------------------------------------------------- the run


@dataclass
class EvaluationResult:
    config: EvalConfig
    data_dir: str
    methods: list[MethodInfo]
    clips: list[EvalClip]
    samples: list[Sample]  # every method's, and GROUND_TRUTH's
    summaries: dict  # method -> task -> metric key -> Summary
    per_skill: dict  # method -> task -> skill -> metric key -> Summary
    skipped: list[dict]  # {method, task, clip, reason}
    evaluator: str  # its folder, or why there is none
    has_evaluator: bool
    r_precision_batch: int | None
    wall_s: float = 0.0

    def summary(self, method: str, task: str, key: str) -> Summary:
        return self.summaries.get(method, {}).get(task, {}).get(key) or Summary(None, missing="n/a (not run)")

    @property
    def method_names(self) -> list[str]:
        return [m.name for m in self.methods]

    def to_dict(self) -> dict:
        """Every number, JSON-ready (NaN-free: a missing number is null with its reason)."""
        def table(nested):
            return {k: table(v) if isinstance(v, dict) else v.to_dict() for k, v in nested.items()}

        return {
            "format": "egoprimo-eval-v1",
            "config": {**dataclasses.asdict(self.config), "steps_used": self.config.effective_steps},
            "data": self.data_dir,
            "methods": [dataclasses.asdict(m) for m in self.methods],
            "clips": [{"name": c.name, "skills": list(c.skills), "prompt": c.prompt,
                       "contacts": [{"skill": x.skill, "joint": sk.JOINT_NAMES[x.joint], "frame": x.frame,
                                     "source": x.source} for x in c.contacts]} for c in self.clips],
            "evaluator": self.evaluator,
            "r_precision_batch": self.r_precision_batch,
            "summaries": table(self.summaries),
            "per_skill": table(self.per_skill),
            "samples": [{"method": s.method, "task": s.task, "clip": s.clip, "seed": s.seed, "skills": list(s.skills),
                         "first_frame": s.first_frame, "n_frames": s.n_frames, "metrics": s.metrics}
                        for s in self.samples],
            "skipped": self.skipped,
            "paper": {"table1": {f"{d} / {m}": dict(zip(PAPER_COLUMNS, v)) for (d, m), v in PAPER_TABLE1.items()},
                      "table2": {f"{t} / {m}": dict(zip(PAPER_COLUMNS, v)) for (t, m), v in PAPER_TABLE2.items()},
                      "table3": {f"{a} / {d}": dict(zip(ABLATION_COLUMNS, v)) for (a, d), v in PAPER_TABLE3.items()}},
            "wall_s": self.wall_s,
        }


def load_optional_evaluator(directory: str | Path | None):
    """(Evaluator or None, description): the evaluator of `directory` (None: the shipped
    assets/evaluator), or None and why, when there is none or it does not load."""
    from engine.evaluator import load_evaluator

    if directory is None:
        try:
            from assets import asset_path

            directory = asset_path("evaluator")
        except FileNotFoundError:
            return None, f"{NO_EVALUATOR}; none is shipped in assets/evaluator"
    try:
        return load_evaluator(directory), str(directory)
    except (EgoPriMoError, OSError) as exc:
        return None, f"{NO_EVALUATOR}; {directory} did not load: {exc}"


def evaluate(methods: Sequence[Method], data_dir: str | Path, config: EvalConfig = EvalConfig(),
             evaluator_dir: str | Path | None = None, evaluator=None, progress: bool = True,
             device: str = "cpu") -> EvaluationResult:
    """Run every task for every method on the split; measure, bootstrap, break down by skill.
    evaluator: an engine.evaluator.Evaluator to use (else loaded from evaluator_dir, see
    `load_optional_evaluator`); without one the evaluator metrics are "n/a"."""
    from tqdm import tqdm

    started = time.perf_counter()
    if not methods:
        raise EvaluationError("no method to evaluate: pass --checkpoint (and --compare NAME=CKPT)")
    names = [m.name for m in methods]
    if len(set(names)) != len(names) or GROUND_TRUTH in names:
        raise EvaluationError(f"method names must be distinct and not {GROUND_TRUTH!r}, got {names}")
    for m in methods:
        if not Path(m.checkpoint).is_dir():
            raise EvaluationError(f"{m.name}: no checkpoint folder {m.checkpoint}")
    loaded = {m.name: load_checkpoint(m.checkpoint, device=device) for m in methods}
    infos = [describe(m.name, loaded[m.name], config.steps_for(m.steps)) for m in methods]
    if evaluator is not None:
        evaluator_text = str(getattr(evaluator, "path", None) or "<in memory>")
    else:
        evaluator, evaluator_text = load_optional_evaluator(evaluator_dir)
    grids = tuple(int(getattr(c.model_config, "image_grid", 0)) for c in loaded.values())
    clips = load_eval_clips(data_dir, config.split, config.effective_samples, progress=progress, image_grids=grids)

    from engine.encoders import TextEncoder

    text_encoder = TextEncoder() if any(c.prompt for c in clips) else None
    samples: list[Sample] = []
    skipped: list[dict] = []
    runs = [(m, task, c, seed) for m in methods for task in config.tasks for c in clips for seed in range(config.seeds)]
    bar = tqdm(runs, desc="eval", unit="sample", disable=not progress)
    for method, task, clip, seed in bar:
        ckpt = loaded[method.name]
        t_max = int(ckpt.model_config.t_max)
        n = min(clip.clip.n_frames, t_max)
        bar.set_postfix_str(f"{method.name} {task} {clip.name}")
        try:
            pred = generate_motion(ckpt, clip.prompt, clip.for_grid(ckpt.model_config.image_grid), task=task,
                                   steps=config.steps_for(method.steps), seed=seed,
                                   duration_s=n / MOTION_FPS, text_encoder=text_encoder)
        except GenerateError as exc:
            skipped.append({"method": method.name, "task": task, "clip": clip.name, "seed": seed, "reason": str(exc)})
            continue
        first, n_out, values, _ = measure(task, clip, pred, t_max)
        samples.append(Sample(method.name, task, clip.name, seed, clip.skills, first, n_out, values,
                              pred.pose_aa, pred.trans))
    # the ground truth through the same code, on the frames the first method measures
    t_max0 = int(loaded[methods[0].name].model_config.t_max)
    for task in config.tasks:
        for clip in clips:
            first, n_out, values, _ = measure(task, clip, None, t_max0)
            samples.append(Sample(GROUND_TRUTH, task, clip.name, 0, clip.skills, first, n_out, values))

    rp_batch = None
    if evaluator is not None:
        rp_batch = _embed(samples, clips, evaluator)
    result = EvaluationResult(config, str(data_dir), infos, clips, samples, {}, {}, skipped, evaluator_text,
                              evaluator is not None, rp_batch)
    for name in [*names, GROUND_TRUTH]:
        for task in config.tasks:
            chosen = [s for s in samples if s.method == name and s.task == task]
            result.summaries.setdefault(name, {})[task] = summarize_samples(chosen, config, evaluator is not None,
                                                                            rp_batch)
            by_skill = {}
            for skill in sorted({k for s in chosen for k in s.skills}):
                subset = [s for s in chosen if skill in s.skills]
                by_skill[skill] = summarize_samples(subset, config, evaluator is not None, None)
            result.per_skill.setdefault(name, {})[task] = by_skill
    result.wall_s = time.perf_counter() - started
    return result


def _embed(samples: list[Sample], clips: list[EvalClip], evaluator) -> int | None:
    """Evaluator latents of every sample's measured frames (pred and gt) and of its prompt;
    SemSim per sample; R-precision hits per generated sample. Returns the R-precision batch."""
    by_name = {c.name: c for c in clips}
    preds, gts = [], []
    for s in samples:
        clip = by_name[s.clip]
        gts.append(clip.gt_joints[s.first_frame:s.n_frames])
        if s.pred_pose_aa is None:
            preds.append(gts[-1])
        else:
            joints = sk.joints_from_pose(s.pred_pose_aa.astype(np.float64), s.pred_trans.astype(np.float64))
            preds.append(np.asarray(joints)[s.first_frame:s.n_frames])
    pred_emb = evaluator.embed_motion(preds)
    gt_emb = evaluator.embed_motion(gts)
    prompts = sorted({by_name[s.clip].prompt for s in samples if by_name[s.clip].prompt})
    text_by_prompt = dict(zip(prompts, evaluator.embed_text(prompts))) if prompts else {}
    for s, p, g in zip(samples, pred_emb, gt_emb):
        s.pred_emb, s.gt_emb = np.asarray(p, np.float64), np.asarray(g, np.float64)
        s.metrics["sem_sim"] = M.sem_sim(s.pred_emb[None], s.gt_emb[None])
        prompt = by_name[s.clip].prompt
        s.text_emb = None if prompt is None else np.asarray(text_by_prompt[prompt], np.float64)
    batch = None
    groups = {(s.method, s.task, s.seed) for s in samples if s.task == "gen"}
    for key in groups:
        group = [s for s in samples if (s.method, s.task, s.seed) == key and s.text_emb is not None]
        if len(group) < 2:
            continue
        batch = min(M.R_PRECISION_BATCH, len(group))
        text = np.stack([s.text_emb for s in group])
        motion = np.stack([s.pred_emb for s in group])
        for k in (1, 3):
            if k <= batch:
                for s, hit in zip(group, r_precision_hits(text, motion, k, batch)):
                    if np.isfinite(hit):
                        s.metrics[f"r_precision_top{k}"] = float(hit)
    return batch


def summarize_samples(samples: Sequence[Sample], config: EvalConfig, has_evaluator: bool,
                      rp_batch: int | None) -> dict[str, Summary]:
    """metric key -> Summary over these samples (set metrics recomputed per resample)."""
    out: dict[str, Summary] = {}
    for spec in METRICS:
        if spec.evaluator and not has_evaluator:
            out[spec.key] = Summary(None, missing=NO_EVALUATOR)
            continue
        if spec.key.startswith("r_precision_top") and rp_batch is not None and int(spec.key[-1]) > rp_batch:
            out[spec.key] = Summary(None, missing=f"n/a (batches of {rp_batch} prompts)")
            continue
        if spec.per == "sample":
            out[spec.key] = summarize([s.metrics[spec.key] for s in samples if spec.key in s.metrics], config)
            continue
        embedded = [s for s in samples if s.pred_emb is not None]
        if spec.key == "diversity" and not any(s.task == "gen" for s in samples):
            out[spec.key] = Summary(None, missing="n/a (generation only)")
            continue
        if len(embedded) < 2:
            out[spec.key] = Summary(None, missing="n/a (needs at least 2 samples)")
            continue
        pred = np.stack([s.pred_emb for s in embedded])
        gt = np.stack([s.gt_emb for s in embedded])
        if spec.key == "m_fid":
            rows = np.concatenate([pred, gt], axis=1)  # resample pairs together
            d = pred.shape[1]
            out[spec.key] = summarize(rows, config, lambda r, d=d: fast_m_fid(r[:, :d], r[:, d:]))
        else:
            out[spec.key] = summarize(pred, config, lambda r: M.diversity(r) if len(r) >= 2 else float("nan"))
            out["diversity_gt"] = summarize(gt, config, lambda r: M.diversity(r) if len(r) >= 2 else float("nan"))
    return out
