"""The synthetic egocentric world: Nymeria-like clips made here, the embedded default
dataset (no egocentric dataset reaches these machines).

One clip = 8 s at 30 fps of SMPL motion composed of 1-3 skills (engine.synth.skills),
in a room with objects the motion interacts with (engine.scene), seen by a camera
rigidly mounted on the head like Project Aria glasses (rendered at 10 fps with a
capsule body, so the person's own hands and feet appear), with timed narrations drawn
from the paraphrase templates in assets/synth/narrations.json.

Determinism: clip `i` of a dataset made with seed `s` depends only on (s, i), so the
same clips come out whatever the number of workers.

Splits: the test split is held out: its narrations come from paraphrases never used
in training, and its rooms, object colours and distractor layouts are drawn from
families the train and val splits never see.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from engine import rotations as rot
from engine import skeleton as sk
from engine.data.clip import Clip, SceneObject, TextSegment

SYNTH_SOURCE = "synth"
NARRATIONS_FORMAT = "egoprimo-narrations-v1"


@dataclass(frozen=True)
class SynthConfig:
    """How clips are made. Angles in degrees, lengths in meters, times in seconds."""

    n_frames: int = 240  # 8 s at 30 fps
    fps: float = 30.0
    ego_fps: float = 10.0
    image_size: int = 128  # egocentric frames are image_size x image_size RGB
    max_skills: int = 3
    min_skill_s: float = 1.6
    stream_mix: tuple[float, float, float] = (0.7, 0.15, 0.15)  # full, text-only, ego-only
    split_fractions: tuple[float, float, float] = (0.9, 0.05, 0.05)  # train, val, test (held out)
    camera_height_m: tuple[float, float] = (1.1, 1.8)  # standing camera height, as if the wearer were that tall
    camera_pitch_deg: tuple[float, float] = (-45.0, 0.0)
    camera_fovy_deg: tuple[float, float] = (75.0, 100.0)
    n_distractors: tuple[int, int] = (1, 4)
    skills: tuple[str, ...] | None = None  # the skills clips draw from (names of engine.synth.skills.SKILLS); None: all

    def __post_init__(self):
        if abs(sum(self.stream_mix) - 1) > 1e-6 or abs(sum(self.split_fractions) - 1) > 1e-6:
            raise ValueError(f"stream_mix and split_fractions must each sum to 1, got {self.stream_mix}, {self.split_fractions}")
        if self.max_skills < 1 or self.min_skill_s * 1 > (self.n_frames - 1) / self.fps:
            raise ValueError(f"cannot fit skills of {self.min_skill_s} s into {(self.n_frames - 1) / self.fps:.2f} s")
        if self.skills is not None:
            from engine.synth.skills import SKILLS

            unknown = sorted(set(self.skills) - set(SKILLS))
            if unknown or not self.skills:
                raise ValueError(f"unknown skills {unknown or '(none given)'}; the skills are {', '.join(sorted(SKILLS))}")


# Named colours: train/val and the held-out test split use disjoint palettes.
PALETTES: dict[str, dict[str, tuple[float, float, float]]] = {
    "train": {
        "red": (0.85, 0.12, 0.1), "blue": (0.1, 0.25, 0.85), "green": (0.1, 0.65, 0.2),
        "yellow": (0.95, 0.85, 0.1), "white": (0.92, 0.92, 0.92), "black": (0.08, 0.08, 0.08),
    },
    "heldout": {
        "orange": (1.0, 0.5, 0.05), "purple": (0.5, 0.15, 0.7), "pink": (0.95, 0.45, 0.7),
        "cyan": (0.1, 0.8, 0.85), "brown": (0.45, 0.28, 0.12), "grey": (0.5, 0.5, 0.5),
    },
}
DISTRACTOR_KINDS = ("ball", "box", "table", "chair", "shelf")


def family(split: str) -> str:
    """Which distribution a split draws from: 'heldout' for test, else 'train'."""
    return "heldout" if split == "test" else "train"


def clip_split(seed: int, index: int, fractions=(0.9, 0.05, 0.05)) -> str:
    """Deterministic split of clip `index` of a dataset made with `seed`."""
    u = int(hashlib.sha1(f"{seed}:{index}".encode()).hexdigest()[:12], 16) / 16**12
    if u < fractions[0]:
        return "train"
    return "val" if u < fractions[0] + fractions[1] else "test"


def clip_rng(seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng([seed, index, 0x5EED])


# ----------------------------------------------------------------------------- narration


@lru_cache(maxsize=1)
def narration_templates() -> dict[str, dict[str, list[str]]]:
    """The paraphrase templates shipped in assets/synth/narrations.json."""
    from assets import asset_path

    path = asset_path("synth", "narrations.json")
    data = json.loads(path.read_text())
    if data.get("format") != NARRATIONS_FORMAT:
        raise ValueError(f"{path}: field 'format': expected '{NARRATIONS_FORMAT}', got {data.get('format')!r}")
    return data["skills"]


def narrate(rng: np.random.Generator, skill: str, params: dict, target_name: str | None, split: str) -> str:
    """One narration of a skill with its parameters, from the split's paraphrases."""
    templates = narration_templates()
    if skill not in templates:
        raise KeyError(f"no narration templates for skill {skill!r} in assets/synth/narrations.json")
    choices = templates[skill][family(split)]
    side = str(params.get("side", "right"))
    words = {
        "side": side if side in ("left", "right") else "right",
        "hand": "both hands" if side == "both" else f"{side} hand",
        "foot": f"{side} foot" if side in ("left", "right") else "right foot",
        "object": target_name or "object",
    }
    text = choices[int(rng.integers(len(choices)))].format(**words)
    return text.replace("the both hands", "both hands").replace("your both hands", "both hands")


