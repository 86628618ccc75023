import json

import numpy as np
import pytest

from conftest import make_clip
from engine.data.clip import TextSegment, write_clip
from engine.data.dataset import (
    MANIFEST_FORMAT, T_MAX, assign_split, build_manifest, check_dataset, pad_frames, read_manifest,
    slice_clip, subset_dataset, window_starts, windows, write_manifest,
)
from engine.errors import ManifestError


@pytest.fixture
def dataset(tmp_path):
    write_clip(make_clip(seed=0), tmp_path / "a.npz")
    write_clip(make_clip(seed=1, ego=False), tmp_path / "sub" / "b.npz")
    write_clip(make_clip(seed=2, text=False, head=False), tmp_path / "sub" / "c.npz")
    return tmp_path


def test_manifest_round_trip(dataset):
    scan = build_manifest(dataset, progress=False)
    assert scan.errors == []
    path = write_manifest(scan.manifest)
    back = read_manifest(dataset)
    assert back.entries == scan.manifest.entries and path.name == "manifest.json"
    by_path = {e.path: e for e in back.entries}
    assert set(by_path) == {"a.npz", "sub/b.npz", "sub/c.npz"}
    assert by_path["sub/b.npz"].streams == {"motion": True, "head": True, "ego": False, "text": True}
    assert by_path["a.npz"].n_frames == 90 and by_path["a.npz"].fps == 30.0
    assert sum(len(back.split(s)) for s in ("train", "val", "test")) == 3
    assert back.clip_path(by_path["a.npz"]).is_file()
    with pytest.raises(ValueError, match="unknown split 'dev'"):
        back.split("dev")


def test_splits_are_deterministic_and_follow_the_fractions():
    names = [f"clip_{i}.npz" for i in range(2000)]
    splits = [assign_split(n) for n in names]
    assert splits == [assign_split(n) for n in names]
    assert 0.87 < splits.count("train") / 2000 < 0.93
    assert all(assign_split(n, (0.0, 0.0, 1.0)) == "test" for n in names[:20])
    with pytest.raises(ValueError, match="three non-negative numbers summing to 1"):
        assign_split("a", (0.5, 0.5, 0.5))


def test_manifest_errors(tmp_path):
    with pytest.raises(ManifestError, match=r"manifest\.json: field '<file>': no manifest; run `egoprimo data check"):
        read_manifest(tmp_path)
    path = tmp_path / "manifest.json"
    path.write_text("{not json")
    with pytest.raises(ManifestError, match="field '<file>': is not valid JSON"):
        read_manifest(tmp_path)
    path.write_text(json.dumps({"format": "egoprimo-manifest-v0", "clips": []}))
    with pytest.raises(ManifestError, match="field 'format': 'egoprimo-manifest-v0' is not a manifest format"):
        read_manifest(tmp_path)
    path.write_text(json.dumps({"format": MANIFEST_FORMAT}))
    with pytest.raises(ManifestError, match="field 'clips': missing or not a list"):
        read_manifest(tmp_path)
    path.write_text(json.dumps({"format": MANIFEST_FORMAT, "clips": [{"path": "a.npz"}]}))
    with pytest.raises(ManifestError, match="field 'clips': item 0 must have path, split"):
        read_manifest(tmp_path)
    item = {"path": "a.npz", "split": "dev", "n_frames": 3, "fps": 30, "streams": {}, "source": "x"}
    path.write_text(json.dumps({"format": MANIFEST_FORMAT, "clips": [item]}))
    with pytest.raises(ManifestError, match=r"item 0 \(a.npz\) has split 'dev'"):
        read_manifest(tmp_path)
    with pytest.raises(ManifestError, match="no such dataset folder"):
        build_manifest(tmp_path / "nope")


def test_check_reports_refused_clips_and_keeps_splits(dataset):
    (dataset / "broken.npz").write_bytes(b"garbage")
    report, manifest = check_dataset(dataset, progress=False)
    assert report.n_clips == 3 and len(report.errors) == 1 and "broken.npz" in report.errors[0]
    assert report.per_stream == {"head": 2, "ego": 2, "text": 2}
    text = "\n".join(report.lines())
    assert "3 clips" in text and "refused: 1" in text
    # a split chosen in an existing manifest is kept
    entries = [e.__class__(**{**e.__dict__, "split": "test"}) for e in manifest.entries]
    write_manifest(manifest.__class__(manifest.root, tuple(entries)))
    _, again = check_dataset(dataset, progress=False)
    assert {e.split for e in again.entries} == {"test"}


