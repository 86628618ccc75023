"""The one reference follower: what the whole-body controller is told each control tick.

Both loops that drive the G1 call it: `robot track` (robot.tracking, a whole motion known
in advance) and the live app (robot.live, SMPL joints streamed from the model). Given a
`ReferenceSource` (robot.reference), `ReferenceFollower.tick(state, t_s)` sets the
controller's reference for this tick and returns its torques. It owns:

- the ramp-in: from the pose the robot has when the reference is taken up (`start`) to the
  reference, over `FollowConfig.ramp_in_s` (smoothstep), the torso turned along with it;
- the footwork: a reference that walks, turns or side-steps (decided from its soles, or
  forced by `FollowConfig.stepping`) is stepped (robot.stepping.StepSequence: footsteps to
  where its feet land, its kicks swung in single support); the legs and waist then hold
  the stand pose and the arms move `arm_share_while_stepping` of the way to the reference;
- the limits that keep a reference followable in place (each off with None): no joint
  faster than `max_joint_speed_rad_s`, the CoM at most `max_squat_m` below standing (the
  legs bend only that deep), the torso leaned at most `max_torso_tilt_deg`.

    follower = ReferenceFollower(controller, FollowConfig())
    follower.start(RobotReference(motion, R0, p0), t_s=0.0, q_from_rad=state.joint_pos_rad)
    tau = follower.tick(sim.observe(), t_s)          # every control tick
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from engine import rotations as rot
from robot import g1
from robot.control import StepTargets, WholeBodyController
from robot.reference import ReferenceFrame, ReferenceSource, blend_rotation
from robot.sim import RobotState
from robot.stepping import StepConfig, StepSequence

LEGS = slice(0, 12)  # hips, knees, ankles of both legs in JOINT_NAMES order
# while stepping, the feet tasks move the legs and the walk pattern turns the trunk: legs and waist hold the stand pose
LOWER_BODY = np.array(["hip" in n or "knee" in n or "ankle" in n or "waist" in n for n in g1.JOINT_NAMES])


@dataclass(frozen=True)
class FollowConfig:
    """How a reference is followed. Times in s, the limits None where off."""

    ramp_in_s: float = 0.5  # from the pose at start() to the reference
    follow_contacts: bool = False  # the reference's contacts decide the supporting feet (off: both feet)
    # the reference CoM's xy offset drives the CoM too (clamped inside the soles; off by default: the retargeted
    # squat's CoM sits back 6 cm and that tipped the robot over backwards); its height offset always does
    com_xy_from_reference: bool = False
    stepping: bool | None = None  # None: step when the reference's soles move; True / False forces it
    step_config: StepConfig = field(default_factory=StepConfig)
    # while stepping, the arms' share of the way from the stand pose to the reference's (the human arm swing, at
    # the human's faster pace, tipped the robot over within 20 s of walking even at 0.3)
    arm_share_while_stepping: float = 0.0
    max_joint_speed_rad_s: float | None = None  # the live app: 4 (a model's few-step samples swing a hand at 5 m/s)
    max_squat_m: float | None = None  # the live app: 0.2 (deeper squats sank and fell)
    max_torso_tilt_deg: float | None = None  # the live app: 40
    # a walk given while following (walk(): the live robot) takes over from the last target over this long: the
    # joints, the CoM height and the trunk go from where they were told to be to the walk's (stand pose, upright)
    walk_blend_s: float = 0.0


@dataclass(frozen=True)
class FollowTarget:
    """What the controller was last told (a hold repeats it, at rest)."""

    q_rad: np.ndarray  # (29,)
    qd_rad_s: np.ndarray  # (29,)
    com_offset_m: np.ndarray  # (3,)
    R_world_torso: np.ndarray  # (3, 3)


class ReferenceFollower:
    """Follows a ReferenceSource on a WholeBodyController (see the module doc)."""

    def __init__(self, controller: WholeBodyController, config: FollowConfig = FollowConfig()):
        self.controller = controller
        self.config = config
        self.source: ReferenceSource | None = None
        self.footwork: StepSequence | None = None
        self.speed_limited_ticks = 0  # ticks whose target was slowed to max_joint_speed_rad_s
        self.last_target: FollowTarget | None = None
        self.last_steps: StepTargets | None = None  # this tick's walk targets (None while not stepping)
        self._walk_from: FollowTarget | None = None  # the target when walk() was called (walk_blend_s starts there)
        self._walk_blend_s = config.walk_blend_s
        self.started_s = 0.0

    def start(self, source: ReferenceSource, t_s: float, q_from_rad: np.ndarray) -> None:
        """Take up `source` at t_s, ramping in from the joint angles q_from_rad (29,) and the
        controller's current torso orientation; its footwork planned afresh."""
        self.source = source
        stepping = source.steps() if self.config.stepping is None else self.config.stepping
        self.footwork = None
        if stepping and source.soles is not None:
            footwork = StepSequence(source.soles, source.contacts, source.fps, self.config.step_config)
            self.footwork = footwork if footwork.active else None
        self.restart(t_s, q_from_rad)

    def restart(self, t_s: float, q_from_rad: np.ndarray) -> None:
        """The same source from its start again (after a fall and a reset), its footwork too."""
        self.started_s = float(t_s)
        self._q_from = np.asarray(q_from_rad, float).copy()
        self._R_torso_start = self.controller.robot.get_T_world_frame("torso_link")[:3, :3].copy()
        self._q_last = self._q_from.copy()
        self.last_target = FollowTarget(self._q_from.copy(), np.zeros_like(self._q_from), np.zeros(3),
                                        self._R_torso_start.copy())
        if self.footwork is not None:
            self.footwork.restart()

    @property
    def stepping(self) -> bool:
        return self.footwork is not None

    def walk(self, plan, t_s: float, blend_s: float | None = None) -> None:
        """Step along a walk planned while following (the live robot: robot.footwork.SampledWalk
        or robot.stepping.WalkPlan, anything with targets(t_s) and duration_s), from t_s on; the
        footwork is done when the walk is."""
        self.footwork = PlannedWalk(plan, t_s - self.started_s)
        self._walk_from = self.last_target
        self._walk_blend_s = self.config.walk_blend_s if blend_s is None else float(blend_s)

    def tick(self, state: RobotState, t_s: float) -> np.ndarray:
        """Set the controller's reference for t_s and step it: (29,) torques N m. Errors of the
        source or the controller (ControlReferenceError, ...) propagate; nothing is set then."""
        if self.source is None:
            raise RuntimeError("ReferenceFollower.tick before start(): no reference to follow")
        c = self.config
        t_ref = t_s - self.started_s
        alpha = min(1.0, t_ref / c.ramp_in_s) if c.ramp_in_s > 0 else 1.0
        alpha = alpha * alpha * (3 - 2 * alpha)
        frame: ReferenceFrame = self.source.frame(t_ref)
        steps = self.footwork.targets(t_ref, self.controller) if self.footwork is not None else None
        contacts = frame.contacts if c.follow_contacts else (True, True)
        if not any(contacts):
            contacts = (True, True)
        com_offset = np.array(frame.com_offset_m, float)
        if not c.com_xy_from_reference or steps is not None:
            com_offset[:2] = 0.0
        q_target = (1 - alpha) * self._q_from + alpha * frame.q_rad
        qd_target = alpha * frame.qd_rad_s
        com_offset = alpha * com_offset
        stand = self.controller.stand_joint_pos_rad
        if c.max_squat_m is not None and com_offset[2] < -c.max_squat_m:
            keep = c.max_squat_m / -com_offset[2]  # too deep: the legs bend only as far as the limit's depth
            q_target[LEGS] = stand[LEGS] + keep * (q_target[LEGS] - stand[LEGS])
            com_offset[2] = -c.max_squat_m
        if steps is not None:
            share = np.where(LOWER_BODY, 0.0, c.arm_share_while_stepping)
            q_target = stand + share * (q_target - stand)
            qd_target = share * qd_target
            com_offset[2] = 0.0
        beta = self._walk_blend(t_ref) if steps is not None else 1.0
        if beta < 1.0:  # a walk just given: from the last target to the walk's
            start = self._walk_from
            q_target = (1 - beta) * start.q_rad + beta * q_target
            com_offset = (1 - beta) * start.com_offset_m + beta * com_offset
            steps = dataclasses.replace(steps, R_world_trunk=blend_rotation(start.R_world_torso, steps.R_world_trunk,
                                                                            beta))
        if c.max_joint_speed_rad_s is not None:
            q_target, qd_target = self._speed_limited(q_target)
        R_frame = frame.R_world_torso
        if c.max_torso_tilt_deg is not None:
            R_frame = tilt_limited(R_frame, c.max_torso_tilt_deg)
        R_torso = blend_rotation(self._R_torso_start, R_frame, alpha) if steps is None else steps.R_world_trunk
        self.controller.set_reference(q_target, qd_target, com_offset_m=com_offset, R_world_torso=R_torso,
                                      contacts=contacts, steps=steps)
        self.last_target = FollowTarget(q_target, qd_target, com_offset, R_torso)
        self.last_steps = steps
        return self.controller.step(state)

    def _walk_blend(self, t_ref: float) -> float:
        """0 -> 1 (smoothstep) over walk_blend_s (or walk()'s blend_s) from the start of a walk given by walk()."""
        if not isinstance(self.footwork, PlannedWalk) or self._walk_from is None or self._walk_blend_s <= 0:
            return 1.0
        u = min(1.0, max(0.0, (t_ref - self.footwork.offset_s) / self._walk_blend_s))
        return u * u * (3 - 2 * u)

    def _speed_limited(self, q_target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """q_target moved toward from the last tick's target by at most max_joint_speed_rad_s,
        and the rate of that move: the robot follows a too-fast reference late instead of
        tipping over its planted feet."""
        dt = self.controller.config.control_dt_s
        max_step = self.config.max_joint_speed_rad_s * dt
        step = q_target - self._q_last
        if np.abs(step).max() > max_step:
            self.speed_limited_ticks += 1
            step = np.clip(step, -max_step, max_step)
        self._q_last = self._q_last + step
        return self._q_last, step / dt


def tilt_limited(R_world: np.ndarray, max_tilt_deg: float) -> np.ndarray:
    """R_world with its z axis leaned at most max_tilt_deg from the world's z (heading kept)."""
    z = R_world[:, 2]
    tilt = math.acos(float(np.clip(z[2], -1.0, 1.0)))
    limit = math.radians(max_tilt_deg)
    if tilt <= limit:
        return R_world
    axis = np.cross(z, [0.0, 0.0, 1.0])
    norm = float(np.linalg.norm(axis))
    axis = axis / norm if norm > 1e-9 else np.array([1.0, 0.0, 0.0])  # upside down: any level axis
    back = rot.axis_angle_to_matrix(axis * (tilt - limit))  # turns z back toward upright
    return np.asarray(back) @ R_world


class PlannedWalk:
    """One planned walk as a follower's footwork (what StepSequence is for a known motion):
    its targets from `offset_s` (follower time) on."""

    def __init__(self, plan, offset_s: float):
        self.plan, self.offset_s = plan, float(offset_s)
        self.done = False

    def targets(self, t_s: float, controller=None) -> StepTargets:
        u = t_s - self.offset_s
        self.done = u >= self.plan.duration_s
        return self.plan.targets(u)

    def restart(self) -> None:
        self.done = False