# ----------------------------------------------------------------------------- the camera


@dataclass(frozen=True)
class CameraMount:
    """How the egocentric camera sits on the head (SMPL head frame: +z forward, +y up,
    +x left), its pitch (negative: looking down) and vertical field of view."""

    offset_head_m: tuple[float, float, float] = (0.0, 0.06, 0.1)
    pitch_deg: float = -20.0
    fovy_deg: float = 90.0


def R_head_cam(pitch_deg: float) -> np.ndarray:
    """Rotation of the OpenCV camera frame (x right, y down, z forward) in the SMPL head
    frame, pitched by `pitch_deg` (negative looks down)."""
    flip = np.array([[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]])  # x right = -x_head, y down = -y_head
    # a rotation about the head's x (left) axis by pitch: negative tips the optical axis (+z) down
    return flip @ rot.axis_angle_to_matrix(np.array([np.radians(pitch_deg), 0.0, 0.0]))


def head_camera_poses(pose_aa: np.ndarray, trans: np.ndarray, mount: CameraMount) -> np.ndarray:
    """(T, 7) camera position + quat wxyz (world, OpenCV axes) rigidly on the SMPL head."""
    local = rot.axis_angle_to_matrix(pose_aa.astype(np.float64))
    joints, global_rot = sk.forward_kinematics(local, trans.astype(np.float64))
    head = sk.JOINT_INDEX["head"]
    R_world_head = global_rot[:, head]
    position = joints[:, head] + R_world_head @ np.asarray(mount.offset_head_m)
    R_world_cam = R_world_head @ R_head_cam(mount.pitch_deg)
    return np.concatenate([position, rot.matrix_to_quat_wxyz(R_world_cam)], axis=-1).astype(np.float32)


def standing_camera_height_m(mount: CameraMount) -> float:
    pose, trans = sk.rest_pose_upright(1)
    return float(head_camera_poses(pose, trans, mount)[0, 2])


def sample_mount(rng: np.random.Generator, config: SynthConfig) -> tuple[CameraMount, float]:
    """A random mounting and the world scale that makes the standing camera height fall
    in config.camera_height_m: the motion stays in the neutral body's units and the room
    around it is scaled by `world_scale` (a short wearer sees furniture as larger)."""
    mount = CameraMount(
        offset_head_m=(float(rng.uniform(-0.01, 0.01)), float(rng.uniform(0.02, 0.09)), float(rng.uniform(0.07, 0.12))),
        pitch_deg=float(rng.uniform(*config.camera_pitch_deg)),
        fovy_deg=float(rng.uniform(*config.camera_fovy_deg)),
    )
    target_height = float(rng.uniform(*config.camera_height_m))
    return mount, standing_camera_height_m(mount) / target_height