def test_windows_cover_long_clips_and_pad_short_ones():
    assert window_starts(500) == [0, 120, 240, 260]
    assert window_starts(240) == [0] and window_starts(10) == [0]
    assert window_starts(300, stride=240) == [0, 60]
    long_clip = make_clip(n_frames=500)
    ws = windows(long_clip)
    assert [w.start_frame for w in ws] == [0, 120, 240, 260]
    assert all(w.n_valid == T_MAX and w.padding_mask.all() for w in ws)
    np.testing.assert_array_equal(ws[1].clip.pose_aa, long_clip.pose_aa[120:360])
    short = windows(make_clip(n_frames=100))[0]
    assert short.n_valid == 100 and short.padding_mask.sum() == 100 and short.padding_mask.shape == (T_MAX,)
    padded = pad_frames(short.clip.trans, T_MAX)
    assert padded.shape == (T_MAX, 3) and (padded[100:] == 0).all()
    with pytest.raises(ValueError, match="cannot pad 241 frames to 240"):
        pad_frames(np.zeros((241, 3)), T_MAX)
    with pytest.raises(ValueError, match="stride must be >= 1"):
        window_starts(500, stride=-1)


def test_slice_shifts_texts_and_ego_frames():
    clip = make_clip(n_frames=91)  # 3 s; texts [0, 1.5] and [1.5, 3]; ego at 10 fps
    part = slice_clip(clip, 60, 91)  # [2 s, 3 s]
    assert part.n_frames == 31
    assert [(round(s.start_s, 6), round(s.end_s, 6), s.text) for s in part.texts] == [(0.0, 1.0, "keep walking")]
    np.testing.assert_allclose(part.ego_times_s, np.arange(11) / 10, atol=1e-9)
    np.testing.assert_array_equal(part.ego_frames, clip.ego_frames[20:31])
    np.testing.assert_array_equal(part.head_pose, clip.head_pose[60:91])
    with pytest.raises(ValueError, match=r"slice \[80, 200\) is outside the clip's 91 frames"):
        slice_clip(clip, 80, 200)


def test_feature_statistics_of_a_split(dataset):
    import numpy as np

    from engine.data.clip import read_clip
    from engine.data.dataset import feature_statistics, window_features
    from engine.motion import FEATURE_DIM

    manifest = build_manifest(dataset, fractions=(1.0, 0.0, 0.0), progress=False).manifest
    stats = feature_statistics(manifest, "train", progress=False)
    assert stats.mean.shape == (FEATURE_DIM,) and stats.count == 3 * 90
    feats = np.concatenate([window_features(windows(read_clip(manifest.clip_path(e)))[0]).features for e in manifest.entries])
    np.testing.assert_allclose(stats.mean, feats.mean(0), atol=1e-5)
    with pytest.raises(ManifestError, match="the 'test' split is empty"):
        feature_statistics(manifest, "test", progress=False)


def test_a_subset_keeps_the_matching_clips_in_their_splits(dataset, tmp_path_factory):
    side = make_clip(seed=3)
    write_clip(side.replace(texts=[TextSegment(0.0, 1.0, "turn to the Left")]), dataset / "sub" / "d.npz")
    write_manifest(build_manifest(dataset, progress=False).manifest)
    out = tmp_path_factory.mktemp("subset")
    result = subset_dataset(dataset, out, r"\b(left|right)\b", progress=False)
    kept = read_manifest(out)
    assert (result.n_clips, result.n_scanned) == (1, 4)
    source = {e.path: e for e in read_manifest(dataset).entries}
    assert [e.path for e in kept.entries] == ["sub/d.npz"] and kept.entries[0] == source["sub/d.npz"]
    assert kept.clip_path(kept.entries[0]).read_bytes() == (dataset / "sub" / "d.npz").read_bytes()
    with pytest.raises(ManifestError, match="no clip has a narration matching 'jump'"):
        subset_dataset(dataset, tmp_path_factory.mktemp("none"), "jump", progress=False)
    with pytest.raises(ManifestError, match="not a regular expression"):
        subset_dataset(dataset, out, "(", progress=False)
    with pytest.raises(ManifestError, match="another folder than its source"):
        subset_dataset(dataset, dataset, "left", progress=False)
