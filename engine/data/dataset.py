"""A dataset: a folder of clips listed in `manifest.json` with their splits, and the
fixed-length windows (T_max = 240 frames at 30 fps, padded, with a padding mask)
the model trains on."""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from engine.data.clip import Clip, TextSegment, read_clip
from engine.errors import ClipFormatError, ManifestError
from engine.versioned import read_versioned_json

MANIFEST_FORMAT = "egoprimo-manifest-v1"
MANIFEST_NAME = "manifest.json"
SPLITS = ("train", "val", "test")
DEFAULT_SPLIT_FRACTIONS = (0.9, 0.05, 0.05)
T_MAX = 240  # frames per window: 8 s at 30 fps


@dataclass(frozen=True)
class ManifestEntry:
    """One clip of a dataset: its path relative to the dataset folder and what it has."""

    path: str
    split: str
    n_frames: int
    fps: float
    streams: dict[str, bool]
    source: str

    @property
    def duration_s(self) -> float:
        return (self.n_frames - 1) / self.fps


@dataclass(frozen=True)
class Manifest:
    root: Path
    entries: tuple[ManifestEntry, ...]

    def split(self, name: str) -> list[ManifestEntry]:
        if name not in SPLITS:
            raise ValueError(f"unknown split {name!r}; expected one of {SPLITS}")
        return [e for e in self.entries if e.split == name]

    def clip_path(self, entry: ManifestEntry) -> Path:
        return self.root / entry.path


def assign_split(relative_path: str, fractions=DEFAULT_SPLIT_FRACTIONS) -> str:
    """Deterministic split from a hash of the clip's path: stable as a dataset grows."""
    if len(fractions) != 3 or abs(sum(fractions) - 1) > 1e-6 or min(fractions) < 0:
        raise ValueError(f"split fractions must be three non-negative numbers summing to 1, got {fractions}")
    u = int(hashlib.sha1(relative_path.encode()).hexdigest()[:12], 16) / 16**12
    if u < fractions[0]:
        return "train"
    return "val" if u < fractions[0] + fractions[1] else "test"


@dataclass
class ScanResult:
    manifest: Manifest
    errors: list[str] = field(default_factory=list)  # one line per refused clip


def build_manifest(root: str | Path, fractions=DEFAULT_SPLIT_FRACTIONS, splits: dict[str, str] | None = None,
                   progress: bool = True) -> ScanResult:
    """Scan every .npz under `root`, validate it, and list it with its split.

    `splits` may fix the split of given relative paths (e.g. from an importer);
    others are assigned by hash. Refused clips are reported in `errors`, not listed.
    """
    root = Path(root)
    if not root.is_dir():
        raise ManifestError(root, "<folder>", "no such dataset folder")
    paths = sorted(p for p in root.rglob("*.npz") if not p.name.startswith("."))
    entries, errors = [], []
    for p in tqdm(paths, desc=f"scanning {root}", unit="clip", disable=not progress):
        rel = p.relative_to(root).as_posix()
        try:
            clip = read_clip(p, load_frames=False)
        except ClipFormatError as exc:
            errors.append(str(exc))
            continue
        split = (splits or {}).get(rel) or assign_split(rel, fractions)
        entries.append(ManifestEntry(rel, split, clip.n_frames, clip.fps, clip.streams(), clip.source))
    return ScanResult(Manifest(root, tuple(entries)), errors)


