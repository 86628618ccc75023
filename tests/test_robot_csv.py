"""robot.robot_csv: the G1 motion CSV (+ .npz) round trip and its errors."""

from __future__ import annotations

import numpy as np
import pytest

from robot.g1 import JOINT_NAMES
from robot.robot_csv import N_COLUMNS, RobotMotion, RobotMotionFormatError, read_robot_csv, write_robot_csv


def _motion(n: int = 7, seed: int = 0) -> RobotMotion:
    rng = np.random.default_rng(seed)
    quat = rng.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    return RobotMotion(fps=29.97, root_pos=rng.normal(size=(n, 3)), root_quat_wxyz=quat,
                       joint_pos=rng.uniform(-2, 2, size=(n, len(JOINT_NAMES))),
                       contacts=rng.uniform(size=(n, 2)) > 0.5)


def test_round_trip_is_exact_with_36_columns(tmp_path):
    motion = _motion()
    csv_path, npz_path = write_robot_csv(motion, tmp_path / "out" / "walk.csv")
    assert npz_path == tmp_path / "out" / "walk.npz" and npz_path.is_file()
    rows = np.loadtxt(csv_path, delimiter=",")
    assert rows.shape == (motion.n_frames, N_COLUMNS) == (7, 36)
    np.testing.assert_array_equal(rows[:, 3:7], motion.root_quat_wxyz[:, [1, 2, 3, 0]])  # xyzw in the CSV
    back = read_robot_csv(csv_path)
    assert back.fps == motion.fps
    for name in ("root_pos", "root_quat_wxyz", "joint_pos", "contacts"):
        np.testing.assert_array_equal(getattr(back, name), getattr(motion, name))
    with np.load(npz_path) as data:
        assert tuple(data["joint_names"]) == JOINT_NAMES


def test_bare_csv_needs_fps(tmp_path):
    csv_path, npz_path = write_robot_csv(_motion(), tmp_path / "m.csv")
    npz_path.unlink()
    with pytest.raises(RobotMotionFormatError, match="pass fps="):
        read_robot_csv(csv_path)
    back = read_robot_csv(csv_path, fps=50.0)
    assert back.fps == 50.0 and not back.contacts.any()


@pytest.mark.parametrize("edit, words", [
    (lambda cells: cells[:-1], ["line 3", "expected 36", "got 35"]),
    (lambda cells: cells[:5] + ["abc"] + cells[6:], ["line 3", "'abc' is not a number"]),
    (lambda cells: cells[:5] + ["nan"] + cells[6:], ["line 3", "NaN"]),
])
def test_malformed_row_names_its_line(tmp_path, edit, words):
    csv_path, _ = write_robot_csv(_motion(), tmp_path / "m.csv")
    lines = csv_path.read_text().splitlines()
    lines[2] = ",".join(edit(lines[2].split(",")))
    csv_path.write_text("\n".join(lines) + "\n")
    with pytest.raises(RobotMotionFormatError) as info:
        read_robot_csv(csv_path)
    for word in words:
        assert word in str(info.value)
    assert str(csv_path) in str(info.value)


def test_npz_of_another_robot_is_refused(tmp_path):
    csv_path, npz_path = write_robot_csv(_motion(), tmp_path / "m.csv")
    with np.load(npz_path) as data:
        arrays = dict(data)
    arrays["joint_names"] = np.array(list(JOINT_NAMES[::-1]))
    np.savez(npz_path, **arrays)
    with pytest.raises(RobotMotionFormatError, match="joint_names"):
        read_robot_csv(csv_path)
