"""app/sources.py: parsing --source, clips, recorded sessions and video files replayed on
the session clock into the real egocentric buffer, and mimic mode reconstructing a
synthetic wearer from a replayed clip (real model, real encoder, real files)."""

import time

import cv2
import numpy as np
import pytest

from app.recording import SessionRecorder
from app.sources import SourceError, SourceFeeder, open_source, parse_source, square
from engine import skeleton as sk
from engine.checkpoint import load_checkpoint, shipped_checkpoint_dir
from engine.data.clip import write_clip
from engine.model_process import InProcessModel
from engine.streaming import EgoBuffer, StreamConfig, StreamingEngine
from engine.synth.world import synthesize_clip


@pytest.fixture(scope="module")
def model():
    return InProcessModel(load_checkpoint(shipped_checkpoint_dir()))


@pytest.fixture(scope="module")
def synth_clip():  # a synthetic wearer who squats, then walks 1.2 m (seen through the head camera)
    return synthesize_clip(0, 6, skills=("squat", "walk_forward"), streams="full").clip


class ManualClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t

    def run_to(self, t_s, feeder, step_s=0.05):
        while self.t < t_s:  # about twice real time: the encoder keeps up
            self.t = min(t_s, self.t + step_s)
            time.sleep(0.025)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and feeder.last_pushed_s < t_s - 0.11:
            time.sleep(0.01)


def test_parse_source_forms_and_errors(tmp_path):
    (tmp_path / "c.npz").write_bytes(b"x")
    (tmp_path / "s.mcap").write_bytes(b"x")
    (tmp_path / "v.mp4").write_bytes(b"x")
    (tmp_path / "m.txt").write_bytes(b"x")
    assert parse_source("sim").kind == "sim"
    assert parse_source(f"replay:{tmp_path / 'c.npz'}").kind == "clip"
    assert parse_source(f"replay:{tmp_path / 's.mcap'}").kind == "recording"
    assert parse_source(f"video:{tmp_path / 'v.mp4'}").kind == "video"
    assert parse_source("webcam").target == "0" and str(parse_source("webcam:2")) == "webcam:2"
    with pytest.raises(SourceError, match="no file at"):
        parse_source(f"replay:{tmp_path / 'missing.npz'}")
    with pytest.raises(SourceError, match=r"replay takes a clip \(.npz\) or a recorded session \(.mcap\), got .txt"):
        parse_source(f"replay:{tmp_path / 'm.txt'}")
    assert parse_source("zenoh").kind == "zenoh" and str(parse_source("zenoh")) == "zenoh"
    with pytest.raises(SourceError, match="unknown source 'camera'"):
        parse_source("camera")
    with pytest.raises(SourceError, match="webcam:N with N a camera number"):
        parse_source("webcam:front")
    with pytest.raises(SourceError, match="not a video OpenCV can read"):
        open_source(parse_source(f"video:{tmp_path / 'v.mp4'}"))
    with pytest.raises(SourceError, match="c.npz"):
        open_source(parse_source(f"replay:{tmp_path / 'c.npz'}"))


def test_a_clip_replays_on_the_clock_with_its_head_poses_and_loops(tmp_path, model, synth_clip):
    path = write_clip(synth_clip, tmp_path / "clip.npz")
    stream = open_source(parse_source(f"replay:{path}"))
    assert stream.has_head_pose and stream.duration_s == pytest.approx(8.0, abs=0.05)
    model.encode_image(np.zeros((128, 128, 3), np.uint8))  # the encoder loaded before the clock runs
    # room for every frame: on a busy machine the encoder falls behind twice real time, and what this test
    # checks is the replay's clock, not the buffer's drop policy (test_streaming checks that)
    buffer = EgoBuffer(20.0, model.encode_image, max_pending=256)
    clock = ManualClock()
    seen = []
    feeder = SourceFeeder(stream, buffer, clock, on_frame=lambda t, image, pose: seen.append((t, pose)))
    feeder.start()
    try:
        clock.run_to(3.0, feeder)
        assert buffer.wait_idle(60)
        times, feats = buffer.frames_between(0.0, 3.0)
        assert buffer.dropped == 0 and 29 <= len(times) <= 31 and feats.shape[1] == 1280  # 10 fps, on the clock, never ahead of it
        assert max(t for t, _ in seen) <= 3.0 + 1e-9
        heads = buffer.heads_at(np.array([1.0, 2.0]))
        assert np.allclose(heads, synth_clip.head_pose[[30, 60]], atol=1e-6)  # the clip's own head poses
        clock.run_to(8.5, feeder)
        assert feeder.passes == 1 and buffer.wait_idle(60)
        later, _ = buffer.frames_between(8.0, 8.5)
        assert len(later) >= 4  # the loop's second pass goes on
    finally:
        feeder.close()
        buffer.close()