# ----------------------------------------------------------------------------- objects


def name_and_colour(rng: np.random.Generator, kind: str, split: str) -> tuple[str, tuple[float, float, float, float]]:
    palette = PALETTES[family(split)]
    name = list(palette)[int(rng.integers(len(palette)))]
    return f"{name} {kind}", (*palette[name], 1.0)


def distractor_size(kind: str, rng: np.random.Generator) -> tuple[float, float, float]:
    """Full extent (m) of a distractor object of `kind` (a normal-size world)."""
    if kind == "ball":
        d = rng.uniform(0.18, 0.26)
        return (d, d, d)
    if kind == "box":
        return tuple(rng.uniform([0.25, 0.25, 0.2], [0.5, 0.5, 0.45]))
    if kind == "table":
        return tuple(rng.uniform([0.7, 0.6, 0.7], [1.4, 0.9, 0.78]))
    if kind == "chair":
        return tuple(rng.uniform([0.42, 0.42, 0.8], [0.5, 0.5, 0.95]))
    if kind == "shelf":
        return tuple(rng.uniform([0.6, 0.3, 1.2], [1.2, 0.4, 2.0]))
    raise ValueError(f"unknown distractor kind {kind!r}")


def sample_room(rng: np.random.Generator, split: str, keep_inside_xy: np.ndarray, world_scale: float):
    """A room around everything in `keep_inside_xy` (with 1.5 m to spare), scaled by
    `world_scale`. Held-out rooms have gradient floors, which train/val rooms never have."""
    from engine.scene import Surface, random_room

    lo, hi = keep_inside_xy.min(axis=0), keep_inside_xy.max(axis=0)
    room = random_room(rng, center_xy=tuple((lo + hi) / 2), min_size_m=tuple(np.maximum(hi - lo + 3.0, 5.0 * world_scale)))
    floor = room.floor
    if family(split) == "heldout":
        floor = Surface("gradient", floor.rgb1, floor.rgb2, tile_m=floor.tile_m * 3, noise=floor.noise)
    elif floor.builtin == "gradient":
        floor = Surface("checker", floor.rgb1, floor.rgb2, tile_m=floor.tile_m, noise=floor.noise)
    return dataclasses.replace(
        room, floor=dataclasses.replace(floor, tile_m=floor.tile_m * world_scale),
        wall_height_m=room.wall_height_m * world_scale,
    )


def sample_distractors(rng, split: str, keep_clear_xy: np.ndarray, config: SynthConfig,
                       world_scale: float) -> list[SceneObject]:
    """Objects no skill needs, placed where the person does not go.

    Layout families: train/val put them along a ring 2-3.5 m from the clip's centre;
    the held-out family scatters them in a band 1.5-2.2 m away, in clusters."""
    center = keep_clear_xy.mean(axis=0)
    objects = []
    n = int(rng.integers(config.n_distractors[0], config.n_distractors[1] + 1))
    for _ in range(200):
        if len(objects) == n:
            break
        kind = DISTRACTOR_KINDS[int(rng.integers(len(DISTRACTOR_KINDS)))]
        if family(split) == "train":
            radius, angle = rng.uniform(2.0, 3.5), rng.uniform(-np.pi, np.pi)
        else:
            base = objects[-1].pos if objects and rng.random() < 0.6 else None
            radius, angle = rng.uniform(1.5, 2.2), rng.uniform(-np.pi, np.pi)
            if base is not None:
                angle = np.arctan2(base[1] - center[1], base[0] - center[0]) + rng.uniform(-0.4, 0.4)
        xy = center + radius * world_scale * np.array([np.cos(angle), np.sin(angle)])
        size = np.asarray(distractor_size(kind, rng)) * world_scale
        if np.min(np.linalg.norm(keep_clear_xy - xy, axis=-1)) < 0.6 + size[:2].max() / 2:
            continue
        if any(np.linalg.norm(np.asarray(o.pos[:2]) - xy) < (max(o.size[:2]) + size[:2].max()) / 2 + 0.1 for o in objects):
            continue
        yaw = rng.uniform(-np.pi, np.pi)
        quat = tuple(float(v) for v in rot.axis_angle_to_quat_wxyz(np.array([0.0, 0.0, yaw])))
        _, rgba = name_and_colour(rng, kind, split)
        objects.append(SceneObject(kind, (float(xy[0]), float(xy[1]), float(size[2] / 2)), quat, tuple(float(v) for v in size), rgba))
    return objects


