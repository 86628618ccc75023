"""Which frames of a streamed SMPL reference the live robot cannot do, and what it does instead.

The whole-body QP (robot.control) balances a body whose feet stay on the floor, on the
legs' reach: it has no flight phase, no way down to the floor and back, and no stride
as long as a human's run. `StandInRules.kind(joints, pelvis_xy_history)` names such a
frame of the reference (SMPL joints, world, floor at z = 0):

- "jump": both feet off the floor (a jump's flight; a hop or a run's flight too);
- "lying down": the pelvis near the floor (lying, sitting or kneeling on it);
- "run": the pelvis faster over the floor than a walk.

robot.live then follows the stand pose instead of such frames (faded in and out, the
heading kept), the stepping goes on at the robot's own pace (a run becomes a walk), and
the status line says what was replaced (`STAND_INS`). A frame the robot can do is "".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from engine import skeleton as sk

SMPL_FEET = ((7, 10), (8, 11))  # (ankle, ball of the foot): left, right
SMPL_PELVIS, SMPL_SPINE3 = 0, 9
# what the status line says the robot does instead of each kind
STAND_INS = {"jump": "stands for a jump", "lying down": "stands instead of lying down", "run": "walks for a run"}


@dataclass(frozen=True)
class StandInRules:
    """Thresholds on the reference's frames. The synthetic world's squats take the pelvis
    to 0.58 m at their deepest, its jumps the feet 0.1-0.25 m up, its walks the pelvis to
    at most ~1.3 m/s; the model's "walk forward" goes ~0.45 m/s."""

    min_pelvis_height_m: float = 0.3  # lower: on the floor (the deepest squat, heels to seat, is ~0.4 m)
    # ... or the trunk (pelvis -> upper spine) leaned further than this from upright with the pelvis below
    # low_pelvis_m: lying down or getting up (a bow or a bend down leans that far with the pelvis ~0.9 m up)
    max_low_trunk_lean_deg: float = 60.0
    low_pelvis_m: float = 0.6
    min_feet_lift_m: float = 0.07  # both feet at least this far above where they stand: in the air
    # faster over the floor, on average over speed_window_s: a run. A second, not less: where a forecast from the
    # robot's path takes over, the streamed reference's pelvis slides back to the robot over the 0.25 s blend
    # (0.7 m in 0.25 s 2 s after "walk forward", 12 false runs in 150 s of prompts with a 0.2 s window)
    max_pelvis_speed_m_s: float = 2.0
    speed_window_s: float = 1.0
    fade_s: float = 0.3  # the stand-in fades in (and out) over this long

    def kind(self, joints: np.ndarray, pelvis_speed_m_s: float = 0.0) -> str:
        """"" when the robot can follow these (24, 3) joints (m, world, floor z = 0), else what they are."""
        pelvis_z = float(joints[0, 2])
        if pelvis_z < self.min_pelvis_height_m or (pelvis_z < self.low_pelvis_m
                                                     and trunk_lean_deg(joints) > self.max_low_trunk_lean_deg):
            return "lying down"
        if min(foot_lift_m(joints, side) for side in (0, 1)) > self.min_feet_lift_m:
            return "jump"
        if pelvis_speed_m_s > self.max_pelvis_speed_m_s:
            return "run"
        return ""


def foot_lift_m(joints: np.ndarray, side: int) -> float:
    """How far above where it stands the lower of a foot's two joints is (m; side 0 left, 1 right)."""
    ankle, ball = SMPL_FEET[side]
    names = ("left", "right")[side]
    return min(float(joints[ankle, 2]) - sk.STANDING_HEIGHT_M[f"{names}_ankle"],
               float(joints[ball, 2]) - sk.STANDING_HEIGHT_M[f"{names}_foot"])


def trunk_lean_deg(joints: np.ndarray) -> float:
    """How far the pelvis -> upper-spine line leans from upright (deg)."""
    up = joints[SMPL_SPINE3] - joints[SMPL_PELVIS]
    return float(np.degrees(np.arccos(np.clip(up[2] / max(float(np.linalg.norm(up)), 1e-9), -1.0, 1.0))))
