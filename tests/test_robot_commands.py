"""egoprimo robot retarget: a real clip on disk -> the real placo retargeter -> a 36-column CSV read back."""

import numpy as np
import pytest

from app.cli import EXIT_BAD_INPUT, main
from engine.data.clip import Clip, write_clip
from engine.skeleton import rest_pose_upright
from robot.robot_csv import read_robot_csv


def _motion_clip(path, n_frames: int, raise_right_arm: bool = False):
    """A clip on disk: the upright rest pose, the right arm rising if asked."""
    pose, trans = rest_pose_upright(n_frames)
    pose = pose.copy()
    if raise_right_arm:
        pose[:, 17] = np.linspace(0, -1.0, n_frames)[:, None] * np.array([0, 0, 1.0])
    return write_clip(Clip(fps=30.0, pose_aa=pose.astype(np.float32), trans=trans.astype(np.float32)), path)


def test_retarget_writes_a_36_column_csv_and_its_npz(tmp_path, capsys):
    clip = _motion_clip(tmp_path / "m.npz", 20, raise_right_arm=True)
    out = tmp_path / "robot.csv"
    assert main(["robot", "retarget", str(clip), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert str(out) in printed and str(out.with_suffix(".npz")) in printed and "frames/s" in printed
    rows = np.loadtxt(out, delimiter=",")
    assert rows.shape == (20, 36) and np.isfinite(rows).all()
    motion = read_robot_csv(out)
    assert motion.fps == 30.0 and motion.joint_pos.shape == (20, 29)
    assert motion.root_pos[:, 2].min() > 0.5  # the pelvis stands


def test_retarget_refuses_a_malformed_clip_in_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a clip")
    assert main(["robot", "retarget", str(bad), "--out", str(tmp_path / "r.csv")]) == EXIT_BAD_INPUT
    assert "egoprimo robot retarget:" in capsys.readouterr().err
    assert not (tmp_path / "r.csv").exists()


def _orange_and_grey_pixels(frame_bgr):
    b, g, r = (frame_bgr[..., i].astype(int) for i in range(3))
    orange = (r > 180) & (g > 60) & (g < 190) & (b < 90)
    grey = (abs(r - g) < 12) & (abs(g - b) < 12) & (r > 90) & (r < 230)
    return int(orange.sum()), int(grey.sum())


def test_play_renders_the_robot_beside_its_source_skeleton(tmp_path, capsys):
    import cv2

    clip = _motion_clip(tmp_path / "m.npz", 12)
    csv = tmp_path / "robot.csv"
    assert main(["robot", "retarget", str(clip), "--out", str(csv)]) == 0
    assert f"egoprimo robot play {csv} --source {clip}" in capsys.readouterr().out
    video = tmp_path / "robot.mp4"
    assert main(["robot", "play", str(csv), "--source", str(clip), "--video", str(video)]) == 0
    assert str(video) in capsys.readouterr().out
    cap = cv2.VideoCapture(str(video))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    assert len(frames) == 12 and frames[0].shape == (480, 640, 3)
    orange, grey = _orange_and_grey_pixels(frames[-1][:448])
    assert orange > 300, "the SMPL skeleton is not drawn"
    assert grey > 2000, "the robot is not drawn"
    # the skeleton stands to the robot's left, which the camera in front sees on the image's right
    b, g, r = (frames[-1][:448, :, i].astype(int) for i in range(3))
    cols = np.nonzero(((r > 180) & (g > 60) & (g < 190) & (b < 90)).any(axis=0))[0]
    assert cols.mean() > 320


def test_play_refuses_a_source_that_is_not_the_csvs(tmp_path, capsys):
    clip = _motion_clip(tmp_path / "m.npz", 12)
    other = _motion_clip(tmp_path / "other.npz", 8)
    csv = tmp_path / "robot.csv"
    assert main(["robot", "retarget", str(clip), "--out", str(csv)]) == 0
    capsys.readouterr()
    assert main(["robot", "play", str(csv), "--source", str(other), "--video", str(tmp_path / "v.mp4")]) == 2
    assert "has 8 frames" in capsys.readouterr().err and not (tmp_path / "v.mp4").exists()


def test_track_runs_the_controller_and_reports_falls(tmp_path, capsys):
    import cv2

    clip = _motion_clip(tmp_path / "m.npz", 30, raise_right_arm=True)
    video = tmp_path / "track.mp4"
    assert main(["robot", "track", str(clip), "--headless", "--push", "20", "--video", str(video)]) == 0
    out = capsys.readouterr().out
    assert "falls: 0" in out and "tracking error: keypoints" in out and "real-time factor" in out
    assert "pushed 20 N forward" in out and f"video: {video}" in out
    cap = cv2.VideoCapture(str(video))
    n = 0
    while cap.read()[0]:
        n += 1
    assert n == 30


@pytest.mark.slow
def test_track_swings_a_synthetic_kick_on_one_foot(tmp_path, capsys):
    """A kick of the synthetic world (the right foot, the ball 0.7 m ahead) on disk, tracked:
    the approach walked, the kick swung on one foot (its path fitted into the envelope the
    robot holds), and no fall."""
    from engine.synth.world import synthesize_clip

    clip = write_clip(synthesize_clip(0, 1, skills=("kick_ball",), streams="full").clip, tmp_path / "kick.npz")
    assert main(["robot", "track", str(clip), "--headless"]) == 0
    out = capsys.readouterr().out
    assert "kicks are swung on one foot" in out and "free swings: 1" in out
    assert "falls: 0" in out and " 0 PD fallbacks" in out
    steps = int(out.split("stepping: ")[1].split(" footsteps")[0])
    assert steps >= 4