# ----------------------------------------------------------------------------- a clip


@dataclass(frozen=True)
class SynthClip:
    clip: Clip
    split: str
    skills: tuple[str, ...]
    interactions: tuple  # engine.synth.skills.Interaction, clip time


def choose_streams(rng: np.random.Generator, config: SynthConfig) -> str:
    return ("full", "text", "ego")[int(rng.choice(3, p=config.stream_mix))]


def split_duration(rng: np.random.Generator, total_s: float, k: int, min_s: float) -> list[float]:
    """k durations >= min_s summing to total_s (random shares of what is left)."""
    k = max(1, min(k, int(total_s // min_s)))
    extra = rng.dirichlet(np.ones(k)) * (total_s - k * min_s)
    return [min_s + float(e) for e in extra]


MAX_PLAN_ATTEMPTS = 12


def _compose_plan(rng, config: SynthConfig, split: str, skills: tuple[str, ...] | None):
    """Draw the skills, their parameters and targets, and compose the motion.
    Returns (ComposedMotion, targets, plan [(skill, params, target name, target index)], joints (T, 24, 3))."""
    from engine.synth.compose import MotionComposer
    from engine.synth.skills import SKILLS, BodyState

    start = BodyState.standing(position_xy=tuple(rng.uniform(-1.0, 1.0, 2)), heading_rad=float(rng.uniform(-np.pi, np.pi)))
    composer = MotionComposer(fps=config.fps, start=start)
    total_s = (config.n_frames - 1) / config.fps
    names = sorted(config.skills or SKILLS)
    targets: list[SceneObject] = []
    plan = []
    n_skills = int(rng.integers(1, config.max_skills + 1)) if skills is None else len(skills)
    for k, duration in enumerate(split_duration(rng, total_s, n_skills, config.min_skill_s)):
        drawn = names[int(rng.integers(len(names)))]
        skill = SKILLS[drawn if skills is None else skills[k]]
        params = skill.sample_params(rng, duration)
        target = skill.place_target(rng, composer.state, params)
        name, index = None, None
        if target is not None:
            name, rgba = name_and_colour(rng, target.kind, split)
            targets.append(dataclasses.replace(target, rgba=rgba))
            index = len(targets) - 1
        composer.append(skill, params, targets[index] if index is not None else None, index)
        plan.append((skill.name, params, name, index))
    motion = composer.finish(config.n_frames)
    joints = sk.joints_from_pose(motion.pose_aa.astype(np.float64), motion.trans.astype(np.float64))
    return motion, targets, plan, joints


def _footprint(obj: SceneObject) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centre xy, half extents xy, R (2, 2) world <- object) of an object's floor footprint."""
    q = np.asarray(obj.quat_wxyz, float)
    yaw = np.arctan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2))
    c, s_ = np.cos(yaw), np.sin(yaw)
    return np.asarray(obj.pos[:2], float), np.asarray(obj.size[:2], float) / 2, np.array([[c, -s_], [s_, c]])


def inside_footprint(points_xy: np.ndarray, obj: SceneObject, margin_m: float = 0.0) -> np.ndarray:
    """(..., 2) points -> (...) bool: inside the object's footprint grown by margin_m."""
    centre, half, R = _footprint(obj)
    local = (points_xy - centre) @ R  # R^T (p - c)
    return np.all(np.abs(local) <= half + margin_m, axis=-1)


