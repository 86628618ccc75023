"""Training batches: dataset windows -> (x1, Conditions, predict mask) for eq. 1.

`TrainingData.load` reads the train split of every dataset of a mixture once:
each clip is cut into windows (T_max = 240), and per window it keeps the
egoprimo-motion-v1 features, the head cue (from the canonical head pose, when the
clip has one), the pooled egocentric features per ego frame (the clip's
`ego_features`, else EfficientNet-Lite0 of its `ego_frames` through the on-disk
FeatureCache) and the indices of its narrations in one table of encoded texts
(all-MiniLM-L6-v2, cached too).

What a sample's text describes must be what its frames show. A window usually
holds several narrated moments ("walk forward" for 3 s, then "wave" for 2 s), so a
window is captioned by its narrations told in time order ("walk forward, then wave
with your right hand", `window_captions`), and it also carries one crop per
narrated moment (`segments`): exactly that moment's frames with that moment's
narration. Narrations that share one span are paraphrases (HumanML3D's several
captions of a clip) and stay alternatives.

A person turns right as often as left, but the words "left" and "right" change a
sentence's embedding little (MiniLM: "turn left" and "turn right" are 0.89 alike), so
windows whose captions say left or right also come mirrored (engine.skeleton.mirror_pose,
the words swapped, ego frames and head pose hidden: they are not mirrored), twice the
evidence that the word decides the side.

`TrainingData.sample_batch` then draws, per sample: a dataset by its mixture
weight, a window uniformly in it, with probability SEGMENT_SHARE one of its
narrated crops instead of the whole window, a task (0.4 / 0.3 / 0.3,
engine.tasks), one of the sample's captions, and condition dropout (text and ego
each hidden with p = 0.1) for classifier-free guidance. A global batch is drawn from one rng and
split by rank, so every DDP rank sees its share of the same batch a single
process would. With `ego_windows_only` (the UniEgoMotion baseline) only windows
with ego frames are drawn: datasets without any leave the mixture, the others
keep their weights, and a window is drawn uniformly among a dataset's ego windows.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor
from tqdm import tqdm

from engine.data.clip import Clip, TextSegment, read_clip
from engine.data.dataset import (
    T_MAX,
    Window,
    moment_crops,
    read_manifest,
    slice_clip,
    window_captions,
    window_features,
    windows,
)
from engine.errors import EgoPriMoError, ManifestError
from engine.model import IMAGE_DIM, TEXT_DIM, Conditions, ModelConfig
from engine.motion import Normalizer, head_cue
from engine.skeleton import mirror_pose
from engine.tasks import task_masks, sample_task


SEGMENT_SHARE = 0.5  # share of samples cropped to one narrated moment of their window
# an image channel's std counts as at least this share of the median channel's, so a channel
# that hardly varied in training is not magnified into a huge input by a new scene (see image_stats)
IMAGE_STD_FLOOR_SHARE = 0.1


class DataMixtureError(EgoPriMoError, ValueError):
    """A `--data DIR[:WEIGHT]` argument that cannot be used."""


# ----------------------------------------------------------------------------- the mixture


@dataclass(frozen=True)
class DataSource:
    """One dataset of the training mixture; weights are normalised over the mixture."""

    path: str
    weight: float = 1.0


def parse_data_source(text: str) -> DataSource:
    """`DIR` or `DIR:WEIGHT` (weight > 0, any scale: 70/15/15 and 0.7/0.15/0.15 are the same mixture)."""
    path, sep, weight = text.rpartition(":")
    if not sep or not weight or "/" in weight:
        return DataSource(text, 1.0)
    try:
        value = float(weight)
    except ValueError:
        return DataSource(text, 1.0)  # a colon in the path, no weight
    if not value > 0 or not np.isfinite(value):
        raise DataMixtureError(f"--data {text}: the weight must be a positive number, got {weight!r}")
    return DataSource(path, value)


def mixture_weights(sources: tuple[DataSource, ...] | list[DataSource]) -> np.ndarray:
    """(K,) sampling probabilities of the datasets: their weights over the sum."""
    if not sources:
        raise DataMixtureError("training needs at least one --data DIR[:WEIGHT]")
    weights = np.array([s.weight for s in sources], np.float64)
    return weights / weights.sum()


# ----------------------------------------------------------------------------- encoders


def _default_text_encoder(cache):
    from engine.encoders import TextEncoder

    return TextEncoder(cache=cache)


def _default_image_encoder(cache):
    from engine.encoders import ImageEncoder

    return ImageEncoder(cache=cache)


def ego_tokens(clip: Clip, image_encoder_factory, grid: int = 0) -> np.ndarray | None:
    """(N, 1 + grid*grid, 1280): the image tokens of each ego frame, None without ego frames.

    grid 0: one token, the frame's pooled features (the encoder's, or the mean of the cells
    of a clip's own (N, G, G, 1280) features). grid g > 0 (a model with image_grid=g): the
    g x g cells row-major (the encoder's adaptive pooling of its 7 x 7 map, or a clip's own
    (N, g, g, 1280) features) after their mean, the frame token, so frames and features
    the clip brings make the same tokens."""
    if clip.ego_features is not None:
        feats = np.asarray(clip.ego_features, np.float32)
        if feats.shape[-1] != IMAGE_DIM:
            raise ManifestError(None, "ego_features",
                                f"features of width {feats.shape[-1]}; the model takes {IMAGE_DIM}")
        if not grid:
            return feats.reshape(len(feats), -1, IMAGE_DIM).mean(axis=1, keepdims=True)  # (N, ..., D) -> (N, 1, D)
        if feats.shape[1:] != (grid, grid, IMAGE_DIM):
            raise ManifestError(None, "ego_features",
                                f"features of shape {feats.shape[1:]} per frame; this model (image_grid={grid}) reads "
                                f"({grid}, {grid}, {IMAGE_DIM}) cells: give the frames instead, or features of that grid")
        cells = feats
    elif clip.ego_frames is None:
        return None
    elif not grid:
        return image_encoder_factory().encode(clip.ego_frames).pooled[:, None]  # (N, 1, D)
    else:
        cells = image_encoder_factory().encode(clip.ego_frames, grid=grid).grid  # (N, g, g, D)
    cells = cells.reshape(len(cells), grid * grid, IMAGE_DIM)  # n g h d -> n (g h) d
    return np.concatenate((cells.mean(axis=1, keepdims=True), cells), axis=1)  # (N, 1 + g*g, D)


def precompute_ego_features(dataset_dir: str | os.PathLike[str], cache, image_encoder=None,
                            progress: bool = True, grid: int = 0) -> int:
    """Encode the ego frames of every clip of a dataset into `cache` (a FeatureCache) once,
    so training reads them back instead (~23 ms a frame on 2 cores); grid: the model's
    image_grid (its cells are cached beside the pooled features). Returns the number of
    frames encoded or found; clips carrying their own ego_features are skipped."""
    manifest = read_manifest(dataset_dir)
    encoder = image_encoder or _default_image_encoder(cache)
    frames = 0
    bar = tqdm(manifest.entries, desc=f"ego features of {dataset_dir}", unit="clip", disable=not progress)
    for entry in bar:
        if not entry.streams.get("ego"):
            continue
        clip = read_clip(manifest.clip_path(entry))
        if clip.ego_features is None and clip.ego_frames is not None:
            encoder.encode(clip.ego_frames, grid=grid)
            frames += len(clip.ego_frames)
            bar.set_postfix(frames=frames, cached=cache.hits if cache is not None else 0)
    return frames


# ----------------------------------------------------------------------------- windows in memory


@dataclass(frozen=True)
class WindowRecord:
    """What training needs of one window, unnormalised."""

    features: np.ndarray  # (n_valid, 205) egoprimo-motion-v1, canonical frame
    head_cue: np.ndarray | None  # (n_valid, 18), or None without a head pose
    image_times_s: np.ndarray  # (N,) seconds from the window's first frame
    image_tokens: np.ndarray | None  # (N, 1 + g*g, 1280) (see ego_tokens), or None without ego frames
    text_ids: tuple[int, ...]  # rows of TrainingData's text table: alternative captions of these frames
    clip_path: str
    segments: tuple[WindowRecord, ...] = ()  # one crop per narrated moment (a crop has none of its own)

    @property
    def n_valid(self) -> int:
        return len(self.features)


@dataclass(frozen=True)
class TextTable:
    tokens: np.ndarray  # (K, L, 384) MiniLM's last layer
    token_mask: np.ndarray  # (K, L) bool
    pooled: np.ndarray  # (K, 384)
    sentences: tuple[str, ...] = ()  # the K texts, in row order
    word_tokens: np.ndarray | None = None  # (K, L, 384) its embedding layer (engine.encoders.text)

    @classmethod
    def empty(cls) -> TextTable:
        return cls(np.zeros((0, 1, TEXT_DIM), np.float32), np.zeros((0, 1), bool), np.zeros((0, TEXT_DIM), np.float32),
                   word_tokens=np.zeros((0, 1, TEXT_DIM), np.float32))

    @classmethod
    def from_features(cls, encoded, sentences: tuple[str, ...] = ()) -> TextTable:
        """From engine.encoders.text.TextFeatures, cut to the longest text's tokens: the padding
        after it is masked out of every attention (the shipped model's output moved by 3e-6), and the
        text stream is then as long as the longest text (a prompt: its own tokens), not max_length 32."""
        n = max(1, int(np.asarray(encoded.token_mask).sum(axis=1).max(initial=0)))
        words = None if encoded.word_tokens is None else encoded.word_tokens[:, :n]
        return cls(encoded.tokens[:, :n], encoded.token_mask[:, :n], encoded.pooled, tuple(sentences), words)

    def token_features(self, text_id: int, token_dim: int) -> np.ndarray:
        """(L, token_dim) features of one text as the model reads them: the last layer (384), then the
        embedding layer when the model takes both (token_dim 768, ModelConfig.text_word_tokens)."""
        if token_dim == TEXT_DIM:
            return self.tokens[text_id]
        if token_dim != 2 * TEXT_DIM or self.word_tokens is None:
            raise DataMixtureError(f"the model reads {token_dim} features per text token; these texts have "
                                   f"{TEXT_DIM} (last layer){'' if self.word_tokens is None else ' and 384 (embedding layer)'}")
        return np.concatenate((self.tokens[text_id], self.word_tokens[text_id]), axis=-1)


@dataclass(frozen=True)
class Batch:
    """One training batch (or a rank's share of it)."""

    x1: Tensor  # (B, T, 205) normalised clean motion, zero on padding
    cond: Conditions
    predict_mask: Tensor  # (B, T) bool, w_t
    padding_mask: Tensor  # (B, T) bool, p_t
    tasks: tuple[str, ...]

    def to(self, device) -> Batch:
        move = lambda t: None if t is None else t.to(device)  # noqa: E731
        cond = Conditions(**{name: move(getattr(self.cond, name)) for name in self.cond.__dataclass_fields__})
        return Batch(self.x1.to(device), cond, self.predict_mask.to(device), self.padding_mask.to(device), self.tasks)


@dataclass(frozen=True)
class SampleSpec:
    """The random draws of one sample."""

    dataset: int
    window: int
    task: str
    text_id: int | None  # None: text hidden
    show_ego: bool
    segment: int = -1  # which of the window's narrated crops; -1: the whole window


class TrainingData:
    """The windows of a mixture's train split in memory, and the batches drawn from them."""

    def __init__(self, sources: tuple[DataSource, ...], records: list[list[WindowRecord]], texts: TextTable,
                 t_max: int = T_MAX, encoders: dict | None = None):
        self.sources = tuple(sources)
        self.weights = mixture_weights(self.sources)
        self.records = records
        self.texts = texts
        self.t_max = t_max
        self.encoders = encoders or {}
        self._ego_windows: list[np.ndarray] | None = None  # built by ego_windows() on first use
        for source, recs in zip(self.sources, records, strict=True):
            if not recs:
                raise DataMixtureError(f"--data {source.path}: no training windows (is its train split empty?)")

    @property
    def n_windows(self) -> int:
        return sum(len(r) for r in self.records)

    @classmethod
    def load(cls, sources, split: str = "train", t_max: int = T_MAX, cache=None,
             text_encoder=None, image_encoder=None, progress: bool = True, mirror: bool = True,
             image_grid: int = 0) -> TrainingData:
        """Read every clip of `split` of each source, window it and encode its conditions.

        cache: a FeatureCache for text and image features (None: no cache). Encoders are
        built only when a clip needs them, unless given. mirror: also a mirrored copy of
        each window whose captions say left or right (module doc). image_grid: the model's
        (the image tokens of each frame, see ego_tokens)."""
        encoders: dict = {}

        def image_factory():
            nonlocal image_encoder
            if image_encoder is None:
                image_encoder = _default_image_encoder(cache)
            encoders["image"] = image_encoder.name
            return image_encoder

        sentences: dict[str, int] = {}
        records: list[list[WindowRecord]] = []
        for source in sources:
            manifest = read_manifest(source.path)
            entries = manifest.split(split)
            recs = []
            for entry in tqdm(entries, desc=f"reading {source.path}", unit="clip", disable=not progress):
                clip = read_clip(manifest.clip_path(entry))
                ego = ego_tokens(clip, image_factory, image_grid)
                for w in windows(clip, t_max):
                    recs.append(window_record(w, clip, ego, sentences, str(manifest.clip_path(entry))))
                    mirrored = mirrored_window(w) if mirror else None
                    if mirrored is not None:
                        recs.append(window_record(mirrored, mirrored.clip, None, sentences,
                                                  f"{manifest.clip_path(entry)} (mirrored)"))
            records.append(recs)
        texts = TextTable.empty()
        if sentences:
            text_encoder = text_encoder or _default_text_encoder(cache)
            encoders["text"] = text_encoder.name
            encoded = text_encoder.encode(list(sentences))
            texts = TextTable.from_features(encoded, tuple(sentences))
        return cls(tuple(sources), records, texts, t_max, encoders)

    def normalizer(self, ego_windows_only: bool = False) -> Normalizer:
        """Normalisation statistics of every window of the mixture (each in its own canonical frame),
        or of those with ego frames only."""
        return Normalizer.from_features(r.features for recs in self.records for r in recs
                                        if not ego_windows_only or r.image_tokens is not None)

    def image_stats(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-channel mean and std (1280,) of every image token of the mixture's windows
        (frame tokens and grid cells alike; overlapping windows count a frame once each); std is at
        least IMAGE_STD_FLOOR_SHARE of the median channel's. Without any ego frames: zeros and ones (no change)."""
        total = np.zeros(IMAGE_DIM, np.float64)
        total_sq = np.zeros(IMAGE_DIM, np.float64)
        count = 0
        for recs in self.records:
            for r in recs:
                if r.image_tokens is None:
                    continue
                tokens = r.image_tokens.reshape(-1, IMAGE_DIM).astype(np.float64)  # (N * (1 + g*g), 1280)
                total += tokens.sum(axis=0)
                total_sq += (tokens**2).sum(axis=0)
                count += len(tokens)
        if count == 0:
            return np.zeros(IMAGE_DIM, np.float32), np.ones(IMAGE_DIM, np.float32)
        mean = total / count
        std = np.sqrt(np.maximum(total_sq / count - mean**2, 0.0))
        floor = IMAGE_STD_FLOOR_SHARE * float(np.median(std))
        return mean.astype(np.float32), np.maximum(std, max(floor, 1e-6)).astype(np.float32)

    def ego_windows(self) -> list[np.ndarray]:
        """Per dataset, the indices (int64) of its windows with ego frames."""
        if self._ego_windows is None:
            self._ego_windows = [np.array([i for i, r in enumerate(recs) if r.image_tokens is not None], np.int64)
                                 for recs in self.records]
        return self._ego_windows

    # --------------------------------------------------------------------- batches

    def record(self, spec: SampleSpec) -> WindowRecord:
        """The frames a sample is made of: its window, or one of the window's narrated crops."""
        window = self.records[spec.dataset][spec.window]
        return window if spec.segment < 0 else window.segments[spec.segment]

    def draw(self, rng: np.random.Generator, batch_size: int, text_dropout: float = 0.1,
             ego_dropout: float = 0.1, ego_windows_only: bool = False,
             segment_share: float = SEGMENT_SHARE) -> list[SampleSpec]:
        """The random choices of a global batch (the same on every rank for the same rng);
        ego_windows_only: only windows with ego frames (see the module doc)."""
        weights, eligible = self.weights, None
        if ego_windows_only:
            eligible = self.ego_windows()
            has = np.array([len(e) > 0 for e in eligible])
            if not has.any():
                raise DataMixtureError(
                    f"this model trains only on windows with egocentric frames, and none of the --data folders "
                    f"({', '.join(s.path for s in self.sources)}) has any; add a dataset with ego video")
            weights = np.where(has, self.weights, 0.0) / self.weights[has].sum()
        specs = []
        for _ in range(batch_size):
            d = int(rng.choice(len(self.records), p=weights))
            if eligible is None:
                w = int(rng.integers(len(self.records[d])))
            else:
                w = int(eligible[d][rng.integers(len(eligible[d]))])
            record, segment = self.records[d][w], -1
            if record.segments and rng.random() < segment_share:
                segment = int(rng.integers(len(record.segments)))
                record = record.segments[segment]
            task = sample_task(rng, record.n_valid, self.t_max)
            text_id = int(record.text_ids[rng.integers(len(record.text_ids))]) if record.text_ids else None
            if rng.random() < text_dropout:
                text_id = None
            show_ego = bool(rng.random() >= ego_dropout)
            specs.append(SampleSpec(d, w, task, text_id, show_ego, segment))
        return specs

    def sample_batch(self, rng: np.random.Generator, batch_size: int, normalizer: Normalizer, config: ModelConfig,
                     text_dropout: float = 0.1, ego_dropout: float = 0.1, rank: int = 0, world_size: int = 1,
                     ego_windows_only: bool = False) -> Batch:
        """Draw a global batch of `batch_size` samples and collate this rank's share (every world_size-th)."""
        specs = self.draw(rng, batch_size, text_dropout, ego_dropout, ego_windows_only)
        return self.collate(specs[rank::world_size], normalizer, config)

    def collate(self, specs: list[SampleSpec], normalizer: Normalizer, config: ModelConfig) -> Batch:
        """Stack samples into a Batch: masks from engine.tasks, features normalised and padded."""
        T, N, L = self.t_max, config.max_image_frames, max(1, self.texts.tokens.shape[1])
        B, K, g = len(specs), config.image_tokens_per_frame, config.image_grid
        x1 = np.zeros((B, T, config.motion_dim), np.float32)
        cue = np.zeros((B, T, config.head_cue_dim), np.float32)
        image = np.zeros((B, N, K, IMAGE_DIM), np.float32)  # the frame token, then g*g cells
        image_times = np.tile(np.arange(N, dtype=np.float32) / 10.0, (B, 1))
        text_tokens = np.zeros((B, L, config.text_token_dim), np.float32)
        text_mask = np.ones((B, L), bool)
        text_pooled = np.zeros((B, TEXT_DIM), np.float32)
        masks = {k: np.zeros((B, T), bool) for k in ("padding", "motion_visible", "predict", "head_visible")}
        image_visible = np.zeros((B, N), bool)
        text_visible = np.zeros(B, bool)
        for b, spec in enumerate(specs):
            r = self.record(spec)
            n = r.n_valid
            times = r.image_times_s[:N]
            m = task_masks(spec.task, n, T, times, has_text=spec.text_id is not None,
                           has_ego=r.image_tokens is not None and spec.show_ego, has_head=r.head_cue is not None)
            x1[b, :n] = normalizer.normalize(r.features)
            if r.head_cue is not None:
                cue[b, :n] = r.head_cue
            if r.image_tokens is not None:
                if r.image_tokens.shape[1] != K:
                    raise DataMixtureError(
                        f"{r.clip_path}: its frames were encoded as {r.image_tokens.shape[1]} image tokens each, "
                        f"the model (image_grid={g}) reads {K}: load the data with image_grid={g}")
                image[b, : len(times)] = r.image_tokens[:N]
                image_times[b, : len(times)] = times
            image_visible[b, : len(times)] = m.image_visible
            if spec.text_id is not None:
                text_tokens[b] = self.texts.token_features(spec.text_id, config.text_token_dim)
                text_mask[b] = self.texts.token_mask[spec.text_id]
                text_pooled[b] = self.texts.pooled[spec.text_id]
            text_visible[b] = m.text_visible
            masks["padding"][b], masks["motion_visible"][b] = m.padding, m.motion_visible
            masks["predict"][b], masks["head_visible"][b] = m.predict, m.head_visible
        t = torch.from_numpy
        padding = t(masks["padding"])
        cond = Conditions(
            padding_mask=padding, motion_visible=t(masks["motion_visible"]), motion_values=t(x1),
            head_cue=t(cue), head_visible=t(masks["head_visible"]),
            image_pooled=t(np.ascontiguousarray(image[:, :, 0])), image_times_s=t(image_times), image_visible=t(image_visible),
            image_grid=t(image[:, :, 1:].reshape(B, N, g, g, IMAGE_DIM)) if g else None,
            text_tokens=t(text_tokens), text_token_mask=t(text_mask), text_pooled=t(text_pooled),
            text_visible=t(text_visible),
        )
        return Batch(t(x1), cond, t(masks["predict"]), padding, tuple(s.task for s in specs))


LEFT_RIGHT = re.compile(r"\b(left|right)(wards)?\b", re.IGNORECASE)


def swap_left_right(text: str) -> str:
    """ "turn left" -> "turn right", "leftwards" -> "rightwards" (case kept)."""
    def swap(m: re.Match) -> str:
        word = "right" if m.group(1).lower() == "left" else "left"
        return (word.capitalize() if m.group(1)[0].isupper() else word) + (m.group(2) or "")

    return LEFT_RIGHT.sub(swap, text)


def mirrored_window(window: Window) -> Window | None:
    """The window reflected left <-> right with its narrations' sides swapped, text and
    motion only; None when no narration says left or right."""
    clip = window.clip
    if not any(LEFT_RIGHT.search(s.text) for s in clip.texts):
        return None
    pose, trans = mirror_pose(clip.pose_aa, clip.trans)
    mirrored = Clip(fps=clip.fps, pose_aa=pose.astype(np.float32), trans=trans.astype(np.float32),
                    texts=[TextSegment(s.start_s, s.end_s, swap_left_right(s.text)) for s in clip.texts],
                    source=clip.source)
    return Window(mirrored, window.start_frame, window.t_max)


def window_record(window: Window, clip: Clip, ego: np.ndarray | None, sentences: dict[str, int], path: str,
                  crops: bool = True) -> WindowRecord:
    """A window's features, conditions and captions; ego: the clip's (N, K, 1280) image tokens
    (ego_tokens); `crops`: with one crop per narrated moment that is at least MIN_SEGMENT_S
    long and shorter than the window."""
    feats = window_features(window)
    cue = head_cue(feats.head_pose_canon) if feats.head_pose_canon is not None else None
    t0 = window.start_frame / clip.fps
    times = np.zeros(0, np.float32)
    tokens = None
    if ego is not None and clip.ego_times_s is not None:
        t1 = (window.start_frame + window.n_valid - 1) / clip.fps
        keep = np.nonzero((clip.ego_times_s >= t0 - 1e-6) & (clip.ego_times_s <= t1 + 1e-6))[0]
        if len(keep):
            times = (clip.ego_times_s[keep] - t0).astype(np.float32)
            tokens = ego[keep[0]: keep[-1] + 1]  # ego times are sorted: a view, not a copy
    ids = tuple(sentences.setdefault(text, len(sentences)) for text in window_captions(window.clip.texts))
    segments = []
    if crops:
        fps = window.clip.fps
        for a, b, paraphrases in moment_crops(window.clip):
            frames = slice_clip(window.clip, a, b).replace(
                texts=[TextSegment(0.0, (b - a - 1) / fps, t) for t in paraphrases])
            crop = Window(frames, window.start_frame + a, window.t_max)
            segments.append(window_record(crop, clip, ego, sentences, path, crops=False))
    return WindowRecord(feats.features, cue, times, tokens, ids, path, tuple(segments))
