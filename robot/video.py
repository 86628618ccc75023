"""A G1 motion as a video for people: the robot (its URDF meshes, posed kinematically
from a RobotMotion, no physics) beside the SMPL skeleton it was retargeted from, so
a person can judge the retargeting (`egoprimo robot play --video`) or the tracking
(`egoprimo robot track --video`). Offscreen MuJoCo (MUJOCO_GL=egl), no screen needed.

The reference skeleton is drawn as capsules added to MuJoCo's scene, moved
REFERENCE_OFFSET_M to the robot's left (along the left axis of the motion's first
heading), so neither hides the other; a follow camera looks at both from the front.

    render_robot_video(motion, "walk.mp4", reference_joints=joints)   # joints (T, 24, 3)
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np

from engine import rotations as rot
from engine import skeleton as sk
from engine.scene import Scene
from robot.retarget import yaw_of
from robot.robot_csv import RobotMotion

REFERENCE_OFFSET_M = 1.0  # the skeleton stands this far to the robot's left
BONE_RADIUS_M = 0.025
JOINT_RADIUS_M = 0.035
BONE_RGBA = (1.0, 0.55, 0.1, 1.0)  # orange, unlike anything on the robot
CAMERA_DISTANCE_M = 3.6
CAMERA_ELEVATION_DEG = -12.0
CAMERA_SMOOTHING = 0.1  # per frame, of the follow camera's look-at point toward its target
CAPTION_H = 32  # px
FONT = cv2.FONT_HERSHEY_SIMPLEX


def _add_bones(scene, joints_m: np.ndarray, mujoco) -> None:
    """Append the 22 body joints (spheres) and their bones (capsules) to an mjvScene."""
    def add(kind, size, pos=None, ends=None):
        if scene.ngeom >= scene.maxgeom:
            return
        geom = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(geom, kind, np.zeros(3), np.zeros(3), np.eye(3).ravel(), np.array(BONE_RGBA, np.float32))
        if ends is None:
            geom.size[:] = (size, size, size)
            geom.pos[:] = pos
        else:
            mujoco.mjv_connector(geom, kind, size, ends[0], ends[1])
        scene.ngeom += 1

    for j in range(sk.NUM_BODY_JOINTS):
        add(mujoco.mjtGeom.mjGEOM_SPHERE, JOINT_RADIUS_M, pos=joints_m[j])
        parent = sk.PARENTS[j]
        if parent >= 0:
            add(mujoco.mjtGeom.mjGEOM_CAPSULE, BONE_RADIUS_M, ends=(joints_m[parent], joints_m[j]))


def _room_for_camera(scene: Scene, root_pos_m: np.ndarray) -> Scene:
    """The scene in a room large enough that the follow camera stays inside its walls."""
    points = np.concatenate([np.asarray(root_pos_m)[:, :2]] + [np.asarray(o.pos)[None, :2] for o in scene.objects])
    lo, hi = points.min(0), points.max(0)
    size = np.maximum(np.asarray(scene.room.size_m), hi - lo + 2 * (CAMERA_DISTANCE_M + REFERENCE_OFFSET_M + 1.0))
    room = dataclasses.replace(scene.room, size_m=tuple(map(float, size)), center_xy=tuple(map(float, (lo + hi) / 2)))
    return dataclasses.replace(scene, room=room)


def _caption(width: int, text: str) -> np.ndarray:
    bar = np.full((CAPTION_H, width, 3), 32, np.uint8)
    cv2.putText(bar, text, (8, 22), FONT, 0.5, (235, 235, 235), 1, cv2.LINE_AA)
    return bar


def render_robot_video(motion: RobotMotion, path: str | Path, reference_joints: np.ndarray | None = None,
                       scene: Scene | None = None, width: int = 640, height: int = 480,
                       title: str = "kinematic playback (no physics)") -> Path:
    """Write an mp4 of `motion` at its frame rate, width x height px; returns the path.

    reference_joints: (T, 24, 3) world m, z up, the SMPL joints the motion came from
    (same frame count), drawn beside the robot; None: the robot alone."""
    from robot.g1 import BASE_JOINT, build_g1_model, import_mujoco, joint_qpos_indices

    mujoco = import_mujoco()
    T = motion.n_frames
    if reference_joints is not None and np.shape(reference_joints)[:2] != (T, sk.NUM_JOINTS):
        raise ValueError(f"reference_joints must be ({T}, {sk.NUM_JOINTS}, 3) for the motion's {T} frames, "
                         f"got {np.shape(reference_joints)}")
    if width < 160 or height < 120 + CAPTION_H:
        raise ValueError(f"render_robot_video: {width}x{height} px is too small (at least 160x{120 + CAPTION_H})")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    view_h = height - CAPTION_H
    model = build_g1_model(_room_for_camera(scene or Scene(), motion.root_pos), offscreen_size=(width, view_h))
    data = mujoco.MjData(model)
    base = int(model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, BASE_JOINT)])
    joint_idx = joint_qpos_indices(model)
    heading = yaw_of(rot.quat_wxyz_to_matrix(np.asarray(motion.root_quat_wxyz[0], float)))
    left = np.array([-np.sin(heading), np.cos(heading), 0.0])
    offset = REFERENCE_OFFSET_M * left
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.distance, camera.elevation = CAMERA_DISTANCE_M, CAMERA_ELEVATION_DEG
    camera.azimuth = float(np.degrees(heading)) + 180.0  # in front of the robot, looking back at it
    lookat = None
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(motion.fps), (width, height))
    if not writer.isOpened():
        raise RuntimeError(f"OpenCV cannot write video {path} (mp4v codec unavailable)")
    renderer = mujoco.Renderer(model, height=view_h, width=width)
    try:
        for t in range(T):
            data.qpos[:] = model.key_qpos[0]
            data.qpos[base:base + 3] = motion.root_pos[t]
            data.qpos[base + 3:base + 7] = motion.root_quat_wxyz[t]
            data.qpos[joint_idx] = motion.joint_pos[t]
            mujoco.mj_forward(model, data)
            target = np.asarray(motion.root_pos[t], float) + (0.5 * offset if reference_joints is not None else 0.0)
            target[2] = 0.8
            lookat = target if lookat is None else lookat + CAMERA_SMOOTHING * (target - lookat)
            camera.lookat[:] = lookat
            renderer.update_scene(data, camera=camera)
            if reference_joints is not None:
                _add_bones(renderer.scene, np.asarray(reference_joints[t], float) + offset, mujoco)
            view = np.ascontiguousarray(renderer.render()[:, :, ::-1])
            label = "G1 (grey)  |  SMPL reference (orange)" if reference_joints is not None else "G1"
            caption = f"{t / motion.fps:5.2f} s  {title}  {label}"
            writer.write(np.concatenate([view, _caption(width, caption)]))
    finally:
        renderer.close()
        writer.release()
    return path
