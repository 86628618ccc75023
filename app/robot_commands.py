"""`egoprimo robot retarget`: an SMPL motion clip -> the G1's joint trajectory (CSV + npz);
`egoprimo robot play`: that trajectory as a video, the robot beside its SMPL source."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from engine.data.clip import read_clip
from engine.data.resample import resample_clip
from engine.skeleton import joints_from_pose


def retarget_command(motion: Path, out: Path) -> int:
    from robot.interactions import contact_interactions
    from robot.retarget import Retargeter
    from robot.robot_csv import write_robot_csv

    clip = resample_clip(read_clip(motion), 30.0)
    joints = joints_from_pose(clip.pose_aa, clip.trans)  # (T, 24, 3) world z-up, m
    interactions = contact_interactions(joints, clip.scene, clip.fps)  # where a hand or foot touches an object
    retargeter = Retargeter(fps=clip.fps)
    started = time.perf_counter()
    robot_motion = retargeter.retarget_clip(joints, clip.fps, interactions=interactions, progress=True)
    elapsed_s = time.perf_counter() - started
    csv_path, npz_path = write_robot_csv(robot_motion, out)
    if interactions:
        told = ", ".join(f"{effector} at {frame / clip.fps:.2f} s" for frame, effector, _ in interactions)
        print(f"interactions kept ({len(interactions)}): {told}")
    print(f"retargeted {clip.n_frames} frames ({clip.n_frames / clip.fps:.2f} s) to the G1 in {elapsed_s:.2f} s "
          f"({clip.n_frames / max(elapsed_s, 1e-9):.0f} frames/s)")
    print(f"robot csv: {csv_path}  (36 columns: root x y z, root quaternion x y z w, 29 joints in URDF order)")
    print(f"robot npz: {npz_path}  (joint names, fps, contacts)")
    print(f"look at it: egoprimo robot play {csv_path} --source {motion} --video {csv_path.with_suffix('.mp4')}")
    return 0


def play_command(csv: Path, video: Path | None, source: Path | None) -> int:
    from robot.robot_csv import read_robot_csv
    from robot.video import render_robot_video

    if video is None:
        print("egoprimo robot play: give --video F.mp4; the live browser view is not built yet "
              "(it comes with `egoprimo` itself)", file=sys.stderr)
        return 2
    motion = read_robot_csv(csv)
    joints, scene = None, None
    if source is not None:
        clip = resample_clip(read_clip(source), motion.fps)
        if clip.n_frames != motion.n_frames:
            print(f"egoprimo robot play: {source} has {clip.n_frames} frames at {motion.fps:g} fps, {csv} has "
                  f"{motion.n_frames}: pass the motion the CSV was retargeted from", file=sys.stderr)
            return 2
        joints = joints_from_pose(clip.pose_aa, clip.trans)
        from app.render import clip_scene

        scene, _ = clip_scene(clip)  # the clip's room and objects: does the robot's foot reach the ball?
    started = time.perf_counter()
    path = render_robot_video(motion, video, reference_joints=joints, scene=scene)
    print(f"rendered {motion.n_frames} frames ({motion.n_frames / motion.fps:.2f} s) in "
          f"{time.perf_counter() - started:.1f} s")
    print(f"video: {path}")
    return 0
