"""A retargeted G1 motion (`RobotMotion`) and its files: a CSV and an .npz beside it.

The CSV is the format other G1 tools read (one row a frame, no header, 36 columns):

    root x y z (m, world, z up) | root quaternion x y z w | 29 joint angles (rad, JOINT_NAMES order)

Note the CSV's quaternion order, xyzw (as Pinocchio and the Unitree/GMR tools write it);
`RobotMotion` keeps wxyz like the rest of the project. Numbers are written with 17
significant digits, so a float64 round trip is exact.

Beside `motion.csv`, `motion.npz` holds what the CSV cannot: `format`, `joint_names`,
`fps`, `root_pos`, `root_quat_wxyz`, `joint_pos` and the per-frame foot `contacts`
(T, 2) (left, right).

    write_robot_csv(motion, "out/walk.csv")           # out/walk.csv + out/walk.npz
    motion = read_robot_csv("out/walk.csv")           # fps and contacts from the .npz
    motion = read_robot_csv("other.csv", fps=30.0)    # a bare CSV: say its fps
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from engine.errors import FileFormatError
from robot.g1 import JOINT_NAMES

ROBOT_MOTION_FORMAT = "egoprimo-g1-motion-v1"
N_JOINTS = len(JOINT_NAMES)
N_COLUMNS = 3 + 4 + N_JOINTS  # 36
CSV_FLOAT_FORMAT = "%.17g"  # enough digits for an exact float64 round trip


class RobotMotionFormatError(FileFormatError):
    """A G1 motion CSV/npz is malformed; names the file and the line or field."""


@dataclass(frozen=True)
class RobotMotion:
    """A G1 motion: world frame, z up, meters, radians.

    root_pos: (T, 3) pelvis position; root_quat_wxyz: (T, 4) pelvis orientation;
    joint_pos: (T, 29) joint angles in JOINT_NAMES (URDF) order; contacts: (T, 2) bool,
    (left, right) foot pinned to the floor in that frame."""

    fps: float
    root_pos: np.ndarray  # (T, 3)
    root_quat_wxyz: np.ndarray  # (T, 4)
    joint_pos: np.ndarray  # (T, 29)
    contacts: np.ndarray  # (T, 2) bool

    def __post_init__(self):
        n = len(self.root_pos)
        expected = {"root_pos": (n, 3), "root_quat_wxyz": (n, 4), "joint_pos": (n, N_JOINTS), "contacts": (n, 2)}
        for name, shape in expected.items():
            if np.shape(getattr(self, name)) != shape:
                raise ValueError(f"RobotMotion.{name} must be {shape} for {n} frames, got {np.shape(getattr(self, name))}")
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"RobotMotion.fps must be a positive number, got {self.fps}")

    @property
    def n_frames(self) -> int:
        return len(self.root_pos)


def motion_to_rows(motion: RobotMotion) -> np.ndarray:
    """(T, 36) CSV rows: root xyz, root quaternion xyzw, 29 joint angles."""
    quat_xyzw = np.asarray(motion.root_quat_wxyz, np.float64)[:, [1, 2, 3, 0]]
    return np.concatenate([np.asarray(motion.root_pos, np.float64), quat_xyzw,
                           np.asarray(motion.joint_pos, np.float64)], axis=1)


def write_robot_csv(motion: RobotMotion, path: str | Path) -> tuple[Path, Path]:
    """Write `path` (the CSV) and `path.with_suffix('.npz')`; returns both paths."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, motion_to_rows(motion), fmt=CSV_FLOAT_FORMAT, delimiter=",")
    npz_path = path.with_suffix(".npz")
    np.savez(npz_path, format=np.array(ROBOT_MOTION_FORMAT), joint_names=np.array(JOINT_NAMES),
             fps=np.array(float(motion.fps)), root_pos=np.asarray(motion.root_pos, np.float64),
             root_quat_wxyz=np.asarray(motion.root_quat_wxyz, np.float64),
             joint_pos=np.asarray(motion.joint_pos, np.float64), contacts=np.asarray(motion.contacts, bool))
    return path, npz_path


def _read_rows(path: Path) -> np.ndarray:
    """(T, 36) float64 rows of the CSV; RobotMotionFormatError naming the first bad line."""
    if not path.is_file():
        raise RobotMotionFormatError(path, "file", "no such file: write it with robot.robot_csv.write_robot_csv")
    rows = []
    for line_no, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        cells = line.split(",")
        if len(cells) != N_COLUMNS:
            raise RobotMotionFormatError(path, f"line {line_no}", f"expected {N_COLUMNS} comma-separated numbers "
                                         f"(root xyz, quat xyzw, {N_JOINTS} joints), got {len(cells)}")
        try:
            values = [float(cell) for cell in cells]
        except ValueError:
            bad = next(c for c in cells if not _is_float(c))
            raise RobotMotionFormatError(path, f"line {line_no}", f"{bad.strip()!r} is not a number") from None
        if not np.all(np.isfinite(values)):
            raise RobotMotionFormatError(path, f"line {line_no}", "holds a NaN or infinite value")
        rows.append(values)
    if not rows:
        raise RobotMotionFormatError(path, "file", "holds no rows")
    return np.array(rows, np.float64)


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def read_robot_csv(path: str | Path, fps: float | None = None) -> RobotMotion:
    """Read a G1 motion CSV (and its .npz, if there is one).

    fps: used when there is no .npz beside the CSV (then contacts read as all False).
    The CSV is the source of the arrays; the .npz gives fps, contacts and is checked
    to hold this robot's joint names."""
    path = Path(path)
    rows = _read_rows(path)  # (T, 36)
    contacts = np.zeros((len(rows), 2), bool)
    npz_path = path.with_suffix(".npz")
    if npz_path.is_file():
        with np.load(npz_path, allow_pickle=False) as data:
            names = tuple(str(n) for n in data["joint_names"]) if "joint_names" in data else JOINT_NAMES
            if names != JOINT_NAMES:
                raise RobotMotionFormatError(npz_path, "joint_names", f"expected the G1's {N_JOINTS} joints in "
                                             f"URDF order {JOINT_NAMES[:2]}..., got {names[:2]}... ({len(names)})")
            if "fps" not in data:
                raise RobotMotionFormatError(npz_path, "fps", "missing")
            fps = float(data["fps"])
            if "contacts" in data:
                contacts = np.asarray(data["contacts"], bool)
                if contacts.shape != (len(rows), 2):
                    raise RobotMotionFormatError(npz_path, "contacts", f"expected ({len(rows)}, 2) for the CSV's "
                                                 f"{len(rows)} rows, got {contacts.shape}")
    if fps is None:
        raise RobotMotionFormatError(path, "fps", f"no {npz_path.name} beside the CSV: pass fps=")
    quat_wxyz = rows[:, [6, 3, 4, 5]]
    return RobotMotion(fps=float(fps), root_pos=rows[:, 0:3], root_quat_wxyz=quat_wxyz, joint_pos=rows[:, 7:],
                       contacts=contacts)
