"""`egoprimo robot retarget`: an SMPL motion clip -> the G1's joint trajectory (CSV + npz)."""

from __future__ import annotations

import time
from pathlib import Path

from engine.data.clip import read_clip
from engine.data.resample import resample_clip
from engine.skeleton import joints_from_pose


def retarget_command(motion: Path, out: Path) -> int:
    from robot.retarget import Retargeter
    from robot.robot_csv import write_robot_csv

    clip = resample_clip(read_clip(motion), 30.0)
    joints = joints_from_pose(clip.pose_aa, clip.trans)  # (T, 24, 3) world z-up, m
    retargeter = Retargeter(fps=clip.fps)
    started = time.perf_counter()
    robot_motion = retargeter.retarget_clip(joints, clip.fps, progress=True)
    elapsed_s = time.perf_counter() - started
    csv_path, npz_path = write_robot_csv(robot_motion, out)
    print(f"retargeted {clip.n_frames} frames ({clip.n_frames / clip.fps:.2f} s) to the G1 in {elapsed_s:.2f} s "
          f"({clip.n_frames / max(elapsed_s, 1e-9):.0f} frames/s)")
    print(f"robot csv: {csv_path}  (36 columns: root x y z, root quaternion x y z w, 29 joints in URDF order)")
    print(f"robot npz: {npz_path}  (joint names, fps, contacts)")
    return 0