def plan_is_clear(joints: np.ndarray, targets: list[SceneObject], plan) -> bool:
    """No two targets overlap, and the person never stands in furniture: the pelvis and
    ankles stay out of every table, box, shelf and chair footprint (the pelvis may be
    over the chair it sits on; balls are kicked, not avoided)."""
    for i, a in enumerate(targets):
        for b in targets[i + 1:]:
            gap = np.linalg.norm(np.asarray(a.pos[:2]) - np.asarray(b.pos[:2]))
            if gap < (np.linalg.norm(a.size[:2]) + np.linalg.norm(b.size[:2])) / 2 * 0.8:
                return False
    sat_on = {index for name, _, _, index in plan if name == "sit_chair"}
    pelvis = joints[:, sk.JOINT_INDEX["pelvis"], :2]
    ankles = joints[:, [sk.JOINT_INDEX["left_ankle"], sk.JOINT_INDEX["right_ankle"]], :2]
    for index, obj in enumerate(targets):
        if obj.kind == "ball":
            continue
        if inside_footprint(ankles, obj, 0.02).any():
            return False
        if index not in sat_on and inside_footprint(pelvis, obj, 0.05).any():
            return False
    return True


def synthesize_clip(seed: int, index: int, config: SynthConfig = SynthConfig(),
                    skills: tuple[str, ...] | None = None, streams: str | None = None) -> SynthClip:
    """Clip `index` of the synthetic dataset made with `seed` (deterministic).

    `skills` forces the clip's skill sequence (1 to config.max_skills names of SKILLS)
    and `streams` its streams ("full", "text" or "ego"); by default both are drawn."""
    from engine.synth.skills import SKILLS

    rng = clip_rng(seed, index)
    split = clip_split(seed, index, config.split_fractions)
    drawn_streams = choose_streams(rng, config)
    streams = streams or drawn_streams
    if streams not in ("full", "text", "ego"):
        raise ValueError(f"streams must be 'full', 'text' or 'ego', got {streams!r}")
    if skills is not None:
        unknown = [name for name in skills if name not in SKILLS]
        if unknown or not 1 <= len(skills) <= config.max_skills:
            raise ValueError(f"skills must be 1 to {config.max_skills} of {sorted(SKILLS)}, got {list(skills)}")
    total_s = (config.n_frames - 1) / config.fps
    for _ in range(MAX_PLAN_ATTEMPTS):  # the rng moves on, so retries stay deterministic
        motion, targets, plan, joints = _compose_plan(rng, config, split, skills)
        if plan_is_clear(joints, targets, plan):
            break

    keep_clear = np.concatenate([joints[::10, :, :2].reshape(-1, 2)] + [np.asarray(t.pos)[None, :2] for t in targets])
    mount, world_scale = sample_mount(rng, config)
    distractors = sample_distractors(rng, split, keep_clear, config, world_scale)

    texts, labels = [], []
    j = 0  # the composer may add calm "stand" fillers between the planned skills
    for name, start_s, end_s, params in motion.segments:
        target_name = None
        if j < len(plan) and plan[j][0] == name:
            target_name = plan[j][2]  # (skill, params, target name, target index)
            j += 1
        span = (float(start_s), float(min(end_s, total_s)))
        texts.append(TextSegment(*span, narrate(rng, name, params, target_name, split)))
        labels.append(TextSegment(*span, name))

    head_pose = head_camera_poses(motion.pose_aa, motion.trans, mount)
    scene_objects = targets + distractors
    ego_times = ego_frames = camera = None
    all_xy = np.concatenate([keep_clear] + [np.asarray(o.pos)[None, :2] for o in distractors])
    room = sample_room(rng, split, all_xy, world_scale)
    if streams in ("full", "ego"):
        from engine.scene import Scene

        scene = Scene(objects=tuple(scene_objects), room=room)
        ego_times = np.arange(0.0, total_s + 1e-9, 1.0 / config.ego_fps)
        ego_frames = _render_ego(scene, motion, head_pose, ego_times, mount, config, rng)
        camera = {
            "fovy_deg": mount.fovy_deg, "width": config.image_size, "height": config.image_size,
            "pitch_deg": mount.pitch_deg, "offset_head_m": list(mount.offset_head_m),
            "standing_height_m": standing_camera_height_m(mount) / world_scale, "world_scale": world_scale,
            "model": "pinhole, OpenCV axes",
        }
    clip = Clip(
        fps=config.fps,
        pose_aa=motion.pose_aa,
        trans=motion.trans,
        head_pose=head_pose if streams in ("full", "ego") else None,
        ego_times_s=ego_times,
        ego_frames=ego_frames,
        camera=camera,
        texts=texts if streams in ("full", "text") else [],
        labels=labels,
        scene=scene_objects,
        room=room.to_dict(),
        source=SYNTH_SOURCE,
    )
    return SynthClip(clip, split, tuple(p[0] for p in plan), tuple(motion.interactions))


