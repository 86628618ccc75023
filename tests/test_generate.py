"""egoprimo generate: one motion per task from a tiny checkpoint trained here for a few steps."""

import time

import numpy as np
import pytest
import torch

from conftest import make_clip
from engine.batching import DataSource, TrainingData
from engine.checkpoint import load_checkpoint
from engine.data.clip import TextSegment, read_clip, validate_clip, write_clip
from engine.data.dataset import build_manifest, write_manifest
from engine.encoders import FeatureCache
from engine.generate import GenerateError, NonFiniteOutputError, generate_motion, root_continued
from engine.model import ModelConfig
from engine.motion import joints_from_feature_rotations, motion_to_features
from engine.train import TrainConfig, train

# full 8 s windows (forecasting shows their first 60 frames), a narrow network so CPU steps stay cheap
TINY = ModelConfig(width=32, heads=2, n_triple_blocks=1, n_single_blocks=1, t_max=240, max_image_frames=80)
N_FRAMES = 250


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    names = []
    for i in range(2):
        clip = make_clip(n_frames=N_FRAMES, seed=i, ego=True)
        write_clip(clip.replace(texts=[TextSegment(0.0, clip.duration_s, f"walk forward {i}")]), root / f"c{i}.npz")
        names.append(f"c{i}.npz")
    write_manifest(build_manifest(root, splits={n: "train" for n in names}, progress=False).manifest)
    cache = FeatureCache(tmp_path_factory.mktemp("cache"))
    data = TrainingData.load((DataSource(str(root)),), t_max=TINY.t_max, cache=cache, progress=False)
    cfg = TrainConfig(data=(DataSource(str(root)),), preset="tiny", model=TINY, steps=3, batch_size=2, lr=1e-3,
                      log_every=1, ckpt_every=1000)
    result = train(cfg, tmp_path_factory.mktemp("run"), progress=False, data=data)
    return load_checkpoint(result.checkpoint), root / "c0.npz", result.checkpoint


@pytest.fixture(scope="module")
def ckpt(setup):
    return setup[0]


@pytest.fixture(scope="module")
def clip(setup):
    return read_clip(setup[1])


@pytest.mark.parametrize("task", ["gen", "recon", "forecast"])
def test_each_task_gives_a_valid_clip_of_the_asked_length(ckpt, clip, task):
    out = generate_motion(ckpt, "walk forward", clip, task=task, steps=4, duration_s=8.0)
    validate_clip(out)
    assert out.n_frames == 240 and out.fps == 30.0 and out.source == "egoprimo-generate"
    assert np.isfinite(out.pose_aa).all() and np.isfinite(out.trans).all()
    assert [t.text for t in out.texts] == ["walk forward"]
    assert out.head_pose is not None and out.ego_frames is not None and out.scene == clip.scene


def test_generation_without_a_clip_and_shorter_durations(ckpt):
    out = generate_motion(ckpt, "wave", None, steps=3, duration_s=3.0, sampler="heun", guidance=2.0)
    assert out.n_frames == 90 and out.head_pose is None and out.ego_frames is None
    assert np.isfinite(out.pose_aa).all()
    silent = generate_motion(ckpt, None, None, steps=2, duration_s=1.0)
    assert silent.n_frames == 30 and silent.texts == []


def test_same_seed_same_motion_other_seed_other_motion(ckpt, clip):
    a = generate_motion(ckpt, "walk forward", clip, steps=3, seed=1)
    b = generate_motion(ckpt, "walk forward", clip, steps=3, seed=1)
    c = generate_motion(ckpt, "walk forward", clip, steps=3, seed=2)
    np.testing.assert_array_equal(a.pose_aa, b.pose_aa)
    np.testing.assert_array_equal(a.trans, b.trans)
    assert not np.allclose(a.pose_aa, c.pose_aa)


def test_forecast_keeps_the_first_two_seconds(ckpt, clip):
    out = generate_motion(ckpt, "walk forward", clip, task="forecast", steps=4)
    given = motion_to_features(clip.pose_aa[:240], clip.trans[:240], 30.0, clip.head_pose[:240])
    got = motion_to_features(out.pose_aa, out.trans, 30.0, out.head_pose)
    np.testing.assert_allclose(got.features[:60], given.features[:60], atol=1e-4)
    joints_given = joints_from_feature_rotations(given.features[:60])
    joints_got = joints_from_feature_rotations(got.features[:60])
    assert np.abs(joints_got - joints_given).max() < 1e-3
    assert np.abs(out.trans[:60] - clip.trans[:60]).max() < 1e-3
    assert not np.allclose(got.features[60:], given.features[60:240], atol=1e-2)  # the future is sampled


