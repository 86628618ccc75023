import numpy as np
import pytest
import torch

from conftest import make_clip
from engine.batching import (
    DataMixtureError,
    DataSource,
    SampleSpec,
    TrainingData,
    mixture_weights,
    parse_data_source,
    precompute_ego_features,
)
from engine.data.clip import TextSegment, write_clip
from engine.data.dataset import (
    Window,
    build_manifest,
    narrated_moments,
    slice_clip,
    window_captions,
    window_features,
    write_manifest,
)
from engine.encoders import FeatureCache
from engine.model import ModelConfig

T = 64
CONFIG = ModelConfig(width=32, heads=2, n_triple_blocks=1, n_single_blocks=1, t_max=T, max_image_frames=24)


def write_dataset(root, n_clips=3, n_frames=T - 4, ego_clips=(0,), seed=0):
    """n_clips walking clips, all in the train split, one narration each (clip 0 two)."""
    root.mkdir(parents=True, exist_ok=True)
    names = []
    for i in range(n_clips):
        clip = make_clip(n_frames=n_frames, seed=seed + i, ego=i in ego_clips)
        d = clip.duration_s
        texts = [TextSegment(0.0, d, f"walk forward number {seed + i}")]
        if i == 0:
            texts.append(TextSegment(d / 2, d, "keep walking"))
        write_clip(clip.replace(texts=texts), root / f"c{i}.npz")
        names.append(f"c{i}.npz")
    write_manifest(build_manifest(root, splits={n: "train" for n in names}, progress=False).manifest)
    return root


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return FeatureCache(tmp_path_factory.mktemp("cache"))


@pytest.fixture(scope="module")
def data(tmp_path_factory, cache):
    root = write_dataset(tmp_path_factory.mktemp("data"))
    return TrainingData.load((DataSource(str(root)),), t_max=T, cache=cache, progress=False)


def test_parse_data_source():
    assert parse_data_source("runs/synth") == DataSource("runs/synth", 1.0)
    assert parse_data_source("runs/synth:70") == DataSource("runs/synth", 70.0)
    assert parse_data_source("C:/data") == DataSource("C:/data", 1.0)  # a colon in the path is no weight
    with pytest.raises(DataMixtureError, match=r"--data d:0: the weight must be a positive number, got '0'"):
        parse_data_source("d:0")


def test_the_papers_mixture_is_expressible():
    sources = [parse_data_source(s) for s in ("a:70", "b:15", "c:15")]
    np.testing.assert_allclose(mixture_weights(sources), [0.7, 0.15, 0.15])
    with pytest.raises(DataMixtureError, match="at least one --data"):
        mixture_weights([])


def test_windows_streams_and_texts(data):
    assert data.n_windows == 3
    first, second = data.records[0][0], data.records[0][1]
    assert first.image_tokens is not None and first.image_tokens.shape == (len(first.image_times_s), 1, 1280)
    assert second.image_tokens is None and second.head_cue.shape == (T - 4, 18)
    # clip 0's two moments caption its window in time order, and the shorter one is also a crop of its own
    assert len(first.text_ids) == 1 and data.texts.pooled.shape == (4, 384)
    assert len(first.segments) == 1 and not second.segments
    assert set(data.encoders) == {"text", "image"}


def test_window_captions_tell_moments_in_time_order_and_keep_paraphrases():
    later, earlier = TextSegment(2.0, 4.0, "wave"), TextSegment(0.0, 2.0, "walk forward")
    assert window_captions([later, earlier]) == ("walk forward, then wave",)
    paraphrases = [TextSegment(0.0, 4.0, "a person jumps"), TextSegment(0.01, 4.0, "someone hops")]
    assert window_captions(paraphrases) == ("a person jumps", "someone hops")
    repeated = [TextSegment(0.0, 1.0, "stand still"), TextSegment(1.0, 2.0, "stand still"), TextSegment(2.0, 3.0, "jump")]
    assert window_captions(repeated) == ("stand still, then jump",)
    assert window_captions([]) == ()
    moments = narrated_moments([later, earlier] + paraphrases)
    assert [m[:2] for m in moments] == [(0.0, 2.0), (0.0, 4.0), (2.0, 4.0)]
    assert moments[1][2] == ("a person jumps", "someone hops")


