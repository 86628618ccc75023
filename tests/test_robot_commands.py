"""egoprimo robot retarget: a real clip on disk -> the real placo retargeter -> a 36-column CSV read back."""

import numpy as np

from app.cli import EXIT_BAD_INPUT, main
from engine.data.clip import Clip, write_clip
from engine.skeleton import rest_pose_upright
from robot.robot_csv import read_robot_csv


def test_retarget_writes_a_36_column_csv_and_its_npz(tmp_path, capsys):
    pose, trans = rest_pose_upright(20)
    pose = pose.copy()
    pose[:, 17] = np.linspace(0, -1.0, 20)[:, None] * np.array([0, 0, 1.0])  # the right arm rises
    clip = write_clip(Clip(fps=30.0, pose_aa=pose.astype(np.float32), trans=trans.astype(np.float32)),
                      tmp_path / "m.npz")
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
