"""Robot references: what the whole-body controller is asked to follow, frame by frame.

- `ReferenceFrame`: one instant of a reference (joint angles and rates, the CoM's offset
  from the reference's start, the torso's orientation, the feet in support), in the
  simulator's world.
- `ReferenceSource`: anything that gives ReferenceFrames by time (robot.follower follows
  one). `RobotReference` is one for a whole RobotMotion known in advance (`robot track`):
  the motion moved onto the robot's start, with its CoM, torso, soles and keypoints by
  forward kinematics (placo), and the soles and contacts a walk is planned from.
  robot.live's `OnlineReference` is one for the live app's streamed SMPL joints.
- `stand_motion`, `walk_motion`: simple RobotMotions (standing still; a straight walk
  then a turn) for benchmarks and tests.

    ref = RobotReference(motion, R_world_pelvis0, p_world_pelvis0)
    frame = ref.frame(1.5)                  # 1.5 s into the motion
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from engine import rotations as rot
from robot import g1
from robot.control import KEYPOINT_FRAMES, SOLE_FRAMES, load_g1_placo_with_soles
from robot.retarget import yaw_of
from robot.robot_csv import RobotMotion
from robot.sim import SimulatedG1


@dataclass(frozen=True)
class ReferenceFrame:
    """One instant of a reference, in the simulator's world."""

    q_rad: np.ndarray  # (29,) joint angles, JOINT_NAMES order
    qd_rad_s: np.ndarray  # (29,) their rates
    com_offset_m: np.ndarray  # (3,) the reference's CoM minus its CoM at the start
    R_world_torso: np.ndarray  # (3, 3) torso_link orientation
    contacts: tuple[bool, bool]  # (left, right) feet in support


class ReferenceSource(Protocol):
    """What ReferenceFollower follows: frames by time since the follower started it, and,
    for a reference whose feet can be stepped, its soles. `soles` (T, 2, 4, 4) left and
    right sole poses, `contacts` (T, 2), `fps`: None / a rate where the source has no
    footwork (the feet stay planted)."""

    soles: np.ndarray | None
    contacts: np.ndarray | None
    fps: float

    def frame(self, t_s: float) -> ReferenceFrame: ...

    def steps(self) -> bool: ...


class RobotReference:
    """A RobotMotion as per-frame controller references, moved onto the robot's start
    (yaw and xy of the first pelvis), with the reference CoM, torso, soles and keypoints by
    FK. What `ReferenceFollower` follows (as a `ReferenceSource`) and `track` measures against."""

    def __init__(self, motion: RobotMotion, R_world_pelvis0: np.ndarray, p_world_pelvis0: np.ndarray):
        robot = load_g1_placo_with_soles()
        q_idx = np.array([robot.get_joint_offset(n) for n in g1.JOINT_NAMES])
        quats = np.asarray(motion.root_quat_wxyz, float)
        R_ref0 = np.asarray(rot.quat_wxyz_to_matrix(quats[0]))
        R_align = rot.rotation_about_z(yaw_of(R_world_pelvis0) - yaw_of(R_ref0))  # reference world -> sim world
        root = np.asarray(motion.root_pos, float)
        n = motion.n_frames
        self.fps = float(motion.fps)
        self.joint_pos = np.asarray(motion.joint_pos, float)  # (T, 29)
        self.joint_vel = np.gradient(self.joint_pos, axis=0) * self.fps if n > 1 else np.zeros_like(self.joint_pos)
        self.contacts = np.asarray(motion.contacts, bool)  # (T, 2)
        self.com = np.zeros((n, 3))
        self.R_world_torso = np.zeros((n, 3, 3))
        self.keypoints = np.zeros((n, len(KEYPOINT_FRAMES), 3))
        self.soles = np.zeros((n, 2, 4, 4))  # (left, right) sole-centre poses
        self.pelvis = np.zeros((n, 3))
        for k in range(n):
            q = robot.state.q.copy()
            q[0:3] = R_align @ (root[k] - root[0]) + np.array([p_world_pelvis0[0], p_world_pelvis0[1], root[0, 2]])
            w, x, y, z = rot.matrix_to_quat_wxyz(R_align @ np.asarray(rot.quat_wxyz_to_matrix(quats[k])))
            q[3:7] = (x, y, z, w)
            self.pelvis[k] = q[0:3]
            q[q_idx] = self.joint_pos[k]
            robot.state.q = q
            robot.update_kinematics()
            self.com[k] = robot.com_world()
            self.R_world_torso[k] = robot.get_T_world_frame("torso_link")[:3, :3]
            self.keypoints[k] = [robot.get_T_world_frame(f)[:3, 3] for f in KEYPOINT_FRAMES]
            self.soles[k] = [robot.get_T_world_frame(f) for f in SOLE_FRAMES]
        self.duration_s = (n - 1) / self.fps

    def steps(self, min_move_m: float = 0.05, min_turn_rad: float = math.radians(10.0)) -> bool:
        """Whether the reference walks: a sole ends up min_move_m away or min_turn_rad turned."""
        moves = np.linalg.norm(self.soles[-1, :, :2, 3] - self.soles[0, :, :2, 3], axis=-1)
        turns = [abs(yaw_of(self.soles[-1, i, :3, :3].T @ self.soles[0, i, :3, :3])) for i in range(2)]
        return bool(moves.max() >= min_move_m or max(turns) >= min_turn_rad)

    def at(self, t_s: float) -> tuple[int, float]:
        """(frame index, fraction to the next) at time t_s (clamped to the motion)."""
        u = min(max(t_s * self.fps, 0.0), len(self.joint_pos) - 1.0)
        k = min(int(u), len(self.joint_pos) - 2) if len(self.joint_pos) > 1 else 0
        return k, (u - k) if len(self.joint_pos) > 1 else 0.0

    def lerp(self, array: np.ndarray, t_s: float) -> np.ndarray:
        k, a = self.at(t_s)
        return array[k] if len(array) == 1 else (1 - a) * array[k] + a * array[k + 1]

    def frame(self, t_s: float) -> ReferenceFrame:
        """The reference at t_s (s since its start; clamped to the motion)."""
        k, _ = self.at(t_s)
        return ReferenceFrame(q_rad=self.lerp(self.joint_pos, t_s), qd_rad_s=self.lerp(self.joint_vel, t_s),
                              com_offset_m=self.lerp(self.com, t_s) - self.com[0],
                              R_world_torso=self.R_world_torso[k], contacts=tuple(bool(c) for c in self.contacts[k]))