def test_a_crop_is_exactly_its_moment(tmp_path, cache):
    clip = make_clip(n_frames=T - 4, seed=5, ego=True)
    fps = clip.fps
    texts = [TextSegment(0.0, 20 / fps, "stand still"), TextSegment(20 / fps, 59 / fps, "wave with your right hand")]
    write_clip(clip.replace(texts=texts), tmp_path / "c.npz")
    write_manifest(build_manifest(tmp_path, splits={"c.npz": "train"}, progress=False).manifest)
    data = TrainingData.load((DataSource(str(tmp_path)),), t_max=T, cache=cache, progress=False, mirror=False)
    window = data.records[0][0]
    sentences = [None] * len(data.texts.pooled)
    # the window is captioned as a whole; the short "stand still" moment (< MIN_SEGMENT_S) gets no crop
    assert len(window.segments) == 1 and len(window.text_ids) == 1
    crop = window.segments[0]
    expected = window_features(Window(slice_clip(clip, 20, 60), 20, T))
    assert crop.n_valid == 40 and np.allclose(crop.features, expected.features)
    assert np.all((crop.image_times_s >= 0) & (crop.image_times_s <= 39 / fps + 1e-6))
    assert len(crop.image_tokens) == len(crop.image_times_s) and crop.image_tokens.base is not None  # a view
    assert crop.text_ids != window.text_ids and len(sentences) == 2
    specs = data.draw(np.random.default_rng(0), 20, text_dropout=0.0, segment_share=1.0)
    assert all(s.segment == 0 and s.text_id == crop.text_ids[0] for s in specs)
    batch = data.collate(specs[:2], data.normalizer(), CONFIG)
    assert batch.padding_mask.sum(1).tolist() == [40, 40]
    whole = data.draw(np.random.default_rng(0), 20, text_dropout=0.0, segment_share=0.0)
    assert all(s.segment == -1 and s.text_id == window.text_ids[0] for s in whole)


def test_batch_shapes_and_masks(data):
    norm = data.normalizer()
    batch = data.sample_batch(np.random.default_rng(0), 12, norm, CONFIG)
    batch.cond.check(CONFIG, batch.x1)
    assert batch.x1.shape == (12, T, 205)
    assert torch.equal(batch.predict_mask, batch.padding_mask & ~batch.cond.motion_visible)
    assert not batch.x1[~batch.padding_mask].any()  # zero on padding
    for b, task in enumerate(batch.tasks):
        if task == "forecast":
            assert batch.cond.motion_visible[b, :16].all() and not batch.cond.motion_visible[b, 16:].any()
        else:
            assert not batch.cond.motion_visible[b].any()
        assert batch.cond.head_visible[b].any() == (task in ("recon", "forecast"))


def test_features_are_normalised_and_recoverable(data):
    norm = data.normalizer()
    record = data.records[0][1]
    batch = data.collate([SampleSpec(0, 1, "recon", record.text_ids[0], True)], norm, CONFIG)
    back = norm.denormalize(batch.x1[0, : record.n_valid]).numpy()
    np.testing.assert_allclose(back, record.features, atol=1e-5)
    assert batch.cond.text_visible[0] and torch.equal(batch.cond.text_pooled[0], torch.from_numpy(data.texts.pooled[record.text_ids[0]]))


def test_ego_frames_are_placed_at_their_times(data):
    norm = data.normalizer()
    record = data.records[0][0]
    n = len(record.image_times_s)
    batch = data.collate([SampleSpec(0, 0, "recon", None, True)], norm, CONFIG)
    assert batch.cond.image_visible[0, :n].all() and not batch.cond.image_visible[0, n:].any()
    np.testing.assert_allclose(batch.cond.image_pooled[0, :n].numpy(), record.image_tokens[:, 0])
    np.testing.assert_allclose(batch.cond.image_times_s[0, :n].numpy(), record.image_times_s)
    assert not batch.cond.text_visible[0]