def _render_ego(scene, motion, head_pose, ego_times, mount, config, rng) -> np.ndarray:
    from engine.synth.render import EgoRenderer, random_body_look

    renderer = EgoRenderer(scene, width=config.image_size, height=config.image_size, look=random_body_look(rng))
    try:
        idx = np.round(ego_times * config.fps).astype(int)
        return renderer.render_ego(motion.pose_aa, motion.trans, head_pose[idx], idx, mount.fovy_deg)
    finally:
        renderer.close()


# ----------------------------------------------------------------------------- a dataset

SYNTH_INFO = "synth.json"


def _make_and_write(args) -> tuple[int, str, str]:
    seed, index, out_dir, config = args
    from pathlib import Path

    from engine.data.clip import write_clip

    made = synthesize_clip(seed, index, config)
    path = write_clip(made.clip, Path(out_dir) / f"clip_{index:06d}.npz")
    return index, str(path), made.split


def synthesize_dataset(out_dir, n_clips: int, seed: int = 0, workers: int = 1, config: SynthConfig = SynthConfig(),
                       progress: bool = True, overwrite: bool = False):
    """Make clips 0..n_clips-1 of the dataset `seed` in `out_dir` (in parallel with
    `workers` processes), then write its manifest with the splits. Clips already there
    from the same seed and config are kept (an interrupted run resumes). Returns the
    manifest path."""
    import os
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context
    from pathlib import Path

    from tqdm import tqdm

    from engine.data.dataset import build_manifest, write_manifest

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    info = {"format": "egoprimo-synth-v1", "seed": seed, "config": dataclasses.asdict(config)}
    info_path = out / SYNTH_INFO
    if info_path.is_file() and not overwrite:
        old = json.loads(info_path.read_text())
        defaults = json.loads(json.dumps(dataclasses.asdict(SynthConfig())))  # fields newer than the dataset
        if old.get("seed") != seed or {**defaults, **old.get("config", {})} != json.loads(json.dumps(info["config"])):
            raise ValueError(f"{out} holds a synthetic dataset made with seed {old.get('seed')} and another config; "
                             "choose another --out, or pass --overwrite to replace it")
    info_path.write_text(json.dumps(info, indent=1))
    todo = [i for i in range(n_clips) if overwrite or not (out / f"clip_{i:06d}.npz").is_file()]
    jobs = [(seed, i, str(out), config) for i in todo]
    bar = tqdm(total=n_clips, initial=n_clips - len(todo), desc=f"synth {out}", unit="clip", disable=not progress)
    if workers <= 1:
        for job in jobs:
            _make_and_write(job)
            bar.update()
    else:
        os.environ.setdefault("MUJOCO_GL", "egl")
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
            for _ in pool.map(_make_and_write, jobs, chunksize=4):
                bar.update()
    bar.close()
    indices = [int(p.stem.split("_")[1]) for p in out.glob("clip_[0-9]*.npz")]
    splits = {f"clip_{i:06d}.npz": clip_split(seed, i, config.split_fractions) for i in indices}
    scan = build_manifest(out, splits=splits, progress=False)
    return write_manifest(scan.manifest), scan.errors