def blend_rotation(R_a: np.ndarray, R_b: np.ndarray, alpha: float) -> np.ndarray:
    """R_a turned toward R_b by the fraction alpha of the relative rotation."""
    if alpha >= 1.0:
        return R_b
    axis_angle = np.asarray(rot.matrix_to_axis_angle(R_a.T @ R_b))
    return R_a @ np.asarray(rot.axis_angle_to_matrix(alpha * axis_angle))


def stand_motion(sim: SimulatedG1, duration_s: float, fps: float = 50.0) -> RobotMotion:
    """The `stand` keyframe held for duration_s, as a RobotMotion (both feet planted)."""
    n = max(2, int(round(duration_s * fps)) + 1)
    sim.reset()
    state = sim.observe()
    return RobotMotion(fps=fps, root_pos=np.repeat(state.base_pos_m[None], n, 0),
                       root_quat_wxyz=np.repeat(state.base_quat_wxyz[None], n, 0),
                       joint_pos=np.repeat(sim.stand_joint_pos_rad[None], n, 0), contacts=np.ones((n, 2), bool))


def walk_motion(sim: SimulatedG1, forward_m: float, turn_deg: float, walk_s: float = 8.0, turn_s: float = 4.0,
                fps: float = 50.0) -> RobotMotion:
    """The stand pose carried forward_m straight ahead over walk_s, then turned by turn_deg
    (left positive) over turn_s, as a RobotMotion: a locomotion reference whose feet slide
    with the pelvis (no footsteps of its own), so stepping walks to where its feet end."""
    n = int(round((walk_s + turn_s) * fps)) + 1
    base = stand_motion(sim, walk_s + turn_s, fps)
    t = np.arange(n) / fps
    along = forward_m * np.clip(t / walk_s, 0.0, 1.0)
    yaw = math.radians(turn_deg) * np.clip((t - walk_s) / turn_s, 0.0, 1.0)
    R0 = np.asarray(rot.quat_wxyz_to_matrix(np.asarray(base.root_quat_wxyz[0], float)))
    heading = rot.rotation_about_z(yaw_of(R0))[:, 0]
    root = base.root_pos[:n].copy()
    root[:, :2] += along[:, None] * heading[None, :2]
    quats = np.array([rot.matrix_to_quat_wxyz(rot.rotation_about_z(float(a)) @ R0) for a in yaw])
    return RobotMotion(fps=fps, root_pos=root, root_quat_wxyz=quats, joint_pos=base.joint_pos[:n],
                       contacts=np.ones((n, 2), bool))