def test_condition_dropout(data):
    norm = data.normalizer()
    dropped = data.sample_batch(np.random.default_rng(1), 8, norm, CONFIG, text_dropout=1.0, ego_dropout=1.0)
    assert not dropped.cond.text_visible.any() and not dropped.cond.image_visible.any()
    kept = data.sample_batch(np.random.default_rng(1), 8, norm, CONFIG, text_dropout=0.0, ego_dropout=0.0)
    assert kept.cond.text_visible.all()


def test_rank_shares_make_the_global_batch(data):
    norm = data.normalizer()
    full = data.sample_batch(np.random.default_rng(3), 6, norm, CONFIG)
    shares = [data.sample_batch(np.random.default_rng(3), 6, norm, CONFIG, rank=r, world_size=2) for r in (0, 1)]
    assert torch.equal(full.x1[0::2], shares[0].x1) and torch.equal(full.x1[1::2], shares[1].x1)


def test_mixture_weights_steer_sampling(tmp_path, cache, data):
    other = write_dataset(tmp_path / "other", n_clips=1, ego_clips=(), seed=10)
    sources = (DataSource(str(data.sources[0].path), 3.0), DataSource(str(other), 1.0))
    mixed = TrainingData(sources, [data.records[0], TrainingData.load((DataSource(str(other)),), t_max=T, cache=cache,
                                                                       progress=False).records[0]], data.texts, T)
    share = np.mean([s.dataset == 0 for s in mixed.draw(np.random.default_rng(0), 2000)])
    assert abs(share - 0.75) < 0.03


def test_precompute_ego_features_fills_the_cache(tmp_path):
    root = write_dataset(tmp_path / "d", n_clips=2, ego_clips=(0, 1))
    cache = FeatureCache(tmp_path / "cache")
    assert precompute_ego_features(root, cache, progress=False) == 2 * 20  # make_clip: 20 ego frames over 60 motion frames
    hits = cache.hits
    TrainingData.load((DataSource(str(root)),), t_max=T, cache=cache, progress=False)
    assert cache.hits >= hits + 2 * 20


def test_swap_left_right():
    from engine.batching import swap_left_right

    assert swap_left_right("turn left, then wave with your right hand") == "turn right, then wave with your left hand"
    assert swap_left_right("the person turns leftwards") == "the person turns rightwards"
    assert swap_left_right("Left foot forward; bright lights") == "Right foot forward; bright lights"


def test_windows_that_say_left_or_right_also_come_mirrored(tmp_path, cache):
    from engine.batching import mirrored_window
    from engine.data.dataset import windows
    from engine.metrics import motion_descriptors
    from engine.motion import features_to_motion
    from engine.skeleton import joints_from_pose
    from engine.synth.world import synthesize_clip

    turn = synthesize_clip(0, 2, skills=("turn_left",), streams="full").clip
    walk = synthesize_clip(0, 3, skills=("walk_forward",), streams="text").clip
    write_clip(turn, tmp_path / "turn.npz")
    write_clip(walk, tmp_path / "walk.npz")
    write_manifest(build_manifest(tmp_path, splits={"turn.npz": "train", "walk.npz": "train"}, progress=False).manifest)
    plain = TrainingData.load((DataSource(str(tmp_path)),), t_max=240, cache=cache, progress=False, mirror=False)
    data = TrainingData.load((DataSource(str(tmp_path)),), t_max=240, cache=cache, progress=False)
    assert plain.n_windows == 2 and data.n_windows == 3  # only the turn says a side
    assert mirrored_window(windows(walk)[0]) is None
    mirrored = next(r for r in data.records[0] if r.clip_path.endswith("(mirrored)"))
    assert mirrored.image_tokens is None and mirrored.head_cue is None  # its frames are not mirrored: hidden
    sentences = data.texts.sentences
    assert all("right" in sentences[i] and "left" not in sentences[i] for i in mirrored.text_ids)
    yaw = {}
    for name, record in (("turn", data.records[0][0]), ("mirrored", mirrored)):
        pose, trans = features_to_motion(record.features, np.eye(4))
        yaw[name] = motion_descriptors(joints_from_pose(pose, trans))["yaw_deg"]
    assert yaw["turn"] > 45 and yaw["mirrored"] == pytest.approx(-yaw["turn"], abs=2.0)

