"""How good a retargeted G1 motion is, measured on the robot's own kinematics (placo):
the numbers issue 6 asks for, used by `bench/retarget_errors.py` and the tests.

    quality = measure_retargeting(retargeter, joints, motion)   # joints (T, 24, 3), motion: RobotMotion
    quality.keypoint_error_p95_m, quality.planted_drift_max_m, ...

- keypoint error: robot knees, elbows, wrists and hands vs their scaled SMPL targets
  (engine: `scaled_targets`, path scaled about the first pelvis position);
- planted drift: how far a foot moves while it is in contact (from its touchdown);
- stance sole: |lowest sole corner z| while in contact (0: on the floor);
- swing sole: the lowest sole corner of a foot in the air (negative: it sinks);
- joint limits: frames with a joint outside the URDF's range;
- arm clearance: the smallest gap between an elbow / wrist / hand sphere and the
  torso / pelvis capsules (negative: they intersect).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robot import g1
from robot.retarget import FRAMES, POSITION_KEYPOINTS, SIDES, Retargeter, scaled_targets
from robot.robot_csv import RobotMotion


@dataclass(frozen=True)
class RetargetQuality:
    keypoint_error_median_m: float
    keypoint_error_p95_m: float
    keypoint_error_max_m: float
    worst_keypoint: str
    planted_drift_max_m: float
    stance_sole_abs_max_m: float
    swing_sole_min_m: float  # nan when no foot ever swings
    joint_limit_violations: int  # frames with any joint outside its range
    arm_clearance_min_m: float

    def row(self) -> dict[str, float | str]:
        """Centimetres and millimetres as the note reports them."""
        return {
            "keypoint err median (cm)": 100 * self.keypoint_error_median_m,
            "keypoint err p95 (cm)": 100 * self.keypoint_error_p95_m,
            "keypoint err max (cm)": 100 * self.keypoint_error_max_m,
            "worst keypoint": self.worst_keypoint,
            "planted drift max (mm)": 1000 * self.planted_drift_max_m,
            "stance sole |z| max (mm)": 1000 * self.stance_sole_abs_max_m,
            "swing sole min z (mm)": 1000 * self.swing_sole_min_m,
            "joint-limit frames": self.joint_limit_violations,
            "arm clearance min (cm)": 100 * self.arm_clearance_min_m,
        }


def set_robot_state(rt: Retargeter, motion: RobotMotion, t: int) -> None:
    rt.robot.state.q = np.concatenate([motion.root_pos[t], motion.root_quat_wxyz[t][[1, 2, 3, 0]],
                                       motion.joint_pos[t]])
    rt.robot.update_kinematics()


def lowest_sole_z_m(rt: Retargeter, side: str) -> float:
    T = rt.robot.get_T_world_frame(FRAMES[f"{side}_foot"])
    centre, half = np.array(rt.geometry.sole_centre_m), np.array(rt.geometry.sole_half_m)
    corners = np.array([[sx, sy, -1.0] for sx in (-1, 1) for sy in (-1, 1)]) * half + centre  # (4, 3)
    return float((corners @ T[:3, :3].T + T[:3, 3])[:, 2].min())


def arm_clearance_m(rt: Retargeter) -> float:
    gaps = []
    for _task, point_frame, point_radius, (body_frame, a, b, body_radius) in rt.collision_tasks:
        p = rt.robot.get_T_world_frame(point_frame)[:3, 3]
        T = rt.robot.get_T_world_frame(body_frame)
        a_w, b_w = T[:3, :3] @ np.array(a) + T[:3, 3], T[:3, :3] @ np.array(b) + T[:3, 3]
        ab = b_w - a_w
        s = np.clip(np.dot(p - a_w, ab) / max(float(np.dot(ab, ab)), 1e-12), 0.0, 1.0)
        gaps.append(float(np.linalg.norm(p - (a_w + s * ab))) - point_radius - body_radius)
    return min(gaps) if gaps else np.inf


def measure_retargeting(rt: Retargeter, joints: np.ndarray, motion: RobotMotion) -> RetargetQuality:
    """Measure `motion` (retargeted from (T, 24, 3) `joints`) on `rt`'s robot model.
    Leaves `rt`'s robot state at the last frame (call reset before retargeting again)."""
    lower = np.array([j.lower_rad for j in g1.g1_joints()])
    upper = np.array([j.upper_rad for j in g1.g1_joints()])
    anchor = joints[0, 0, :2]
    errors: dict[str, list[float]] = {name: [] for name in POSITION_KEYPOINTS}
    touchdown: dict[str, np.ndarray | None] = {s: None for s in SIDES}
    drift, stance_z, swing_z, clearance = [0.0], [0.0], [], []
    for t in range(motion.n_frames):
        set_robot_state(rt, motion, t)
        targets = scaled_targets(joints[t], rt.config.scales, rt.geometry, anchor)
        for name in POSITION_KEYPOINTS:
            robot_p = rt.robot.get_T_world_frame(FRAMES[name])[:3, 3]
            errors[name].append(float(np.linalg.norm(robot_p - targets.positions[name])))
        for i, side in enumerate(SIDES):
            foot = rt.robot.get_T_world_frame(FRAMES[f"{side}_foot"])[:3, 3].copy()
            if motion.contacts[t, i]:
                touchdown[side] = foot if touchdown[side] is None else touchdown[side]
                drift.append(float(np.linalg.norm(foot - touchdown[side])))
                stance_z.append(abs(lowest_sole_z_m(rt, side)))
            else:
                touchdown[side] = None
                swing_z.append(lowest_sole_z_m(rt, side))
        clearance.append(arm_clearance_m(rt))
    flat = np.concatenate([np.array(v) for v in errors.values()])
    worst = max(errors, key=lambda k: max(errors[k]))
    outside = (motion.joint_pos < lower - 1e-6) | (motion.joint_pos > upper + 1e-6)
    return RetargetQuality(
        keypoint_error_median_m=float(np.median(flat)), keypoint_error_p95_m=float(np.percentile(flat, 95)),
        keypoint_error_max_m=float(flat.max()), worst_keypoint=worst, planted_drift_max_m=max(drift),
        stance_sole_abs_max_m=max(stance_z), swing_sole_min_m=min(swing_z) if swing_z else float("nan"),
        joint_limit_violations=int(outside.any(axis=1).sum()), arm_clearance_min_m=min(clearance))
