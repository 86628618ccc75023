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
        print("egoprimo robot play: give --video F.mp4 (the browser view shows the live app, `egoprimo`, and "
              "recorded sessions, `egoprimo replay F.mcap`)", file=sys.stderr)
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


PUSH_START_S, PUSH_DURATION_S = 1.0, 0.2  # `--push N`: N newtons forward at the pelvis over this window
VIDEO_FPS = 30.0


def track_command(motion: Path, headless: bool, video: Path | None, push_n: float | None,
                  free_swings: bool = True) -> int:
    """Retarget a motion, then run it on the simulated G1 under the whole-body controller."""
    import numpy as np

    from engine import rotations as rot
    from robot.tracking import track
    from robot.interactions import contact_interactions
    from robot.retarget import Retargeter, yaw_of
    from robot.robot_csv import RobotMotion
    from robot.sim import SimulatedG1
    from robot.stepping import StepConfig

    clip = resample_clip(read_clip(motion), VIDEO_FPS)
    joints = joints_from_pose(clip.pose_aa, clip.trans)  # (T, 24, 3)
    reference = Retargeter(fps=clip.fps).retarget_clip(joints, clip.fps,
                                                       interactions=contact_interactions(joints, clip.scene, clip.fps))
    if not headless:
        print("egoprimo robot track: runs headless (the browser view shows the live app, `egoprimo`; --video F.mp4 "
              "shows this run)", file=sys.stderr)
    print("controller: placo whole-body dynamics QP, 250 Hz; a reference that walks is followed by stepping "
          "(placo footsteps + walk pattern), otherwise the feet stay planted; kicks are "
          + ("swung on one foot" if free_swings else "walked, their swing left out (--no-free-swings)"))
    sim = SimulatedG1(realtime=False)
    pelvis = sim._mujoco.mj_name2id(sim.model, sim._mujoco.mjtObj.mjOBJ_BODY, "pelvis")
    frames: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def on_tick(s: SimulatedG1, t_s: float) -> None:
        pushing = push_n is not None and PUSH_START_S <= t_s < PUSH_START_S + PUSH_DURATION_S
        s.data.xfrc_applied[pelvis, :3] = (push_n, 0.0, 0.0) if pushing else (0.0, 0.0, 0.0)
        if video is not None and t_s * VIDEO_FPS >= len(frames) - 1e-9:
            state = s.observe()
            frames.append((np.array(state.base_pos_m), np.array(state.base_quat_wxyz), np.array(state.joint_pos_rad)))

    started = time.perf_counter()
    result = track(sim, reference, on_tick=on_tick, progress=True,
                   step_config=StepConfig(free_swings=free_swings))
    elapsed_s = time.perf_counter() - started
    key_cm = 100 * result.keypoint_error_m
    if result.footsteps:
        print(f"stepping: {result.footsteps} footsteps at the robot's own pace ({result.time_s[-1]:.1f} s for the "
              f"reference's {(reference.n_frames - 1) / reference.fps:.1f} s); the pelvis stayed within "
              f"{100 * result.path_error_m:.1f} cm of the reference's path and ended {100 * result.end_error_m:.1f} cm "
              f"and {result.end_yaw_error_deg:.1f} deg from its end; the arms hold the stand pose while stepping")
    if result.swings:
        print(f"free swings: {result.swings} (a kick or a lift swung in single support)")
    print(f"tracked {result.time_s[-1]:.2f} s in {elapsed_s:.1f} s "
          f"(real-time factor {result.real_time_factor:.2f})" + (f", pushed {push_n:g} N forward at the pelvis "
                                                                  f"for {PUSH_DURATION_S:g} s at {PUSH_START_S:g} s"
                                                                  if push_n else ""))
    print(f"tracking error: keypoints {np.median(key_cm):.1f} cm median, {np.percentile(key_cm, 95):.1f} cm p95 "
          f"(robot vs retargeted reference); joints {np.median(result.joint_error_rad):.3f} rad median")
    print(f"foot slip: {100 * result.foot_slip_m:.2f} cm")
    print(f"QP: {result.qp_failures} failed solves ({result.relaxed_solves} relaxed re-solves, {result.pd_fallbacks} "
          f"PD fallbacks), solve time {result.solve_time_median_ms:.2f} ms median")
    for event in result.fall_events:
        print(f"fall: {event}")
    print(f"falls: {result.falls}")
    if video is not None:
        from robot.video import render_robot_video

        n = len(frames)
        done = RobotMotion(fps=VIDEO_FPS, root_pos=np.stack([f[0] for f in frames[:n]]),
                           root_quat_wxyz=np.stack([f[1] for f in frames[:n]]),
                           joint_pos=np.stack([f[2] for f in frames[:n]]), contacts=np.zeros((n, 2), bool))
        # the reference skeleton, moved onto the robot's start (the controller starts from its stand pose)
        yaw = (yaw_of(rot.quat_wxyz_to_matrix(done.root_quat_wxyz[0]))
               - yaw_of(rot.quat_wxyz_to_matrix(reference.root_quat_wxyz[0])))
        R = rot.rotation_about_z(np.array(yaw))
        held = joints[np.minimum(np.arange(n), len(joints) - 1)]  # the reference holds its last frame while the robot walks on
        skeleton = (held - np.r_[reference.root_pos[0, :2], 0.0]) @ R.T + np.r_[done.root_pos[0, :2], 0.0]
        path = render_robot_video(done, video, reference_joints=skeleton, title="simulated, whole-body control")
        print(f"video: {path}")
    return 0