def test_a_video_file_replays_at_10_fps_squared_without_head_poses(tmp_path):
    path = tmp_path / "walk.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (320, 240))
    assert writer.isOpened()
    for k in range(60):  # 2 s: a bar moving across a grey room
        frame = np.full((240, 320, 3), 90, np.uint8)
        frame[:, 4 * k:4 * k + 20] = (0, 200, 255)
        writer.write(frame)
    writer.release()
    stream = open_source(parse_source(f"video:{path}"), size_px=128)
    assert not stream.has_head_pose and stream.duration_s == pytest.approx(2.0, abs=0.05)
    frames = list(stream.frames())
    assert 19 <= len(frames) <= 21
    assert frames[0][1].shape == (128, 128, 3) and frames[0][1].dtype == np.uint8
    assert np.allclose(np.diff([t for t, _ in frames]), 0.1, atol=0.034)
    assert len(list(stream.frames())) == len(frames)  # a second pass (the loop) reads it again
    stream.close()


def test_a_recorded_session_replays_its_frames_and_poses(tmp_path):
    path = tmp_path / "s.mcap"
    recorder = SessionRecorder(path)
    for k in range(12):
        image = np.zeros((128, 128, 3), np.uint8)
        image[:, : 10 * k] = 255
        recorder.ego_frame(0.5 + k / 10, image, np.array([k * 0.1, 0, 1.5, 1, 0, 0, 0.0]))
    recorder.close()
    stream = open_source(parse_source(f"replay:{path}"))
    frames = list(stream.frames())
    assert len(frames) == 12 and frames[0][0] == pytest.approx(0.0) and frames[-1][0] == pytest.approx(1.1)
    assert frames[5][1][:, :45].mean() > 200 and frames[5][1][:, 60:].mean() < 30  # the JPEG round trip
    assert stream.has_head_pose and np.allclose(stream.head_poses[3], [0.3, 0, 1.5, 1, 0, 0, 0])


def test_square_crops_the_centre():
    image = np.zeros((100, 200, 3), np.uint8)
    image[:, 50:150] = 255
    assert square(image, 100).min() == 255


def test_mimic_follows_the_wearer_of_a_replayed_clip(tmp_path, model, synth_clip):
    """The engine in mimic mode, fed a synthetic wearer who squats and walks: each plan's
    shown past is the reconstruction; where its pelvis is (world, m) is compared with
    the wearer's and with a body that stayed where the wearer started."""
    path = write_clip(synth_clip, tmp_path / "clip.npz")
    engine = StreamingEngine(model, StreamConfig(replan_every_s=1.0), mode="mimic")
    clock = ManualClock()
    feeder = SourceFeeder(open_source(parse_source(f"replay:{path}")), engine.ego, clock)
    truth = sk.joints_from_pose(synth_clip.pose_aa, synth_clip.trans)  # (240, 24, 3) world
    plans = []
    engine.plan_listeners.append(plans.append)
    try:
        model.encode_image(np.zeros((128, 128, 3), np.uint8))
        engine.start(0.0)
        feeder.start()
        t = 0.0
        while t < 7.5:
            t += 1 / 30
            clock.t = t
            before = engine.status().replans
            engine.advance(t)
            if engine.replan_due:
                engine.wait_for_plan(before, timeout_s=30)
            time.sleep(0.01)
        errors, stayed = [], []
        for plan in plans:
            k0 = int(round(plan.start_s * 30))
            if plan.task == "mimic" and k0 + 60 <= len(truth):
                true_xy = truth[k0:k0 + 60, 0, :2]
                errors.append(float(np.linalg.norm(plan.joints[:60, 0, :2] - true_xy, axis=-1).mean()))
                stayed.append(float(np.linalg.norm(truth[0, 0, :2] - true_xy, axis=-1).mean()))
        assert len(errors) >= 4, ([p.task for p in plans], engine.status())
        print("mimic pelvis error (m):", np.round(errors, 3), "staying put:", np.round(stayed, 3))
        assert max(stayed) > 0.8  # the wearer did walk away
        # the shipped small model's reconstruction places the body within ~0.15 m while the
        # wearer squats, and lags 0.4-0.7 m behind a walk (its root drifts: issue 4); it follows
        assert errors[0] < 0.15 and np.mean(errors) < 0.6 * np.mean(stayed)
        assert engine.status().errors == 0, engine.status().last_error
    finally:
        feeder.close()
        engine.close()