def test_root_continued_slides_the_future_to_continue_the_past():
    trans = np.zeros((10, 3))
    trans[:4, 0] = np.arange(4) / 30  # the past: 1 m/s along x, pelvis 0.9 m up
    trans[:, 2] = 0.9
    trans[4:, :2] = [[2.0 + k / 15, -1.0] for k in range(6)]  # the future, 2 m off, at 2 m/s
    trans[4:, 2] = 0.8
    out = root_continued(trans, 4)
    np.testing.assert_allclose(out[:4], trans[:4])  # the past is untouched
    np.testing.assert_allclose(out[4, :2], [4 / 30, 0.0], atol=1e-12)  # one past step beyond its last frame
    np.testing.assert_allclose(np.diff(out[4:, :2], axis=0), np.diff(trans[4:, :2], axis=0))  # the path's shape
    np.testing.assert_allclose(out[4:, 2], 0.8)  # and its heights are the model's
    np.testing.assert_allclose(root_continued(trans, 0), trans)  # nothing visible: nothing to continue
    np.testing.assert_allclose(root_continued(trans, 10), trans)


def test_forecast_continues_the_past_root_unless_told_not_to(ckpt, clip):
    out = generate_motion(ckpt, "walk forward", clip, task="forecast", steps=4)
    raw = generate_motion(ckpt, "walk forward", clip, task="forecast", steps=4, continue_root=False)
    step = out.trans[59, :2] - out.trans[56, :2]
    np.testing.assert_allclose(out.trans[60, :2], out.trans[59, :2] + step / 3, atol=1e-5)
    np.testing.assert_allclose(out.trans[60:] - out.trans[60], raw.trans[60:] - raw.trans[60], atol=1e-5)
    np.testing.assert_allclose(out.pose_aa, raw.pose_aa)


def test_errors_say_what_to_do(ckpt, clip):
    with pytest.raises(GenerateError, match=r"--task recon needs --clip CLIP.*use --task gen"):
        generate_motion(ckpt, "walk", None, task="recon")
    with pytest.raises(GenerateError, match=r"--task forecast needs --clip CLIP"):
        generate_motion(ckpt, "walk", None, task="forecast")
    with pytest.raises(GenerateError, match=r"--task recon needs a clip with egocentric frames \(and, best, head "
                                            r"poses\); this clip has no egocentric frames"):
        generate_motion(ckpt, "walk", clip.replace(ego_times_s=None, ego_frames=None, ego_features=None), task="recon")
    assert generate_motion(ckpt, "walk", clip.replace(head_pose=None), task="recon", steps=2).n_frames == min(clip.n_frames, 240)
    with pytest.raises(GenerateError, match=r"needs the clip's first 60 frames"):
        generate_motion(ckpt, "walk", make_clip(n_frames=40), task="forecast")
    for duration in (0.0, -1.0, 8.5, float("nan")):
        with pytest.raises(GenerateError, match=r"--duration must be in \(0, 8\] seconds"):
            generate_motion(ckpt, "walk", None, duration_s=duration)
    with pytest.raises(GenerateError, match=r"--steps must be an integer >= 1, got 0"):
        generate_motion(ckpt, "walk", None, steps=0)


def test_non_finite_model_output_raises(ckpt, monkeypatch):
    class NaNModel(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.w = torch.nn.Parameter(torch.zeros(1))

        def forward(self, x, tau, cond):
            return torch.full_like(x, float("nan"))

    broken = type(ckpt)(**{**ckpt.__dict__, "model": NaNModel()})
    with pytest.raises(NonFiniteOutputError, match="non-finite motion .* nothing was written"):
        generate_motion(broken, None, None, steps=2, duration_s=1.0)


def test_fifty_euler_steps_time(ckpt):
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    timings = {}
    started = time.perf_counter()
    try:
        generate_motion(ckpt, "walk forward", None, steps=50, timings=timings)
    finally:
        torch.set_num_threads(threads)
    print(f"50 Euler steps, 8 s: sampling {timings['sampling_s']:.3f} s, total {time.perf_counter() - started:.3f} s")
    assert timings["sampling_s"] > 0


def test_cli_writes_npz_bvh_and_mp4(setup, tmp_path, capsys):
    from app.cli import main

    _, clip_path, checkpoint = setup
    out, bvh, video = tmp_path / "m.npz", tmp_path / "m.bvh", tmp_path / "m.mp4"
    argv = ["generate", "--prompt", "walk forward", "--checkpoint", str(checkpoint), "--clip", str(clip_path),
            "--task", "forecast", "--steps", "3", "--duration", "3", "--out", str(out), "--bvh", str(bvh),
            "--video", str(video), "--threads", "2", "--sampler", "heun", "--guidance", "1.5"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    for path in (out, bvh, video):
        assert path.is_file() and path.stat().st_size > 0 and str(path) in printed
    assert "heun steps (guidance 1.5) in" in printed
    assert read_clip(out).n_frames == 90
    assert main(["generate", "--prompt", "x", "--checkpoint", str(checkpoint), "--task", "recon", "--out",
                 str(tmp_path / "n.npz")]) == 1
    assert "--task recon needs --clip CLIP" in capsys.readouterr().err
    assert not (tmp_path / "n.npz").exists()
