"""Following a streamed SMPL reference on the simulated G1, one control tick at a time.

`robot track` (robot.tracking) runs a whole motion known in advance; the live app has no
motion, only a reference that the streaming engine keeps changing. `OnlineReference` is
that reference as robot.follower sees one (a ReferenceSource): it asks for the SMPL
joints one 30 fps frame ahead of the clock, retargets each frame online (the
warm-started placo kinematics QP of robot.retarget, ~1 ms) and interpolates between
retargeted frames. `LiveTracker.tick(joints_at)` hands it to the one reference follower
(robot.follower.ReferenceFollower, as `robot track` does), which drives the whole-body
QP controller (robot.control) at the control rate.

Standing, the feet stay planted: the joints, the torso and the CoM height follow the
reference (waves, reaches, squats, bows), the reference moved and turned so that its feet
stay, and point, where they were. The follower holds it to what the controller can follow
in place (LiveConfig): no joint faster than 4 rad/s, the CoM at most 0.2 m below standing
(the legs bend only that deep), the torso leaned at most 40 degrees; `speed_limited_ticks`
counts the slowed ticks.

Stepping (`LiveConfig.stepping`, on by default): when the reference's feet move
`step_min_move_m` or turn `step_min_turn_deg` over the next `step_horizon_s`, the robot
walks the way they go, from where it stands (re-anchored: it never chases where the
reference is, and lags at most `max_lag_m` / `max_lag_turn_deg`; when the reference's
world is tied to the robot's, `reference_to_sim`, it walks to where the reference will
stand), a walk of at most `walk_max_m` / `walk_max_turn_deg` / `walk_max_steps` footsteps
at a time, from rest (standing still first when it is not, longer the deeper its legs
are bent), at its own pace (LIVE_STEPS: 0.2 m, 0.35 rad a step). Walks are planned by placo in a process of its own
(robot.footwork: planning takes 0.1-0.6 s and holds the interpreter lock). Walks chain:
`chain_ahead_s` before a walk ends the next is planned from where it leaves the feet, and
stepped on at once if they landed there (`chained_walks`); otherwise, at a walk's end, the
next is asked for if the reference still walks, else the robot follows the posture again,
planted where it stands. While it steps the legs and waist hold the stand pose and the arms
go `arm_share_while_stepping` of the way to the reference's. `reference_lag_m` is how far the robot stands from where
the re-anchored reference stands now. Kicks: when, planted, the reference swings one foot
up (a kick, a lift) within the next `kick_horizon_s`, the robot shifts its balance onto
the other foot and swings that one along the reference's path fitted into what it holds
on one foot (robot.stepping.SwingPlan, as `robot track` does), then shifts back and
follows the posture again (`kicking`, `kicks`). Each walk or kick takes over from the
posture followed over `walk_blend_s`.

Frames the robot cannot do (robot.stand_in: a jump's flight, lying down, a run) are not
retargeted: the stand pose fades in instead (`stand_in` says what is replaced now,
`stand_ins` counts them), and the reference is taken up again after; no walk is planned
from a jump's or a body on the floor's feet.
Stepping off, `walking_reference` turns True once the reference's feet have moved
`walk_warning_m` or turned `turn_warning_deg`, so the app can say the feet stay planted.

The clock (`clock_s`) runs on across falls: a fall resets the simulation (whose own time
restarts at 0), the controller and the retargeter, and `falls` counts it.

A reference the tracker cannot follow (non-finite or absurd joints at a (re)start, a
controller reference or a torque command refused) never ends the control loop: the robot
holds the last target it was given (the whole-body QP keeps balancing it; the controller's
PD e-stop alone lets a robot just reset sag and fall within ~1 s), `held_reason` says
why, and `release(joints_at)` (the app calls it on the next prompt) takes the reference up
again, ramping in from where the robot stands.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from engine import rotations as rot
from engine.errors import EgoPriMoError
from engine.motion import FloorPose, floor_compose, floor_relative
from engine.scene import WALL_NAMES
from robot.control import SOLE_FRAMES, FallEvent, WholeBodyController, flatten_sole
from robot.follower import LOWER_BODY, FollowConfig, FollowTarget, ReferenceFollower
from robot.footwork import FootworkPlanner, SampledWalk, StandStill
from robot.reference import ReferenceFrame, blend_rotation
from robot.retarget import (SIDES, RetargetConfig, RetargetInputError, RetargetSolveError, Retargeter, check_joints,
                            yaw_of)
from robot.sim import SimulatedG1
from robot.stand_in import SMPL_FEET, STAND_INS, StandInRules, foot_lift_m
from robot.stepping import StepConfig, SwingPlan, fit_swing_to_envelope, pair_change

# what a bad reference raises on its way to the motors (robot.retarget, robot.control, robot.sim all
# raise EgoPriMoError subclasses that are also ValueErrors; numpy's LinAlgError is a ValueError too)
REFERENCE_FAILURES = (EgoPriMoError, ValueError, FloatingPointError)

log = logging.getLogger(__name__)

REFERENCE_FPS = 30.0
# the live robot's steps: 0.2 m forward, 0.08 m back or sideways, 0.35 rad turns, 0.4 s on one foot, the limits shared
# among a walk's axes and curves walked facing the way (StepConfig.combined_step_limit, face_the_way_m). With the walking
# capture-point gain at 6 (ControllerConfig.step_dcm_gain_1_s) these held in all 9 of bench/gait_sweep.py's walks
# (forward 2.5 m, back 1 m, turns of +-90 deg, walk-and-turn, side and diagonal walks of 0.5-0.8 m; 0.1 m / 0.5 s
# steps, StepConfig's, took twice as long); 0.25 m, or 0.35 s on one foot, fell. A live walk may end 8 cm short of
# its goal: the next one starts from where it ends
LIVE_STEPS = StepConfig(max_step_forward_m=0.20, max_step_backward_m=0.08, max_step_side_m=0.08, max_turn_rad=0.35,
                        single_support_s=0.4, reach_tolerance_m=0.08, combined_step_limit=1.75, face_the_way_m=0.4)
KICK_SET_OFF_SPEED_M_S = 0.1  # a kick's path starts where the swinging foot moved slower than this
LAG_EVERY_S = 0.1  # how often the robot's lag behind the reference is measured
SOLVE_TIMES_KEPT = 2500  # the controller's QP solve times kept (10 s at 250 Hz)
SMPL_LEFT_ANKLE, SMPL_RIGHT_ANKLE = 7, 8
SMPL_LEFT_FOOT, SMPL_RIGHT_FOOT = 10, 11  # the balls of the feet: ankle -> foot is where a foot points


@dataclass(frozen=True)
class LiveConfig:
    ramp_in_s: float = 0.5  # from the stand pose to the reference after a (re)start
    walk_warning_m: float = 0.25  # the reference's feet this far from where they started: it walks
    turn_warning_deg: float = 20.0  # ... or turned this far: it turns
    max_joint_speed_rad_s: float = 4.0  # the reference the motors see moves no joint faster than this
    max_squat_m: float = 0.2  # the CoM target goes at most this far below standing (deeper squats sank, fell)
    max_torso_tilt_deg: float = 40.0  # the torso target leans at most this far from upright
    # stepping: where the reference's feet go over the next step_horizon_s decides a walk (planned in a process of
    # its own, robot.footwork), at most walk_max_m / walk_max_turn_deg at a time (6 steps of LIVE_STEPS), from where
    # the robot stands; the robot walks at its own pace and, near a walk's end, looks for the next (chain_ahead_s).
    # Off: the feet stay planted
    stepping: bool = True
    step_horizon_s: float = 2.0
    # the reference's feet move less than this and turn less than ... (a "stand still" or a wave from the model
    # shuffles them 0.1-0.2 m and 3-7 deg over 2 s; a walk moves them 1-3 m, a turn 40-90 deg)
    step_min_move_m: float = 0.3
    step_min_turn_deg: float = 20.0  # ... this over the horizon: no walk
    walk_max_m: float = 1.2
    walk_max_turn_deg: float = 90.0
    # ... and at most this many footsteps at the step limits (a side step of 0.8 m is 16: the longest walks, planned
    # once from rest, fell late in them, 15 s in, where the feet had landed off the plan step after step)
    walk_max_steps: int = 6
    # the robot lags the reference's way by at most this much: the rest is let go (a 0.45 m/s walk ahead of a
    # 0.2 m/s robot would otherwise keep it walking for half a minute after the prompt stopped)
    max_lag_m: float = 1.2
    max_lag_turn_deg: float = 90.0
    step_config: StepConfig = LIVE_STEPS
    # walks chain: this long before a walk ends, the next is planned from where it leaves the feet, and stepped at
    # once at its end if the feet landed within chain_tolerance_m / chain_tolerance_deg of there (else it is planned
    # afresh from where they are); 0: each walk is planned once the last has ended, the robot standing meanwhile
    chain_ahead_s: float = 1.5
    chain_tolerance_m: float = 0.05
    chain_tolerance_deg: float = 10.0
    # a walk starts from rest: a robot further than settle_tolerance_rad from the stand pose (a leg or waist joint) or whose
    # pelvis moves faster than settle_speed_m_s first stands still for settle_s, legs and arms to the stand pose
    settle_tolerance_rad: float = 0.3
    settle_speed_m_s: float = 0.1
    settle_s: float = 1.0
    # a walk (or the settling before one) takes over from the posture followed over this long (the follower's
    # walk_blend_s): told at once to stand upright, the stand pose and the CoM at standing height, a robot in a bow,
    # a squat or a reach fell (5 of 6 falls in 450 s of prompts, bench/live_falls.py --prompts all, were in a walk
    # or its settling)
    walk_blend_s: float = 0.8
    # while stepping, the arms go this share of the way from the stand pose to the reference's (robot.follower; at
    # the joint speed limit): at 0.5, 0 falls in 2 x 150 s of thirteen kinds of prompt (bench/live_falls.py
    # --prompts all, seeds 0 and 1), the speed limit slowing the arms on ~4.5 % of ticks (0-0.3 % at 0)
    arm_share_while_stepping: float = 0.5
    # kicks: when, planted, the reference swings one foot (kick_min_height_m up or more, for kick_min_s or more,
    # from a moment after now to a landing within kick_horizon_s, the other foot within kick_off_floor_m of the
    # floor all along), the robot shifts its balance onto the other foot and swings it along the reference's path,
    # fitted into what it holds on one foot (robot.stepping.SwingPlan, as `robot track` does), at its own pace
    kicks: bool = True
    kick_horizon_s: float = 2.5
    kick_min_height_m: float = 0.10
    kick_min_s: float = 0.25
    kick_off_floor_m: float = 0.04
    # a swing that lands further than this from where the foot set off is a walk's step, not a kick (the model's
    # "walk forward" lifts a foot 0.1 m for 0.3 s now and then; swung as a kick at the walk's end, the robot fell
    # twice in 300 s of prompts, bench/live_falls.py --prompts all)
    kick_max_stride_m: float = 0.35
    # a kick the reference makes while the robot walks toward it is swung when the walk ends, if it ends within
    # this long of when the kick was seen ahead (the robot walks slower: the reference has kicked by then)
    kick_pending_s: float = 8.0
    # walks stop where the feet's middle keeps this far from the circle round an object's footprint (a ball
    # 0.41 m from the stance's middle is still within a 0.25 m kick's reach)
    object_clearance_m: float = 0.3
    # ... and this far inside the room's walls (a walk straight at a wall stubbed the swinging toe on it, 4 m out,
    # and the robot fell backwards)
    wall_clearance_m: float = 0.4
    step_look_every_s: float = 0.5  # how often the planted robot looks whether the reference walks
    # the reference's frames the robot cannot do (a jump's flight, lying down, a run), which it stands in for
    stand_in_rules: StandInRules = StandInRules()


@dataclass
class TickReport:
    """What one tick did, for the status line, the recorder and the view."""

    clock_s: float
    torques_nm: np.ndarray  # (29,)
    q_ref_rad: np.ndarray  # (29,)
    fell: FallEvent | None = None
    reference_error: str = ""
    held: bool = False  # the robot held its pose on this tick (see LiveTracker.held_reason)


class OnlineReference:
    """Streamed SMPL joints as a ReferenceSource (robot.reference): joints_at(t_s) -> (24, 3)
    on the session clock, retargeted one 30 fps frame at a time, planted (moved and turned
    so the feet stay, and point, where they were at the start), in the simulator's heading.
    Times given to `frame` count from `clock0_s`. A frame the retargeter refuses is replaced
    by the last good one (the motors never see it) and its error is kept for `pop_errors`.
    Constructing it retargets the frame at clock0_s: a refused one raises."""

    soles = None  # no footwork yet: the live feet stay planted
    contacts = None
    fps = REFERENCE_FPS

    def __init__(self, retargeter: Retargeter, joints_at: Callable[[float], np.ndarray], clock0_s: float,
                 yaw_sim0_rad: float, config: LiveConfig, q_stand_rad: np.ndarray):
        self.retargeter = retargeter
        self.joints_at = joints_at  # the tracker renews it each tick
        self.clock0_s = float(clock0_s)
        self.config = config
        self.walking = False  # the feet have moved walk_warning_m or turned turn_warning_deg
        self.stand_in = ""  # what the robot does not do of the reference now (robot.stand_in; "" : it follows all)
        self._q_stand = np.asarray(q_stand_rad, float).copy()
        self._errors: list[str] = []
        self._stand_ins: list[str] = []  # kinds replaced since the last pop_stand_ins, each time one began
        self._stand_in_weight = 0.0  # 0: the retargeted reference .. 1: the stand pose
        self._good: tuple[np.ndarray, float, np.ndarray] | None = None  # the last frame retargeted
        self._pelvis_xy: dict[int, np.ndarray] = {}  # frame -> the reference pelvis's xy (m, engine world)
        self._feet0: tuple[np.ndarray, float] | None = None  # the reference's feet at the start: midpoint xy, heading
        k = _frame_at(self.clock0_s)
        joints, pelvis_xy = _checked_about_pelvis(joints_at(k / REFERENCE_FPS), k)
        kind = config.stand_in_rules.kind(joints)
        if kind:  # the retargeter's start (and the CoM height the reference's squats are measured from) must stand
            raise RetargetInputError(f"frame {k}: the reference is {kind} (the robot {STAND_INS[kind]}), not a "
                                     "pose to start from", k)
        self._pelvis_xy[k] = pelvis_xy
        retargeter.reset(self._planted(joints, pelvis_xy))
        robot = retargeter.robot
        self._R_align = rot.rotation_about_z(yaw_sim0_rad - yaw_of(robot.get_T_world_frame("pelvis")[:3, :3]))
        self._com0_z = float(robot.com_world()[2])
        self._good = self._read_retargeter()
        self._frames = {k: self._good}  # frame -> (q (29,), CoM z m, R_world_torso)

    def steps(self) -> bool:
        return False

    def frame(self, t_s: float) -> ReferenceFrame:
        clock = self.clock0_s + t_s
        k = _frame_at(clock)
        for kk in (k, k + 1):
            if kk not in self._frames:
                try:
                    self._retarget(kk)
                except (RetargetInputError, RetargetSolveError) as error:
                    self._errors.append(str(error))  # keep the last good frame
                    self._frames[kk] = self._frames[max(self._frames)]
        for old in [f for f in self._frames if f < k - 1]:
            del self._frames[old]
        q0, com0_z, R0 = self._frames[k]
        q1, com1_z, _ = self._frames[k + 1]
        a = float(np.clip(clock * REFERENCE_FPS - k, 0.0, 1.0))
        return ReferenceFrame(q_rad=(1 - a) * q0 + a * q1, qd_rad_s=(q1 - q0) * REFERENCE_FPS,
                              com_offset_m=np.array([0.0, 0.0, (1 - a) * com0_z + a * com1_z - self._com0_z]),
                              R_world_torso=R0, contacts=(True, True))

    def pop_errors(self) -> list[str]:
        """The retargeting errors since the last call (each replaced by the last good frame)."""
        errors, self._errors = self._errors, []
        return errors

    def pop_stand_ins(self) -> list[str]:
        """The kinds of frame (robot.stand_in) the robot began to stand in for since the last call."""
        kinds, self._stand_ins = self._stand_ins, []
        return kinds

    def _retarget(self, k: int) -> None:
        """Frame k retargeted, or, when the robot cannot do it (robot.stand_in), the stand
        pose faded in instead (the last frame retargeted turned upright on its heading)."""
        joints, pelvis_xy = _checked_about_pelvis(self.joints_at(k / REFERENCE_FPS), k)
        rules = self.config.stand_in_rules
        self._pelvis_xy[k] = pelvis_xy
        window = max(1, round(rules.speed_window_s * REFERENCE_FPS))
        for old in [f for f in self._pelvis_xy if f < k - window]:
            del self._pelvis_xy[old]
        earliest = min(self._pelvis_xy)
        speed = (float(np.linalg.norm(pelvis_xy - self._pelvis_xy[earliest])) * REFERENCE_FPS / (k - earliest)
                 if k > earliest else 0.0)
        kind = rules.kind(joints, speed)
        fade = 1.0 / max(rules.fade_s * REFERENCE_FPS, 1.0)
        if kind:
            if kind != self.stand_in:
                self._stand_ins.append(kind)
            self._stand_in_weight = min(1.0, self._stand_in_weight + fade)
        else:
            self.retargeter.step(self._planted(joints, pelvis_xy), (True, True))
            self._good = self._read_retargeter()
            self._stand_in_weight = max(0.0, self._stand_in_weight - fade)
        self.stand_in = kind or (self.stand_in if self._stand_in_weight > 0 else "")
        w = self._stand_in_weight
        q, com_z, R = self._good
        if w > 0:
            upright = rot.rotation_about_z(yaw_of(R))
            q = (1 - w) * q + w * self._q_stand
            com_z = (1 - w) * com_z + w * self._com0_z
            R = blend_rotation(R, upright, w)
        self._frames[k] = (q, com_z, R)

    def _planted(self, joints: np.ndarray, pelvis_xy: np.ndarray) -> np.ndarray:
        """(24, 3) the reference moved and turned about z so that its feet stay where, and
        point where, they were at the start: the feet are planted, so the body's posture
        over its feet is what the robot can follow. A shuffle of the feet, kept, would lean
        the robot over its planted soles; a turn of the whole body, kept, would twist the
        torso target against the planted feet until the soles spin on the floor (a "stand
        still" reference drifts ~35 deg in 90 s, and that felled an idle robot). joints: about
        their pelvis (`_checked_about_pelvis`), which stood at pelvis_xy in the engine's world."""
        feet_xy = 0.5 * (joints[SMPL_LEFT_ANKLE, :2] + joints[SMPL_RIGHT_ANKLE, :2])
        heading = feet_heading_rad(joints)
        if self._feet0 is None:
            self._feet0 = (feet_xy, heading, pelvis_xy + feet_xy)
        feet0_xy, heading0, feet0_world_xy = self._feet0
        turn = (heading - heading0 + math.pi) % (2 * math.pi) - math.pi
        if (np.linalg.norm(pelvis_xy + feet_xy - feet0_world_xy) >= self.config.walk_warning_m
                or abs(turn) >= math.radians(self.config.turn_warning_deg)):
            self.walking = True
        R_back = rot.rotation_about_z(-turn)[:2, :2]
        out = joints.copy()
        out[:, :2] = (joints[:, :2] - feet_xy) @ R_back.T + feet0_xy
        return out

    def _read_retargeter(self) -> tuple[np.ndarray, float, np.ndarray]:
        """(q (29,), CoM height m, torso orientation in the sim's heading): once per 30 fps
        frame, not per control tick."""
        frame = self.retargeter.current_frame()
        robot = self.retargeter.robot
        R_torso = self._R_align @ robot.get_T_world_frame("torso_link")[:3, :3]
        return np.asarray(frame.joint_pos, float).copy(), float(robot.com_world()[2]), R_torso


class LiveTracker:
    """sim + controller + the reference follower, for a reference given as joints_at(t_s) -> (24, 3)."""

    def __init__(self, sim: SimulatedG1, controller: WholeBodyController | None = None,
                 retarget_config: RetargetConfig = RetargetConfig(), config: LiveConfig = LiveConfig()):
        self.sim = sim
        self.controller = controller or WholeBodyController()
        self.retargeter = Retargeter(retarget_config, fps=REFERENCE_FPS)
        self.config = config
        self.follower = ReferenceFollower(self.controller, FollowConfig(
            ramp_in_s=config.ramp_in_s, stepping=False, max_joint_speed_rad_s=config.max_joint_speed_rad_s,
            max_squat_m=config.max_squat_m, max_torso_tilt_deg=config.max_torso_tilt_deg,
            walk_blend_s=config.walk_blend_s, arm_share_while_stepping=config.arm_share_while_stepping))
        self.clock_offset_s = 0.0
        self.falls = 0
        self.fall_events: list[FallEvent] = []
        self.fall_doings: list[str] = []  # per fall: what the robot was doing ("standing", "stepping", "held")
        self.reference_errors = 0
        self.walking_reference = False
        self.held_reason = ""  # why the robot holds its pose instead of following ("" while it follows)
        self.holds = 0
        self._source: OnlineReference | None = None
        self._last_target: FollowTarget | None = None  # what a hold keeps
        # walks planned in a process of their own
        self.planner = FootworkPlanner(config.step_config) if config.stepping else None
        self._walk_anchor: tuple[Stance, Stance] | None = None  # (reference, robot) stances tied when a walk began
        # where a stance in the reference's world is in the simulator's, when the two are one world (the live
        # session's engine forecasts from the robot's own path and ties the worlds): walks then go where the
        # reference will stand, no anchor; None: the reference's world drifts from the robot's (anchored walks)
        self.reference_to_sim: Callable[[Stance], Stance] | None = None
        self._next_look_s = 0.0
        self.walks = 0  # walks stepped to their end
        self.kicks = 0  # kicks (free swings) swung to their end
        self.blocked_by = ""  # the object the last walk stopped short of ("" when the way was clear)
        self._pending_kick: tuple[str, np.ndarray, float] | None = None  # (side, path, when seen) seen while walking
        # how far the robot stands from where the reference, re-anchored on the robot (see _walk_goal), stands
        # now (m; 0 while no walk is under way), measured every LAG_EVERY_S
        self.reference_lag_m = 0.0
        self._next_lag_s = 0.0
        self.stand_ins: dict[str, int] = {}  # kind (robot.stand_in) -> times the robot began to stand in for one
        self.walk_error = ""  # why the last walk could not be planned ("" if it could)
        self.chained_walks = 0  # walks stepped straight on from the last one's end (LiveConfig.chain_ahead_s)
        self._chain: tuple[int, object] | None = None  # (ticket, the walk it was asked from) of the next walk asked for
        self._next_walk: tuple[object, SampledWalk] | None = None  # (the walk it follows, the next walk), planned
        self._chain_looked = None  # the walk whose next was last looked for

    @property
    def stepping(self) -> bool:
        """The robot is stepping along a planned walk."""
        return self.follower.stepping

    @property
    def kicking(self) -> bool:
        """The robot is swinging a kick (a free swing on one foot, or shifting its balance for one)."""
        footwork = self.follower.footwork
        return footwork is not None and isinstance(footwork.plan, SwingPlan)

    @property
    def stand_in(self) -> str:
        """What of the reference the robot stands in for now (robot.stand_in: "jump", "lying
        down", "run"; "" when it follows all of it)."""
        return self._source.stand_in if self._source is not None and not self.held_reason else ""

    def close(self) -> None:
        """End the footwork planner's process (the tracker is not used after)."""
        if self.planner is not None:
            self.planner.close()

    @property
    def clock_s(self) -> float:
        return self.clock_offset_s + self.sim.time_s

    @property
    def dt_s(self) -> float:
        return self.controller.config.control_dt_s

    @property
    def speed_limited_ticks(self) -> int:
        """Ticks whose reference was slowed to max_joint_speed_rad_s."""
        return self.follower.speed_limited_ticks

    def reset(self, joints_at: Callable[[float], np.ndarray]) -> None:
        """(Re)start from the stand pose with the reference's current frame (keeps the clock)."""
        self.clock_offset_s = self.clock_s
        self.sim.reset()
        state = self.sim.observe()
        self.controller.reset(state)
        q_stand = np.asarray(state.joint_pos_rad, float).copy()
        self._last_target = FollowTarget(q_stand, np.zeros_like(q_stand), np.zeros(3),
                                         self.controller.robot.get_T_world_frame("torso_link")[:3, :3].copy())
        self.held_reason = ""
        if self.planner is not None:
            self.planner.cancel()
        self._chain = self._next_walk = None
        self._walk_anchor = None
        self._pending_kick = None
        self.reference_lag_m = 0.0
        self._next_look_s = self.clock_s + self.config.ramp_in_s  # stepping waits for the ramp-in
        try:
            self._take_up_reference(joints_at, q_stand)
        except REFERENCE_FAILURES as error:
            self.hold(f"the reference at the restart was refused: {error}")

    def hold(self, reason: str) -> None:
        """Hold the last target given (its CoM and torso too, at rest) until release()."""
        target = self._last_target
        self.controller.set_reference(target.q_rad, np.zeros_like(target.q_rad), com_offset_m=target.com_offset_m,
                                      R_world_torso=target.R_world_torso)
        self.held_reason = str(reason)
        self.holds += 1
        log.warning("live: %s; holding the pose", reason)

    def release(self, joints_at: Callable[[float], np.ndarray]) -> bool:
        """Follow the reference again after hold(), ramping in from the pose held; False (and
        still held) when the reference is still refused. Nothing to do when not held."""
        if not self.held_reason:
            return True
        q_now = np.asarray(self.sim.observe().joint_pos_rad, float).copy()
        try:
            self._take_up_reference(joints_at, q_now)
        except REFERENCE_FAILURES as error:
            self.held_reason = f"the reference is still refused: {error}"
            return False
        self.held_reason = ""
        return True

    def _take_up_reference(self, joints_at: Callable[[float], np.ndarray], q_from: np.ndarray) -> None:
        """The retargeter restarted at the reference's current frame, its heading put on the
        way the robot's feet point now (after a walk or a turn too), and the ramp-in from q_from."""
        self._source = OnlineReference(self.retargeter, joints_at, self.clock_s, self._stance_heading(), self.config,
                                       self.controller.stand_joint_pos_rad)
        self.follower.start(self._source, self.clock_s, q_from)

    def tick(self, joints_at: Callable[[float], np.ndarray]) -> TickReport:
        """One control tick: the follower retargets what is due, sets the controller's
        reference and steps the QP; act and advance the physics by one control period.
        While held (hold()), or when this tick's reference or torques are refused, the
        robot holds its pose instead."""
        if not self.held_reason:
            try:
                return self._follow(joints_at)
            except REFERENCE_FAILURES as error:
                self.hold(f"{type(error).__name__}: {error}")
        return self._hold_tick()

    def _hold_tick(self) -> TickReport:
        """One tick holding the target of hold() (the QP balances it)."""
        t = self.clock_s
        state = self.sim.observe()
        tau = self.controller.step(state)
        report = TickReport(t, tau, np.asarray(state.joint_pos_rad, float), held=True)
        if self.controller.fall is not None:
            return self._fallen(report)
        try:
            self.sim.act(tau)
        except REFERENCE_FAILURES as error:  # refused torques: the motors keep the last command
            log.warning("live: the hold's torques were refused: %s", error)
        self.sim.step(self.controller.config.physics_steps_per_tick)
        return report

    def _fallen(self, report: TickReport) -> TickReport:
        event = self.controller.fall
        self.falls += 1
        self.fall_events.append(event)
        self.fall_doings.append("held" if self.held_reason else "stepping" if self.stepping else "standing")
        log.warning("live: %s; resetting the simulation", self.controller.last_message)
        report.fell = event
        return report

    def _follow(self, joints_at: Callable[[float], np.ndarray]) -> TickReport:
        t = self.clock_s
        if self.planner is not None:
            self._footwork(joints_at, t)
            if t >= self._next_lag_s:
                self._next_lag_s = t + LAG_EVERY_S
                self.reference_lag_m = self._lag_m(joints_at, t)
        self._source.joints_at = joints_at
        tau = self.follower.tick(self.sim.observe(), t)
        errors = self._source.pop_errors()
        self.reference_errors += len(errors)
        for kind in self._source.pop_stand_ins():
            self.stand_ins[kind] = self.stand_ins.get(kind, 0) + 1
            log.info("live: the reference goes %s at t=%.2f s: the robot %s", kind, t, STAND_INS[kind])
        self.walking_reference |= self._source.walking and self.planner is None  # stepping: it walks
        self._last_target = self.follower.last_target
        solve_times = self.controller.stats.solve_times_s
        if len(solve_times) > 2 * SOLVE_TIMES_KEPT:  # a live session runs for hours: keep the recent ones
            del solve_times[:-SOLVE_TIMES_KEPT]
        report = TickReport(t, tau, self._last_target.q_rad, reference_error=errors[-1] if errors else "")
        if self.controller.fall is not None:
            return self._fallen(report)
        self.sim.act(tau)
        self.sim.step(self.controller.config.physics_steps_per_tick)
        return report


    def _stance_heading(self) -> float:
        """The way the robot's soles point (rad about z; the circular mean of both), as last measured."""
        return _mean_heading(*(self.controller.robot.get_T_world_frame(f) for f in SOLE_FRAMES))

    # -- stepping
    def _footwork(self, joints_at: Callable[[float], np.ndarray], t: float) -> None:
        """Start, end or ask for a walk (each tick, before the follower's tick). Planted, the
        robot looks every step_look_every_s whether the reference walks; a walk it asks for
        is stepped once planned; at a walk's end it asks for the next one at once if the
        reference still walks, standing (legs at the stand pose) until it comes, and is
        planted again (following the reference's posture) once it stands."""
        answer = self.planner.poll()
        if answer is not None and self._chain is not None and answer[0] == self._chain[0]:
            after, walk = self._chain[1], answer[1]
            self._chain = None
            if isinstance(walk, SampledWalk):
                self._next_walk = (after, walk)
            else:
                log.info("live: the next walk could not be planned ahead: %s", walk)
            return
        if answer is not None:
            _, walk = answer
            if isinstance(walk, SampledWalk):
                self.walk_error = ""
                self.follower.walk(walk, t)
                log.info("live: stepping a walk of %d steps (%.1f s) from t=%.2f s", walk.n_steps, walk.duration_s, t)
                return
            self.walk_error = walk
            log.warning("live: a walk could not be planned: %s", walk)
            if self.follower.stepping:  # standing at a walk's end: planted again there
                self._replant(joints_at, t)
            return
        if self.planner.busy:
            return
        walk = self.follower.footwork
        if walk is not None and not walk.done:
            if isinstance(walk.plan, SampledWalk) and t >= self._next_look_s:  # a kick the walk goes to: kept
                self._next_look_s = t + self.config.step_look_every_s
                swing = self._swing_ahead(joints_at, t)
                if swing is not None:
                    self._pending_kick = (*swing, t)
                self._keep_anchor(joints_at, walk, t)
            self._chain_ahead(joints_at, walk, t)
            return
        if walk is not None:  # a walk, a kick (or the settling before one) has just ended
            if isinstance(walk.plan, SwingPlan):
                self.kicks += 1
            elif not isinstance(walk.plan, StandStill):
                self.walks += 1
            if self._step_on(walk, t):
                return
            goal = self._walk_goal(joints_at, t)
            # a kick right after a walk or a settle (not after a kick: the reference's is done by then): one ahead,
            # or one the reference made while the robot walked to it (kick_pending_s at most ago)
            swing = None
            if goal is None and not isinstance(walk.plan, SwingPlan):
                swing = self._swing_ahead(joints_at, t)
                pending = self._pending_kick
                if swing is None and pending is not None and t - pending[2] <= self.config.kick_pending_s:
                    swing = pending[:2]
            self._pending_kick = None
            if goal is not None:
                self._request_walk(goal)
            elif swing is not None:
                self._start_swing(*swing, t)
            else:
                self._replant(joints_at, t)
            return
        if t < self._next_look_s:
            return
        self._next_look_s = t + self.config.step_look_every_s
        goal = self._walk_goal(joints_at, t)
        swing = self._swing_ahead(joints_at, t) if goal is None else None
        if goal is None and swing is None:
            return
        if not self._at_rest():  # settle first: legs and arms to the stand pose, the balance between the feet
            soles = tuple(flatten_sole(self.controller.robot.get_T_world_frame(f)) for f in SOLE_FRAMES)
            settle_s = self._settle_s()
            self.follower.walk(StandStill(soles, settle_s), t, blend_s=0.8 * settle_s)
        elif goal is not None:
            self._request_walk(goal)
        else:
            self._start_swing(*swing, t)

    def _chain_ahead(self, joints_at: Callable[[float], np.ndarray], walk, t: float) -> None:
        """Ask for the next walk from where this one leaves the feet, chain_ahead_s before it ends
        (once per walk; none while a kick waits for the walk's end, or when the reference has
        nowhere further to go)."""
        c = self.config
        if (c.chain_ahead_s <= 0 or not isinstance(walk.plan, SampledWalk) or self._pending_kick is not None
                or self._chain is not None or self._chain_looked is walk):
            return
        left_s = walk.offset_s + walk.plan.duration_s - (t - self.follower.started_s)
        if left_s > c.chain_ahead_s:
            return
        self._chain_looked = walk
        left, right = walk.plan.end_soles()
        end = _soles_stance(left, right)
        goal = self._walk_goal(joints_at, t, robot=end, soles=(left, right), ahead_s=left_s)
        if goal is None:
            return
        com = np.array([end[0], end[1], self.controller.robot.com_world()[2]])
        self._chain = (self.planner.request(left, right, com, goal), walk)

    def _step_on(self, walk, t: float) -> bool:
        """At a walk's end, step the next walk planned ahead from there (_chain_ahead) if the feet
        landed close enough to where it starts; True if it was."""
        chained, self._next_walk = self._next_walk, None
        if chained is None or chained[0] is not walk:
            return False
        c = self.config
        measured = tuple(flatten_sole(self.controller.robot.get_T_world_frame(f)) for f in SOLE_FRAMES)
        off_m, off_rad = pair_change(measured, walk.plan.end_soles())
        if off_m > c.chain_tolerance_m or math.degrees(off_rad) > c.chain_tolerance_deg:
            log.info("live: the feet landed off the walk's end; the next walk is planned from where they are")
            return False
        self.chained_walks += 1
        self.follower.walk(chained[1], t)
        log.info("live: stepping on, a walk of %d steps (%.1f s) from t=%.2f s", chained[1].n_steps,
                 chained[1].duration_s, t)
        return True

    def _swing_ahead(self, joints_at: Callable[[float], np.ndarray], t: float) -> tuple[str, np.ndarray] | None:
        """A kick (or a lift of one foot) in the reference over the next kick_horizon_s: one
        foot rising kick_min_height_m or more above where it stands, from a frame after now
        to a landing within the horizon, while the other stays down. (side, (n, 4, 4) the
        swinging sole's path from the frame before lift-off to landing, in the frame of the
        reference's standing sole), or None."""
        c = self.config
        if not c.kicks:
            return None
        k0 = _frame_at(t)
        try:
            frames = [_checked_about_pelvis(joints_at(k / REFERENCE_FPS), k)
                      for k in range(k0, k0 + int(c.kick_horizon_s * REFERENCE_FPS) + 1)]
        except RetargetInputError:
            return None
        lifts = np.array([[foot_lift_m(joints, side) for side in (0, 1)] for joints, _ in frames])  # (n, 2) m
        for i, side in enumerate(SIDES):
            up = lifts[:, i] > c.kick_off_floor_m
            lift = int(np.argmax(up))
            if not up.any() or lift == 0 or up[-1]:  # no swing, one already under way, or landing beyond the plan
                continue
            land = lift + int(np.argmax(~up[lift:]))
            if (lifts[lift:land, i].max() < c.kick_min_height_m or land - lift < c.kick_min_s * REFERENCE_FPS
                    or lifts[lift - 1:land + 1, 1 - i].max() > c.kick_off_floor_m):
                continue  # a step (low, short) or the other foot off the floor too (a walk, a jump)
            start = lift - 1  # back to where the foot set off (it moves ahead before it is off the floor)
            while start > 0 and np.linalg.norm(_smpl_sole(*frames[start], i)[:2, 3] - _smpl_sole(*frames[start - 1], i)[
                    :2, 3]) * REFERENCE_FPS > KICK_SET_OFF_SPEED_M_S:
                start -= 1
            T_stand = _smpl_sole(*frames[start], 1 - i)
            path = np.array([np.linalg.inv(T_stand) @ _smpl_sole(*frames[k], i) for k in range(start, land + 1)])
            stride_m = float(np.linalg.norm(path[-1, :2, 3] - path[0, :2, 3]))
            if stride_m > c.kick_max_stride_m:
                log.debug("live: the %s foot's swing lands %.2f m from where it set off: a step, not a kick",
                          side, stride_m)
                continue
            return side, path
        return None

    def _start_swing(self, side: str, path: np.ndarray, t: float) -> None:
        """Swing `side`'s foot along the reference's path (fitted into what the G1 holds on one
        foot, robot.stepping.fit_swing_to_envelope) from where the robot's feet stand."""
        sc = self.config.step_config
        i = SIDES.index(side)
        soles = [flatten_sole(self.controller.robot.get_T_world_frame(f)) for f in SOLE_FRAMES]
        # the reference's swing as a move of the foot from where it set off, put on the robot's foot (the human's
        # feet stand apart and point otherwise), landing where it set off: the reference's landing is where its
        # foot dips below kick_off_floor_m, 0.1-0.2 m ahead, and with the envelope's 0.25 m beyond that the robot's
        # foot went 0.45 m ahead and its CoM ran after it (a step after the kick is the next walk's)
        start = np.linalg.inv(soles[1 - i]) @ soles[i]  # the robot's swinging sole, seen from its standing one
        u = np.linspace(0.0, 1.0, len(path))[:, None]
        moved = path[:, :2, 3] - path[0, :2, 3] - (u * u * (3 - 2 * u)) * (path[-1, :2, 3] - path[0, :2, 3])
        on_robot = np.repeat(start[None], len(path), axis=0)
        on_robot[:, :2, 3] += moved
        on_robot[:, 2, 3] = path[:, 2, 3]
        path = fit_swing_to_envelope(on_robot, sc.swing_forward_max_m, sc.swing_back_max_m, sc.swing_height_max_m)
        slowdown = max(sc.swing_slowdown, sc.swing_min_s * REFERENCE_FPS / max(len(path) - 1, 1))
        plan = SwingPlan(side, soles[1 - i], soles[i], path, REFERENCE_FPS, sc.swing_shift_s, sc.swing_shift_s,
                         slowdown)
        self.follower.walk(plan, t)
        log.info("live: kicking with the %s foot (%.1f s) from t=%.2f s", side, plan.duration_s, t)

    def _settle_s(self) -> float:
        """How long the robot takes to stand still before a walk: settle_s, longer the further its
        legs and waist are from the stand pose (settle_s per settle_tolerance_rad, at most 3 x: risen from a
        deep squat in 0.8 s, the robot's CoM went 14 cm back over its heels and it fell)."""
        off = self._legs_off_stand_rad(self.sim.observe())
        return self.config.settle_s * min(3.0, max(1.0, off / self.config.settle_tolerance_rad))

    def _at_rest(self) -> bool:
        """The robot's legs and waist are near the stand pose, its pelvis nearly still: a walk or
        a kick can start (the arms go to the stand pose over the walk's first walk_blend_s)."""
        state = self.sim.observe()
        return (self._legs_off_stand_rad(state) < self.config.settle_tolerance_rad
                and float(np.linalg.norm(state.base_lin_vel_m_s[:2])) < self.config.settle_speed_m_s)

    def _legs_off_stand_rad(self, state) -> float:
        """The largest angle of a leg or waist joint from the stand pose (rad)."""
        off = np.abs(np.asarray(state.joint_pos_rad, float) - self.controller.stand_joint_pos_rad)
        return float(off[LOWER_BODY].max())

    def _replant(self, joints_at: Callable[[float], np.ndarray], t: float) -> None:
        """Follow the reference's posture again with the feet where they stand, ramping in
        from the pose now; the controller's standing balance (its planted soles, its CoM
        target) moves to the new stance first (kept where the walk started, the CoM target
        sat behind the new soles and the robot fell backwards 1.8 s after its first walk)."""
        state = self.sim.observe()
        self.controller.reset(state)
        self._take_up_reference(joints_at, np.asarray(state.joint_pos_rad, float))
        self._next_look_s = t + self.config.step_look_every_s

    def _request_walk(self, goal: tuple[np.ndarray, np.ndarray]) -> None:
        soles = [flatten_sole(self.controller.robot.get_T_world_frame(f)) for f in SOLE_FRAMES]
        self.planner.request(soles[0], soles[1], self.controller.robot.com_world(), goal)

    def _walk_goal(self, joints_at: Callable[[float], np.ndarray], t: float, robot: Stance | None = None,
                   soles: tuple[np.ndarray, np.ndarray] | None = None,
                   ahead_s: float = 0.0) -> tuple[np.ndarray, np.ndarray] | None:
        """The stance to walk to next, or None when there is nothing to step. robot / soles:
        the stance (and the (left, right) soles) to walk from (default: where the robot's feet
        are); ahead_s: how long from t the walk starts (a walk asked for ahead, _chain_ahead).

        The robot goes the way the reference's feet go, at its own pace, re-anchored on
        where it stands: when the planted robot sees the reference's feet move or turn over
        the next step_horizon_s, the reference's stance then and the robot's are tied (the
        anchor); from there on the robot should stand where the anchor's robot stance,
        moved as the reference has moved since (to step_horizon_s ahead), puts it. Each walk
        goes at most walk_max_m / walk_max_turn_deg of the way; the robot lags at most
        max_lag_m / max_lag_turn_deg behind (beyond, the anchor slides along); once the robot
        is there (within step_min_move_m / step_min_turn_deg) the anchor is let go. When the
        reference's world is the robot's (reference_to_sim: the live session's engine plans
        from the robot's own path), there is no anchor: the robot goes where the reference
        will stand step_horizon_s ahead, at most max_lag_m / max_lag_turn_deg of the way."""
        c = self.config
        try:
            now, ahead = (_checked_about_pelvis(joints_at(time_s), _frame_at(time_s))
                          for time_s in (t + ahead_s, t + ahead_s + c.step_horizon_s))
        except RetargetInputError as error:  # the follower replaces such frames; no walk is planned from them
            self.walk_error = f"no walk from a refused reference: {error}"
            log.warning("live: %s", self.walk_error)
            return None
        if c.stand_in_rules.kind(now[0]) or c.stand_in_rules.kind(ahead[0]):
            return None  # a jump's flight or a body on the floor: its feet say nothing about where to walk
        ref_now, ref_ahead = _stance(*now), _stance(*ahead)
        robot = self._robot_stance() if robot is None else robot
        if self.reference_to_sim is not None:  # one world: the robot goes where the reference will stand
            dx, dy, dyaw = floor_relative(robot, self.reference_to_sim(ref_ahead))
            if _small((dx, dy, dyaw), c):
                return None
            lag = self._lag_ratio(dx, dy, dyaw)
            if lag > 1.0:
                dx, dy, dyaw = dx / lag, dy / lag, dyaw / lag
            return self._goal_stances(robot, dx, dy, dyaw, soles)
        if self._walk_anchor is None:
            if _small(floor_relative(ref_now, ref_ahead), c):
                return None
            self._walk_anchor = (ref_now, robot)
        dx, dy, dyaw = self._follow_anchor(ref_ahead, robot)
        if _small((dx, dy, dyaw), c):
            self._walk_anchor = None
            return None
        return self._goal_stances(robot, dx, dy, dyaw, soles)

    def _follow_anchor(self, ref: Stance, robot: Stance) -> tuple[float, float, float]:
        """Where the anchor puts the reference's stance `ref`, seen from the robot's stance `robot`
        (dx m, dy m, dyaw rad), at most max_lag_m / max_lag_turn_deg away: too far behind, the
        robot is not to catch up, only to go on, and the anchor slides."""
        ref0, robot0 = self._walk_anchor
        dx, dy, dyaw = floor_relative(robot, floor_compose(robot0, floor_relative(ref0, ref)))
        lag = self._lag_ratio(dx, dy, dyaw)
        if lag > 1.0:
            dx, dy, dyaw = dx / lag, dy / lag, dyaw / lag
            self._walk_anchor = (ref, floor_compose(robot, (dx, dy, dyaw)))
        return dx, dy, dyaw

    def _keep_anchor(self, joints_at: Callable[[float], np.ndarray], walk, t: float) -> None:
        """While a walk is stepped, the lag is held to max_lag_m / max_lag_turn_deg from where the
        walk leaves the feet (_follow_anchor), look by look: held only between walks, the model's
        "turn left" (40 deg/s) had gone on 184 deg past the robot by a 6.5 s walk's end, which
        read as 176 deg to the right, and the robot turned back 117 deg."""
        if self._walk_anchor is None or self.reference_to_sim is not None:
            return
        time_s = t + self.config.step_horizon_s
        try:
            ahead = _checked_about_pelvis(joints_at(time_s), _frame_at(time_s))
        except RetargetInputError:
            return
        if self.config.stand_in_rules.kind(ahead[0]):
            return
        self._follow_anchor(_stance(*ahead), _soles_stance(*walk.plan.end_soles()))

    def _lag_ratio(self, dx: float, dy: float, dyaw: float) -> float:
        """How far behind (dx, dy, dyaw) puts the robot, as a share of max_lag_m / max_lag_turn_deg."""
        c = self.config
        return max(math.hypot(dx, dy) / c.max_lag_m, abs(dyaw) / math.radians(c.max_lag_turn_deg))

    def _goal_stances(self, robot: Stance, dx: float, dy: float, dyaw: float,
                      soles: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray] | None:
        """The (left, right) sole poses of a walk from `robot` toward (dx, dy, dyaw) seen from it,
        cut to walk_max_m, walk_max_turn_deg and walk_max_steps and short of the room's objects
        (_clear_way), the feet as far apart as now; None when an object leaves nothing to step."""
        c = self.config
        limit = math.radians(c.walk_max_turn_deg)
        dyaw = float(np.clip(dyaw, -limit, limit))
        steps = c.step_config  # the footsteps the walk needs, at the step limits: at most walk_max_steps
        needed = max(dx / steps.max_step_forward_m if dx > 0 else -dx / steps.max_step_backward_m,
                     abs(dy) / steps.max_step_side_m, abs(dyaw) / steps.max_turn_rad)
        step_scale = min(1.0, c.walk_max_steps / max(needed, 1e-9))
        scale = min(step_scale, c.walk_max_m / max(math.hypot(dx, dy), 1e-9))
        x, y, yaw = floor_compose(robot, (dx * scale, dy * scale, dyaw * step_scale))
        x, y = self._clear_way(robot, x, y)
        if _small(floor_relative(robot, (x, y, yaw)), c):
            return None
        left, right = soles or (flatten_sole(self.controller.robot.get_T_world_frame(f)) for f in SOLE_FRAMES)
        spacing = float(np.linalg.norm(left[:2, 3] - right[:2, 3]))
        R_goal = rot.rotation_about_z(yaw)
        goal = []
        for side_sign in (1.0, -1.0):  # left, right
            T = np.eye(4)
            T[:3, :3] = R_goal
            T[:2, 3] = np.array([x, y]) + R_goal[:2, :2] @ np.array([0.0, side_sign * spacing / 2])
            goal.append(T)
        return goal[0], goal[1]

    def _clear_way(self, robot: Stance, x: float, y: float) -> tuple[float, float]:
        """The walk's goal (x, y) pulled back along the straight way from the robot's stance to
        where the feet keep object_clearance_m from every object of the room (the circle round
        its footprint) and wall_clearance_m inside its walls; an object or a wall the robot
        already stands nearer to may be walked away from, not toward. The footstep planner knows
        no obstacles: walked into, the ball tripped the robot (bench/live_falls.py --room
        default), and so did a wall. `blocked_by` names what stopped the walk."""
        objects = self._object_circles()
        room = self.sim.scene.room
        start = np.array(robot[:2])
        way = np.array([x, y]) - start
        n = max(1, int(math.ceil(float(np.linalg.norm(way)) / 0.02)))
        last_clear = start
        for k in range(1, n + 1):
            point = start + way * (k / n)
            blocked = next((name for name, centre, radius in objects
                            if float(np.linalg.norm(point - centre)) < radius + self.config.object_clearance_m
                            and float(np.linalg.norm(point - centre)) < float(np.linalg.norm(start - centre)) - 1e-9),
                           None)
            if blocked is None and not room.contains_xy(point, self.config.wall_clearance_m):
                wall = _nearest_wall(room, point)
                if _wall_gap_m(room, point, wall) < _wall_gap_m(room, start, wall) - 1e-9:
                    blocked = wall
            if blocked is not None:
                if self.blocked_by != blocked:
                    log.info("live: the way is blocked by %s: the walk stops %.2f m short", blocked,
                             float(np.linalg.norm(np.array([x, y]) - last_clear)))
                self.blocked_by = blocked
                return float(last_clear[0]), float(last_clear[1])
            last_clear = point
        self.blocked_by = ""
        return x, y

    def _object_circles(self) -> list[tuple[str, np.ndarray, float]]:
        """(name, centre xy m, radius m) of each object of the room, where it is now."""
        poses = self.sim.object_poses()
        return [(name, np.asarray(poses[name][:2], float), 0.5 * math.hypot(obj.size[0], obj.size[1]))
                for name, obj in zip(self.sim.object_names, self.sim.scene.objects)]

    def _lag_m(self, joints_at: Callable[[float], np.ndarray], t: float) -> float:
        """The robot's stance's distance from the reference's now: in one world (reference_to_sim),
        or seen through the walk's anchor (0 without one)."""
        if self.reference_to_sim is None and self._walk_anchor is None:
            return 0.0
        try:
            now = _stance(*_checked_about_pelvis(joints_at(t), _frame_at(t)))
        except RetargetInputError:
            return self.reference_lag_m
        if self.reference_to_sim is not None:
            target = self.reference_to_sim(now)
        else:
            ref0, robot0 = self._walk_anchor
            target = floor_compose(robot0, floor_relative(ref0, now))
        dx, dy, _ = floor_relative(self._robot_stance(), target)
        return math.hypot(dx, dy)

    def _robot_stance(self) -> tuple[float, float, float]:
        """(x m, y m, heading rad) of the robot's soles as last measured: their midpoint, their mean heading."""
        return _soles_stance(*(self.controller.robot.get_T_world_frame(f) for f in SOLE_FRAMES))


Stance = FloorPose  # (x m, y m, heading rad) on the floor


def _wall_gap_m(room, xy: np.ndarray, wall: str) -> float:
    """How far xy (2,) is inside `wall` (engine.scene.WALL_NAMES: wall_px, wall_nx, wall_py, wall_ny), m."""
    axis = 0 if wall in ("wall_px", "wall_nx") else 1
    sign = 1.0 if wall in ("wall_px", "wall_py") else -1.0
    return room.size_m[axis] / 2 - sign * (float(xy[axis]) - room.center_xy[axis])


def _nearest_wall(room, xy: np.ndarray) -> str:
    """The wall (engine.scene.WALL_NAMES) xy (2,) is nearest to."""
    return min(WALL_NAMES, key=lambda wall: _wall_gap_m(room, xy, wall))


def _mean_heading(left: np.ndarray, right: np.ndarray) -> float:
    """The way two (4, 4) sole poses point: the circular mean of their yaws (rad)."""
    yaws = [yaw_of(T[:3, :3]) for T in (left, right)]
    return float(math.atan2(sum(map(math.sin, yaws)), sum(map(math.cos, yaws))))


def _soles_stance(left: np.ndarray, right: np.ndarray) -> Stance:
    """The stance of two (4, 4) sole poses: their midpoint (x, y m) and mean heading (rad)."""
    mid = 0.5 * (left[:2, 3] + right[:2, 3])
    return float(mid[0]), float(mid[1]), _mean_heading(left, right)


def _stance(joints: np.ndarray, pelvis_xy: np.ndarray) -> Stance:
    """SMPL joints' (24, 3, about their pelvis at pelvis_xy) stance: the ankles' midpoint and the feet's heading."""
    mid = pelvis_xy + 0.5 * (joints[SMPL_LEFT_ANKLE, :2] + joints[SMPL_RIGHT_ANKLE, :2])
    return float(mid[0]), float(mid[1]), feet_heading_rad(joints)


def _checked_about_pelvis(joints: np.ndarray, frame: int) -> tuple[np.ndarray, np.ndarray]:
    """((24, 3) SMPL joints moved so their pelvis is over the origin, checked by
    robot.retarget.check_joints (finite, within its 10 m, SMPL bone lengths; RetargetInputError
    naming `frame` otherwise), and the pelvis's (2,) xy they were moved from). A long session's
    plan walks far from the engine's origin (11.6 m after 140 s of prompts): only the body's
    own shape is checked, not where it stands."""
    joints = np.array(joints, np.float64)
    pelvis_xy = joints[0, :2].copy() if joints.shape == (24, 3) and np.isfinite(joints[0, :2]).all() else np.zeros(2)
    if joints.shape == (24, 3):
        joints[:, :2] -= pelvis_xy
    return check_joints(joints[None], frame)[0], pelvis_xy


def _small(d: Stance, config: LiveConfig) -> bool:
    return math.hypot(d[0], d[1]) < config.step_min_move_m and abs(d[2]) < math.radians(config.step_min_turn_deg)


def _smpl_sole(joints: np.ndarray, pelvis_xy: np.ndarray, side: int) -> np.ndarray:
    """(4, 4) a flat sole pose for SMPL joints' (24, 3, about their pelvis at pelvis_xy) foot
    `side` (0 left): midway between its ankle and its ball, as high as the foot is off the
    floor (robot.stand_in.foot_lift_m), pointing from the ankle to the ball."""
    ankle, ball = SMPL_FEET[side]
    d = joints[ball, :2] - joints[ankle, :2]
    T = np.eye(4)
    T[:3, :3] = rot.rotation_about_z(math.atan2(d[1], d[0]))
    T[:2, 3] = pelvis_xy + 0.5 * (joints[ankle, :2] + joints[ball, :2])
    T[2, 3] = max(foot_lift_m(joints, side), 0.0)
    return T


def _frame_at(t_s: float) -> int:
    return int(math.floor(t_s * REFERENCE_FPS + 1e-6))


def feet_heading_rad(joints: np.ndarray) -> float:
    """The way SMPL joints' (24, 3) feet point (rad about z, 0 = +x): the circular mean of
    both feet's ankle -> ball directions. A kick or a twist of the hips barely moves it;
    a turn of the whole body, or a step, does."""
    directions = joints[[SMPL_LEFT_FOOT, SMPL_RIGHT_FOOT], :2] - joints[[SMPL_LEFT_ANKLE, SMPL_RIGHT_ANKLE], :2]
    directions /= np.maximum(np.linalg.norm(directions, axis=-1, keepdims=True), 1e-9)
    mean = directions.sum(axis=0)
    return float(math.atan2(mean[1], mean[0]))