def write_manifest(manifest: Manifest) -> Path:
    path = manifest.root / MANIFEST_NAME
    payload = {"format": MANIFEST_FORMAT, "clips": [asdict(e) for e in manifest.entries]}
    tmp = path.with_name(f".{MANIFEST_NAME}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(payload, indent=1))
    os.replace(tmp, path)
    return path


def read_manifest(root: str | Path) -> Manifest:
    """Read `root/manifest.json` (or a manifest file given directly)."""
    path = Path(root)
    if path.is_dir():
        path = path / MANIFEST_NAME
    payload = read_versioned_json(path, "manifest", MANIFEST_FORMAT, ManifestError,
                                  "no manifest; run `egoprimo data check DIR --write-manifest` to make one")
    clips = payload.get("clips")
    if not isinstance(clips, list):
        raise ManifestError(path, "clips", "missing or not a list")
    entries = []
    for i, item in enumerate(clips):
        try:
            entry = ManifestEntry(str(item["path"]), str(item["split"]), int(item["n_frames"]), float(item["fps"]),
                                  dict(item["streams"]), str(item["source"]))
        except (KeyError, TypeError, ValueError):
            raise ManifestError(path, "clips", f"item {i} must have path, split, n_frames, fps, streams, source; got {item!r}") from None
        if entry.split not in SPLITS:
            raise ManifestError(path, "clips", f"item {i} ({entry.path}) has split {entry.split!r}, expected one of {SPLITS}")
        entries.append(entry)
    return Manifest(path.parent, tuple(entries))


# ----------------------------------------------------------------------------- windows


def slice_clip(clip: Clip, start: int, stop: int) -> Clip:
    """Frames [start, stop) of a clip; texts and egocentric frames that overlap the
    span are kept, their times shifted to the new start (texts clipped to it)."""
    if not 0 <= start < stop <= clip.n_frames:
        raise ValueError(f"slice [{start}, {stop}) is outside the clip's {clip.n_frames} frames")
    t0, t1 = start / clip.fps, (stop - 1) / clip.fps
    def cut(segments):
        return [TextSegment(max(s.start_s, t0) - t0, min(s.end_s, t1) - t0, s.text)
                for s in segments if s.end_s >= t0 and s.start_s <= t1]

    out = clip.replace(
        pose_aa=clip.pose_aa[start:stop],
        trans=clip.trans[start:stop],
        head_pose=None if clip.head_pose is None else clip.head_pose[start:stop],
        texts=cut(clip.texts),
        labels=cut(clip.labels),
    )
    if clip.ego_times_s is not None:
        keep = (clip.ego_times_s >= t0 - 1e-6) & (clip.ego_times_s <= t1 + 1e-6)
        has = bool(keep.any())
        out = out.replace(
            ego_times_s=clip.ego_times_s[keep] - t0 if has else None,
            ego_frames=clip.ego_frames[keep] if has and clip.ego_frames is not None else None,
            ego_features=clip.ego_features[keep] if has and clip.ego_features is not None else None,
        )
    return out


MIN_SEGMENT_S = 1.0  # narrated moments shorter than this are not cropped (they still caption their window)
SPAN_TOLERANCE_S = 0.05  # narrations whose spans agree this closely are paraphrases of one moment


@dataclass(frozen=True)
class Window:
    """Up to T_max frames of a clip and the padding mask that goes with them."""

    clip: Clip  # the window's frames (n_valid <= t_max), times relative to its start
    start_frame: int  # where the window starts in the source clip
    t_max: int

    @property
    def n_valid(self) -> int:
        return self.clip.n_frames

    @property
    def padding_mask(self) -> np.ndarray:
        """(t_max,) bool: True on real frames, False on padding (p_t of the loss)."""
        mask = np.zeros(self.t_max, bool)
        mask[: self.n_valid] = True
        return mask


def window_starts(n_frames: int, t_max: int = T_MAX, stride: int | None = None) -> list[int]:
    """Start frames of the windows covering a clip: every `stride` frames (default
    t_max // 2), the last one aligned to the clip's end; one window for short clips."""
    stride = stride or t_max // 2
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    if n_frames <= t_max:
        return [0]
    starts = list(range(0, n_frames - t_max + 1, stride))
    if starts[-1] != n_frames - t_max:
        starts.append(n_frames - t_max)
    return starts


def windows(clip: Clip, t_max: int = T_MAX, stride: int | None = None) -> list[Window]:
    """Cut a clip into windows of at most t_max frames (see window_starts)."""
    return [
        Window(slice_clip(clip, s, min(s + t_max, clip.n_frames)), s, t_max)
        for s in window_starts(clip.n_frames, t_max, stride)
    ]


def narrated_moments(texts: list[TextSegment]) -> list[tuple[float, float, tuple[str, ...]]]:
    """Narrations grouped into moments, in time order: (start_s, end_s, paraphrases).
    Narrations whose spans agree within SPAN_TOLERANCE_S describe the same moment."""
    moments: list[tuple[float, float, list[str]]] = []
    for seg in sorted(texts, key=lambda s: (s.start_s, s.end_s)):
        for start, end, sentences in moments:
            if abs(start - seg.start_s) <= SPAN_TOLERANCE_S and abs(end - seg.end_s) <= SPAN_TOLERANCE_S:
                if seg.text not in sentences:
                    sentences.append(seg.text)
                break
        else:
            moments.append((seg.start_s, seg.end_s, [seg.text]))
    return [(start, end, tuple(sentences)) for start, end, sentences in moments]


def moment_crops(clip: Clip) -> list[tuple[int, int, tuple[str, ...]]]:
    """The narrated moments of a window worth a crop of their own: [(start, stop) frames,
    paraphrases] for each moment of at least MIN_SEGMENT_S that is shorter than the window."""
    crops = []
    for start_s, end_s, paraphrases in narrated_moments(clip.texts):
        a, b = max(round(start_s * clip.fps), 0), min(round(end_s * clip.fps) + 1, clip.n_frames)
        if MIN_SEGMENT_S * clip.fps <= b - a < clip.n_frames:
            crops.append((a, b, paraphrases))
    return crops


def window_captions(texts: list[TextSegment]) -> tuple[str, ...]:
    """Captions of a whole window: one moment's paraphrases as they are; several moments
    told in time order, "A, then B, then C" (one caption per paraphrase of the
    most-paraphrased moment, the others' paraphrases taken in turn)."""
    moments = narrated_moments(texts)
    if len(moments) <= 1:
        return moments[0][2] if moments else ()
    n = max(len(m[2]) for m in moments)
    captions = []
    for k in range(n):
        told = [m[2][k % len(m[2])] for m in moments]
        told = [t for i, t in enumerate(told) if i == 0 or t != told[i - 1]]  # "stand still, then stand still"
        captions.append(", then ".join(told))
    return tuple(dict.fromkeys(captions))


def pad_frames(x: np.ndarray, t_max: int, value: float = 0.0) -> np.ndarray:
    """(T, ...) -> (t_max, ...) padded at the end with `value` (T <= t_max)."""
    if x.shape[0] > t_max:
        raise ValueError(f"cannot pad {x.shape[0]} frames to {t_max}")
    pad = np.full((t_max - x.shape[0],) + x.shape[1:], value, dtype=x.dtype)
    return np.concatenate([x, pad], axis=0)


@dataclass(frozen=True)
class DatasetReport:
    """What `egoprimo data check` prints."""

    root: Path
    n_clips: int
    hours: float
    per_split: dict[str, int]
    per_stream: dict[str, int]
    per_source: dict[str, int]
    errors: list[str]

    def lines(self) -> list[str]:
        out = [f"{self.root}: {self.n_clips} clips, {self.hours:.2f} h of motion"]
        out.append("  splits:  " + ", ".join(f"{k} {v}" for k, v in self.per_split.items()))
        out.append("  streams: " + ", ".join(f"{k} {v}" for k, v in self.per_stream.items()))
        out.append("  sources: " + ", ".join(f"{k} {v}" for k, v in sorted(self.per_source.items())))
        out.append(f"  refused: {len(self.errors)}")
        out += [f"    {e}" for e in self.errors]
        return out


def check_dataset(root: str | Path, splits: dict[str, str] | None = None,
                  progress: bool = True) -> tuple[DatasetReport, Manifest]:
    """Validate every clip under `root` and summarise it. Splits: those given in
    `splits` (relative path -> split), else the existing manifest's, else by hash."""
    root = Path(root)
    existing = {}
    if (root / MANIFEST_NAME).is_file():
        existing = {e.path: e.split for e in read_manifest(root).entries}
    existing.update(splits or {})
    scan = build_manifest(root, splits=existing, progress=progress)
    entries = scan.manifest.entries
    report = DatasetReport(
        root=root,
        n_clips=len(entries),
        hours=sum(e.duration_s for e in entries) / 3600,
        per_split={s: sum(e.split == s for e in entries) for s in SPLITS},
        per_stream={k: sum(e.streams.get(k, False) for e in entries) for k in ("head", "ego", "text")},
        per_source={src: sum(e.source == src for e in entries) for src in {e.source for e in entries}},
        errors=scan.errors,
    )
    return report, scan.manifest


def window_features(window: Window):
    """egoprimo-motion-v1 features of a window, canonicalised by its first frame's head
    pose (or SMPL head joint): a MotionFeatures with (n_valid, 205) features."""
    from engine.motion import motion_to_features

    clip = window.clip
    return motion_to_features(clip.pose_aa, clip.trans, clip.fps, clip.head_pose)


def feature_statistics(manifest: Manifest, split: str = "train", t_max: int = T_MAX, progress: bool = True):
    """Normalisation statistics (engine.motion.Normalizer) of the windows of a split,
    computed as the model sees them: every window in its own canonical frame."""
    from engine.motion import Normalizer

    entries = manifest.split(split)
    if not entries:
        raise ManifestError(manifest.root / MANIFEST_NAME, "clips", f"the {split!r} split is empty: no statistics to compute")

    def features():
        for entry in tqdm(entries, desc=f"statistics of {split}", unit="clip", disable=not progress):
            clip = read_clip(manifest.clip_path(entry), load_frames=False)
            for w in windows(clip, t_max):
                yield window_features(w).features

    return Normalizer.from_features(features())


# ----------------------------------------------------------------------------- subsets


@dataclass(frozen=True)
class SubsetResult:
    manifest_path: Path
    n_clips: int  # clips kept
    n_scanned: int  # clips looked at


def subset_dataset(source: str | Path, out: str | Path, text_pattern: str, progress: bool = True) -> SubsetResult:
    """A new dataset of the clips of `source` with a narration matching `text_pattern` (a
    regular expression, case-insensitive), each in its source split.

    The clips are hard-linked into `out` (copied across file systems) under their own
    relative paths, so features cached by content are found again. Mixed into training
    with a weight (`--data SRC:0.7 --data OUT:0.3`), it oversamples what the pattern names,
    e.g. narrations with "left" or "right"."""
    import re
    import shutil

    try:
        pattern = re.compile(text_pattern, re.IGNORECASE)
    except re.error as err:
        raise ManifestError(None, "--text", f"{text_pattern!r} is not a regular expression: {err}") from None
    manifest = read_manifest(source)
    out = Path(out)
    if out.resolve() == manifest.root.resolve():
        raise ManifestError(out, "<folder>", "the subset must go to another folder than its source")
    out.mkdir(parents=True, exist_ok=True)
    kept = []
    narrated = [e for e in manifest.entries if e.streams.get("text")]
    for entry in tqdm(narrated, desc=f"subset of {manifest.root}", unit="clip", disable=not progress):
        clip = read_clip(manifest.clip_path(entry), load_frames=False)
        if not any(pattern.search(s.text) for s in clip.texts):
            continue
        target = out / entry.path
        target.parent.mkdir(parents=True, exist_ok=True)
        if not target.exists():
            try:
                os.link(manifest.clip_path(entry), target)
            except OSError:
                shutil.copy2(manifest.clip_path(entry), target)
        kept.append(entry)
    if not kept:
        raise ManifestError(manifest.root / MANIFEST_NAME, "clips",
                            f"no clip has a narration matching {text_pattern!r}; nothing written")
    path = write_manifest(Manifest(out, tuple(kept)))
    return SubsetResult(path, len(kept), len(manifest.entries))
