"""Whole-body QP balance control of the simulated G1 with placo's DynamicsSolver (issue 7, stage 1).

Every control tick (250 Hz by default: two 2 ms physics steps) the measured state
(robot.sim.RobotState) is copied into a placo model and one dynamics QP is solved over
joint accelerations and contact wrenches; its joint torques go to the motors. The QP
is a sum of named tasks whose weights and gains all sit in `ControllerConfig`:

    task          frame / quantity             target
    left/right_foot   left_foot / right_foot   where the sole was at reset (planted); while the
                      (sole-centre frames)     reference says the foot supports, a SoleContact:
                                               four unilateral point contacts at the corners of
                                               the CoP rectangle, each in its friction pyramid
                                               (or placo's planar contact: `sole_contact`)
    com_xy        centre of mass, x y          capture-point (DCM) feedback: the ZMP the law asks
                                               for is clamped to the support polygon
    com_z         centre of mass, z            standing height + the reference's offset
    torso         torso_link orientation       the reference's (upright by default)
    posture       the 29 joints                the reference's joint angles (and rates)

plus the URDF's torque limits and joint limits as hard constraints, MuJoCo's joint
damping as a known force and its armature as rotor inertia.

Why corners and not placo's planar contact: a planar contact (Contact6D) bounds the CoP
and the sole's force but not its yaw moment, while the floor turns a sole only through
friction at its corners (MuJoCo's box sole touches at four). In single support the QP
then planned on yaw moments the floor could not give and the standing foot spun: of 12
kicks on one foot (1-2 s swings, 20-30 cm ahead) 1 held with planar contacts, 9 with
corner contacts (bench/balance_ladder.py has three of them). The corners cost about
0.2 ms more a solve; `ControllerConfig(sole_contact="planar")` keeps placo's planar contact.

Safety:
- a solve that fails (`success` False or non-finite torques) is retried once relaxed
  (torque limits off, CoM and torso weights lowered, contacts only on feet that touch);
  if that fails too the motors get PD + static gravity compensation toward the
  reference. Every fallback is counted and said (logging and `last_message`);
- a fall (trunk tilt or pelvis height past `ControllerConfig`'s thresholds, or
  `fall_after_failures_s` of failed solves) is returned as a `FallEvent`; the controller
  then only damps the joints until `reset` (robot.tracking.track and robot.live reset the simulation and go on);
- `estop()` holds the pose of that instant (PD + gravity compensation) until `release()`;
- torques are clipped to the URDF efforts; a non-finite reference raises
  `ControlReferenceError`, naming the field, and the previous reference stays.

    sim = SimulatedG1(realtime=False)
    ctrl = WholeBodyController()
    ctrl.reset(sim.observe())
    for _ in range(250):                                   # 1 s
        ctrl.set_reference(q_ref_joints)                   # optional, per tick
        sim.act(ctrl.step(sim.observe()))
        sim.step(ctrl.config.physics_steps_per_tick)

Who sets the reference each tick: robot.follower.ReferenceFollower, for `robot track`
(robot.tracking) and the live app (robot.live) alike.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from engine import rotations as rot
from engine.errors import EgoPriMoError
from robot import g1
from robot.sim import PDGains, RobotState
from robot.retarget import SIDES, convex_hull_ccw, yaw_of

log = logging.getLogger(__name__)

SOLE_FRAMES = ("left_foot", "right_foot")  # added to the URDF text at the sole centres
SOLE_IN_ANKLE_M = (0.0383, 0.0, -0.0354)  # sole centre (bottom face of g1.sole_box) in *_ankle_roll_link
GRAVITY_M_S2 = 9.81
KEYPOINT_FRAMES = ("left_knee_link", "right_knee_link", "left_elbow_link", "right_elbow_link",
                   "left_wrist_yaw_link", "right_wrist_yaw_link", "head_link")


class ControlReferenceError(EgoPriMoError, ValueError):
    """A reference given to the controller is unusable (wrong shape or non-finite); names
    the field. The controller keeps the previous reference."""

    def __init__(self, field_name: str, problem: str):
        self.field = field_name
        super().__init__(f"controller reference field '{field_name}': {problem}; the previous reference is kept")


@dataclass(frozen=True)
class ControllerConfig:
    """Every weight, gain and threshold of the balance controller (units in the names;
    weights are soft-task weights of placo's QP, gains kp in 1/s^2, kd in 1/s)."""

    physics_steps_per_tick: int = 2  # 2 x 2 ms = 4 ms: 250 Hz control
    # feet: soft frame tasks on the sole frames + SoleContacts (point contacts at the CoP rectangle's corners)
    foot_priority: str = "soft"
    foot_position_weight: float = 1e3
    foot_orientation_weight: float = 1e3
    swing_foot_weight: float = 1e2  # a foot whose contact is off while the feet stay planted
    step_swing_weight: float = 1e3  # a step's swing foot following the walk pattern
    touchdown_reach_m: float = 0.01  # a step's foot that should be down but is not reaches this far below the floor
    foot_kp: float = 1000.0
    sole_length_m: float = 0.18  # CoP rectangle: the corner contacts (the sole box is 0.208 x 0.0756 m)
    sole_width_m: float = 0.065
    friction_coefficient: float = 0.8  # the floor's is 1.0
    sole_contact: str = "corners"  # "corners" or "planar" (SoleContact); planar: 1 of 12 single-support kicks held
    contact_moment_weight: float = 1e-3  # a planar contact's cost on its moments
    corner_force_weight: float = 1e-5  # a small cost on the corner forces spreads them (1e-4 fell in 4 s of walking
    # backward, 1e-6 to 1e-8 and 0 fell at 23 s of it; 1e-5 holds)
    # a cost on the corners' sideways forces: without it the QP held the standing soles with steady sideways
    # forces under which MuJoCo's soft friction let them creep apart (3.2 cm in 100 s; an idle live robot fell once
    # its stance had widened, ~110 s); 1e-3: 0.4 mm in 100 s. (MuJoCo's noslip solver stopped the creep too, but the
    # ladder's 1 s single-support kick then fell; with this weight it holds, and so does its 2 s kick)
    corner_tangential_weight: float = 1e-3
    # centre of mass
    com_priority: str = "soft"
    com_xy_weight: float = 10.0
    com_z_weight: float = 10.0
    com_z_kp: float = 100.0
    dcm_gain_1_s: float = 20.0  # capture-point law: d(xi)/dt = -k (xi - xi_ref)
    support_margin_m: float = 0.02  # the commanded ZMP and the CoM target stay this far inside the soles
    # the capture-point law's gain while walking (it tracks the plan's): at 3, 5 of 10 diagonal and side walks of
    # 0.4-1 m (walk_motion, offline) fell, and the live robot fell in side steps; at 4.5, 6 and 10 none
    step_dcm_gain_1_s: float = 6.0
    step_support_margin_m: float = 0.01  # ... and its ZMP margin
    com_z_offset_range_m: tuple[float, float] = (-0.25, 0.05)  # the reference's CoM height offset is clipped to this
    # torso and posture
    torso_weight: float = 1.0
    torso_kp: float = 100.0
    posture_priority: str = "soft"
    posture_weight: float = 1e-2
    posture_kp: float = 50.0
    torque_cost: float = 1e-3
    # relaxed re-solve and PD fallback
    relaxed_weight_scale: float = 0.1  # CoM and torso weights in the relaxed re-solve
    fallback_gains: PDGains = field(default_factory=PDGains)
    fall_after_failures_s: float = 0.05  # this long of consecutive failed solves is a fall
    # fall detection
    max_trunk_tilt_deg: float = 60.0  # pelvis z axis from the world z (bend_down tilts the pelvis 45 deg)
    min_pelvis_height_m: float = 0.45
    fallen_damping_nm_s_per_rad: float = 2.0  # after a fall, until reset: damping only

    def __post_init__(self):
        if self.sole_contact not in ("corners", "planar"):
            raise ValueError(f"ControllerConfig.sole_contact must be 'corners' or 'planar', got {self.sole_contact!r}")
        for name in ("foot_priority", "com_priority", "posture_priority"):
            if getattr(self, name) not in ("soft", "hard"):
                raise ValueError(f"ControllerConfig.{name} must be 'soft' or 'hard', got {getattr(self, name)!r}")
        if self.physics_steps_per_tick < 1:
            raise ValueError(f"ControllerConfig.physics_steps_per_tick must be >= 1, got {self.physics_steps_per_tick}")
        positive = ("foot_position_weight", "foot_orientation_weight", "swing_foot_weight", "sole_length_m",
                    "sole_width_m", "friction_coefficient", "step_swing_weight", "step_dcm_gain_1_s", "com_xy_weight", "com_z_weight", "com_z_kp",
                    "dcm_gain_1_s", "torso_weight", "torso_kp", "posture_weight", "posture_kp",
                    "max_trunk_tilt_deg", "min_pelvis_height_m", "fall_after_failures_s")
        bad = {n: getattr(self, n) for n in positive if not (math.isfinite(getattr(self, n)) and getattr(self, n) > 0)}
        if bad:
            raise ValueError(f"ControllerConfig: these must be positive finite numbers: {bad}")
        if 2 * self.support_margin_m >= self.sole_width_m:
            raise ValueError(f"ControllerConfig.support_margin_m {self.support_margin_m} m leaves nothing of a "
                             f"{self.sole_width_m} m wide sole")

    @property
    def control_dt_s(self) -> float:
        return self.physics_steps_per_tick * g1.TIMESTEP_S


@dataclass(frozen=True)
class FallEvent:
    """The robot fell at `time_s`: why (`reason`), with the trunk tilt (deg) and pelvis height (m)."""

    time_s: float
    reason: str
    trunk_tilt_deg: float
    pelvis_height_m: float


@dataclass(frozen=True)
class StepTargets:
    """Where a walk wants the feet and the balance at one instant (world frame), from a
    walk pattern (robot.stepping.WalkPlan.targets). supports: (left, right) feet the plan
    stands on; a supporting foot stays where it touched down, a swinging one follows
    T_world_sole / v_world_sole_m_s. dcm_xy_m / zmp_xy_m: the plan's capture point and
    ZMP, which the capture-point law tracks."""

    T_world_sole: tuple[np.ndarray, np.ndarray]  # (4, 4) left, right sole-centre targets
    v_world_sole_m_s: tuple[np.ndarray, np.ndarray]  # (3,) their velocities
    supports: tuple[bool, bool]
    dcm_xy_m: np.ndarray  # (2,)
    zmp_xy_m: np.ndarray  # (2,)
    R_world_trunk: np.ndarray  # (3, 3)
    dcm_gain_1_s: float | None = None  # the capture-point law's gain (None: ControllerConfig.step_dcm_gain_1_s)


def trunk_tilt_deg(base_quat_wxyz: np.ndarray) -> float:
    """Angle (deg) between the pelvis z axis and the world z axis."""
    R_world_pelvis = rot.quat_wxyz_to_matrix(np.asarray(base_quat_wxyz, float))
    return math.degrees(math.acos(min(max(float(R_world_pelvis[2, 2]), -1.0), 1.0)))


@dataclass(frozen=True)
class FallDetector:
    """A fall is a trunk tilt (pelvis z axis vs world z) over `max_tilt_deg` or a pelvis
    lower than `min_pelvis_height_m`."""

    max_tilt_deg: float = 45.0
    min_pelvis_height_m: float = 0.45

    def check(self, state: RobotState) -> FallEvent | None:
        tilt_deg = trunk_tilt_deg(state.base_quat_wxyz)
        height_m = float(state.base_pos_m[2])
        reasons = []
        if tilt_deg > self.max_tilt_deg:
            reasons.append(f"trunk tilt {tilt_deg:.0f} deg > {self.max_tilt_deg:.0f} deg")
        if height_m < self.min_pelvis_height_m:
            reasons.append(f"pelvis height {height_m:.2f} m < {self.min_pelvis_height_m:.2f} m")
        if not reasons:
            return None
        return FallEvent(float(state.time_s), "; ".join(reasons), tilt_deg, height_m)


# ----------------------------------------------------------------------------- the placo model


CORNER_SIGNS = ((1, 1), (1, -1), (-1, -1), (-1, 1))  # the CoP rectangle's corners (x, y) in the sole frame


def corner_frame(side: str, k: int) -> str:
    return f"{side}_foot_corner{k}"


def g1_urdf_with_soles(contact_rectangle_m: tuple[float, float] | None = None) -> tuple[str, str]:
    """(URDF folder, URDF text) of the G1 for placo (no meshes) with fixed frames
    `left_foot` / `right_foot` at the sole centres (z up), and, given contact_rectangle_m
    (length, width), `{side}_foot_corner{k}` at its corners (CORNER_SIGNS), for the
    corner contacts."""
    urdf = g1.g1_urdf_path()
    text = g1.g1_urdf_for_placo(urdf)
    x, y, z = SOLE_IN_ANKLE_M
    frames = [(f"{side}_foot", side, x, y) for side in SIDES]
    if contact_rectangle_m is not None:
        half_x, half_y = contact_rectangle_m[0] / 2, contact_rectangle_m[1] / 2
        frames += [(corner_frame(side, k), side, x + sx * half_x, y + sy * half_y)
                   for side in SIDES for k, (sx, sy) in enumerate(CORNER_SIGNS)]
    extra = "".join(
        f'<link name="{name}"/><joint name="{name}_fixed" type="fixed">'
        f'<origin xyz="{fx} {fy} {z}" rpy="0 0 0"/><parent link="{side}_ankle_roll_link"/>'
        f'<child link="{name}"/></joint>\n' for name, side, fx, fy in frames)
    return str(urdf.parent), text.replace("</robot>", extra + "</robot>")


@lru_cache(maxsize=4)
def _urdf(contact_rectangle_m: tuple[float, float] | None) -> tuple[str, str]:
    return g1_urdf_with_soles(contact_rectangle_m)


def load_g1_placo_with_soles(contact_rectangle_m: tuple[float, float] | None = None):
    """A placo RobotWrapper of the G1 with sole frames (and corner frames of
    contact_rectangle_m, see g1_urdf_with_soles) and MuJoCo's armature as rotor inertia."""
    import placo

    root, text = _urdf(None if contact_rectangle_m is None else tuple(float(v) for v in contact_rectangle_m))
    robot = placo.RobotWrapper(root, placo.Flags.ignore_collisions, text)
    names = tuple(robot.joint_names())
    if names != g1.JOINT_NAMES:
        raise g1.G1AssetsNotFoundError(f"placo reads joints {names}, expected robot.g1.JOINT_NAMES")
    for name in g1.JOINT_NAMES:
        robot.set_rotor_inertia(name, g1.ARMATURE_KG_M2)
    return robot


def flatten_sole(T: np.ndarray) -> np.ndarray:
    """(4, 4) a sole pose put flat on the floor: its heading and xy kept, z = 0."""
    T = np.asarray(T, float)
    out = np.eye(4)
    out[:3, :3] = rot.rotation_about_z(yaw_of(T[:3, :3]))
    out[:2, 3] = T[:2, 3]
    return out


def _checked_array(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    """`value` as a float array of `shape`, or ControlReferenceError naming the field (and,
    for a (29,) joint vector, the joints) when the shape is wrong or a value is not finite."""
    array = np.asarray(value, dtype=float)
    if array.shape != shape:
        raise ControlReferenceError(name, f"must have shape {shape}, got {array.shape}")
    bad = np.flatnonzero(~np.isfinite(array))
    if bad.size:
        where = (", ".join(f"{g1.JOINT_NAMES[i]} (index {i}) = {array[i]}" for i in bad[:5])
                 if shape == (len(g1.JOINT_NAMES),) else f"flat indices {bad.tolist()}")
        raise ControlReferenceError(name, f"non-finite values at {where}")
    return array


def _check_step_targets(steps: StepTargets) -> None:
    """Raise ControlReferenceError naming the first StepTargets field of a wrong shape or non-finite."""
    for name, shape in (("T_world_sole", (2, 4, 4)), ("v_world_sole_m_s", (2, 3)), ("dcm_xy_m", (2,)),
                        ("zmp_xy_m", (2,)), ("R_world_trunk", (3, 3))):
        _checked_array(f"steps.{name}", getattr(steps, name), shape)
    if len(steps.supports) != 2 or not any(steps.supports):
        raise ControlReferenceError("steps.supports", f"must be (left, right) with at least one foot down, got {steps.supports}")


def _clamp_to_polygon(p: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """The point of the convex CCW `polygon` (K, 2) nearest to `p` (2,) (p itself if inside)."""
    edges = np.concatenate([polygon[1:], polygon[:1]]) - polygon  # (K, 2)
    rel = p - polygon
    if np.all(edges[:, 0] * rel[:, 1] - edges[:, 1] * rel[:, 0] >= 0):
        return p
    t = np.clip(np.sum(rel * edges, axis=1) / np.maximum(np.sum(edges * edges, axis=1), 1e-12), 0.0, 1.0)
    candidates = polygon + t[:, None] * edges  # (K, 2)
    return candidates[np.argmin(np.linalg.norm(candidates - p, axis=1))]


# ----------------------------------------------------------------------------- the controller


class SoleContact:
    """One sole's contact with the floor, on or off (`active`), in the form
    ControllerConfig.sole_contact names: "corners" (default), unilateral point contacts at
    the four corners of the CoP rectangle, on position tasks held where the sole is planted
    (`hold`), whose friction pyramids bound the sole's yaw moment as the floor does; or
    "planar", placo's planar contact on the sole's frame task (Contact6D: the CoP in the
    rectangle, the force in its pyramid, the yaw moment unbounded), about 0.2 ms a solve
    cheaper (`egoprimo bench --only control`)."""

    def __init__(self, solver, side: str, foot_task, config: "ControllerConfig"):
        self.side, self._config = side, config
        self._planar, self._tasks, self._corners = None, [], []
        if config.sole_contact == "planar":
            self._planar = solver.add_planar_contact(foot_task)
            self._planar.length, self._planar.width, self._planar.mu = (config.sole_length_m, config.sole_width_m,
                                                                         config.friction_coefficient)
            self._planar.weight_moments, self._planar.weight_forces, self._planar.weight_tangentials = (
                config.contact_moment_weight, 0.0, 0.0)
        else:
            for k in range(len(CORNER_SIGNS)):
                task = solver.add_position_task(corner_frame(side, k), np.zeros(3))
                task.kp = config.foot_kp
                corner = solver.add_point_contact(task)
                corner.unilateral, corner.mu, corner.weight_forces = (True, config.friction_coefficient,
                                                                      config.corner_force_weight)
                corner.weight_tangentials = config.corner_tangential_weight
                self._tasks.append(task)
                self._corners.append(corner)
        self._active, self._priority = True, config.foot_priority
        self._configure()

    @property
    def active(self) -> bool:
        return self._active

    @active.setter
    def active(self, on: bool) -> None:
        self.set(on, self._priority)

    def set(self, on: bool, priority: str) -> None:
        """Switch the contact on or off, its corner tasks at `priority` ("soft" or "hard":
        ControllerConfig.foot_priority; the relaxed re-solve softens them). The placo
        objects are touched only on a change (this runs every control tick)."""
        if (bool(on), priority) != (self._active, self._priority):
            self._active, self._priority = bool(on), priority
            self._configure()

    def _configure(self) -> None:
        if self._planar is not None:
            self._planar.active = self._active
        weight = self._config.foot_position_weight if self._active else 0.0
        for k, (task, corner) in enumerate(zip(self._tasks, self._corners)):
            corner.active = self._active
            task.configure(f"{self.side}_corner{k}", self._priority, weight)

    def hold(self, T_world_sole: np.ndarray) -> None:
        """Hold the corners where they are on a sole at T_world_sole (4, 4)."""
        half = np.array([self._config.sole_length_m / 2, self._config.sole_width_m / 2])
        for task, (sx, sy) in zip(self._tasks, CORNER_SIGNS):
            task.target_world = T_world_sole[:3, :3] @ np.array([sx * half[0], sy * half[1], 0.0]) + T_world_sole[:3, 3]


@dataclass
class ControllerTasks:
    """The named tasks and contacts of the QP (placo objects)."""

    feet: dict  # side -> DynamicsFrameTask on the sole frame
    contacts: dict  # side -> SoleContact
    com_xy: object
    com_z: object
    torso: object
    posture: object


@dataclass
class ControllerStats:
    """Counters since construction (not cleared by reset)."""

    ticks: int = 0
    qp_failures: int = 0  # ticks whose first solve failed
    relaxed_solves: int = 0  # ... of which the relaxed re-solve succeeded
    pd_fallbacks: int = 0  # ... of which the PD + gravity fallback drove the motors
    falls: int = 0
    solve_times_s: list = field(default_factory=list)


class WholeBodyController:
    """placo DynamicsSolver balance controller for the G1; see the module docstring.

    reset(state) captures the feet and the standing CoM; set_reference(...) sets what to
    track; step(state) -> (29,) torques N m (JOINT_NAMES order, within the URDF efforts).
    `fall` is the FallEvent once fallen (None otherwise); `last_message` says what the
    last fallback did."""

    def __init__(self, config: ControllerConfig = ControllerConfig()):
        import placo

        self._placo = placo
        self.config = config
        self.robot = load_g1_placo_with_soles(
            (config.sole_length_m, config.sole_width_m) if config.sole_contact == "corners" else None)
        self._q_idx = np.array([self.robot.get_joint_offset(n) for n in g1.JOINT_NAMES])
        self._v_idx = np.array([self.robot.get_joint_v_offset(n) for n in g1.JOINT_NAMES])
        self.torque_limits_nm = np.asarray(self.robot.model.effortLimit)[self._v_idx].copy()  # (29,)
        self._joint_limits = np.array([self.robot.get_joint_limits(n) for n in g1.JOINT_NAMES])  # (29, 2)
        self.stand_joint_pos_rad = np.array([g1.STAND_JOINT_ANGLES_RAD.get(n, 0.0) for n in g1.JOINT_NAMES])
        self.fall_detector = FallDetector(config.max_trunk_tilt_deg, config.min_pelvis_height_m)
        self.stats = ControllerStats()
        self.last_message = ""
        self._extra_force = np.zeros(self.robot.model.nv)
        self._build_solver()
        self._q_ref = self.stand_joint_pos_rad.copy()
        self._qd_ref = np.zeros(len(g1.JOINT_NAMES))
        self._com_offset = np.zeros(3)
        self._R_world_torso_ref = np.eye(3)
        self._contacts_ref = (True, True)
        self._steps: StepTargets | None = None
        self._last_tau = np.zeros(len(g1.JOINT_NAMES))
        self._last_qp_tau: np.ndarray | None = None
        self._hold_q: np.ndarray | None = None
        self._failure_run = 0
        self.fall: FallEvent | None = None
        self.com_stand_m = np.zeros(3)
        self.T_world_sole_start: dict[str, np.ndarray] = {}
        self._planted: dict[str, np.ndarray] = {}  # side -> where a supporting sole is held (it touched down there)

    # -- the QP, built once from named tasks
    def _build_solver(self) -> None:
        c, placo = self.config, self._placo
        self.robot.update_kinematics()
        s = self.solver = placo.DynamicsSolver(self.robot)
        s.dt = c.control_dt_s
        s.mask_fbase(False)
        s.enable_torque_limits(True)
        s.enable_joint_limits(True)
        s.enable_velocity_limits(False)
        s.torque_cost = c.torque_cost
        s.gravity_only = False
        feet, contacts = {}, {}
        for side, frame in zip(SIDES, SOLE_FRAMES):
            task = s.add_frame_task(frame, self.robot.get_T_world_frame(frame))
            task.configure(f"{side}_foot", c.foot_priority, c.foot_position_weight, c.foot_orientation_weight)
            task.position().kp = task.orientation().kp = c.foot_kp
            feet[side], contacts[side] = task, SoleContact(s, side, task, c)
        com_xy = s.add_com_task(self.robot.com_world())
        com_xy.mask.set_axises("xy", "task")
        com_xy.configure("com_xy", c.com_priority, c.com_xy_weight)
        com_xy.kp, com_xy.kd = 0.0, 0.0  # the DCM law is the feed-forward acceleration
        com_z = s.add_com_task(self.robot.com_world())
        com_z.mask.set_axises("z", "task")
        com_z.configure("com_z", c.com_priority, c.com_z_weight)
        com_z.kp = c.com_z_kp
        torso = s.add_orientation_task("torso_link", np.eye(3))
        torso.configure("torso", "soft", c.torso_weight)
        torso.kp = c.torso_kp
        posture = s.add_joints_task()
        posture.set_joints({n: g1.STAND_JOINT_ANGLES_RAD.get(n, 0.0) for n in g1.JOINT_NAMES})
        posture.configure("posture", c.posture_priority, c.posture_weight)
        posture.kp = c.posture_kp
        self.tasks = ControllerTasks(feet, contacts, com_xy, com_z, torso, posture)

    # -- state
    def _load_state(self, state: RobotState) -> None:
        """Copy a RobotState (world-frame velocities) into placo's q, qd (local base velocities)."""
        q, qd = self.robot.state.q.copy(), self.robot.state.qd.copy()
        w, x, y, z = state.base_quat_wxyz
        R_world_pelvis = np.asarray(rot.quat_wxyz_to_matrix(np.asarray(state.base_quat_wxyz, float)))
        q[0:3] = state.base_pos_m
        q[3:7] = (x, y, z, w)  # placo/pinocchio: quat xyzw
        qd[0:3] = R_world_pelvis.T @ state.base_lin_vel_m_s
        qd[3:6] = R_world_pelvis.T @ state.base_ang_vel_rad_s
        q[self._q_idx] = state.joint_pos_rad
        qd[self._v_idx] = state.joint_vel_rad_s
        self.robot.state.q, self.robot.state.qd = q, qd
        self.robot.update_kinematics()

    def reset(self, state: RobotState) -> None:
        """Start from `state`: the feet are planted where they are (flattened, on z = 0),
        the CoM target is the measured CoM, the reference is the current pose; clears
        estop and fall."""
        self._load_state(state)
        for side, frame in zip(SIDES, SOLE_FRAMES):
            T = flatten_sole(self.robot.get_T_world_frame(frame))
            self.T_world_sole_start[side] = T
            self._planted[side] = T.copy()
            self.tasks.feet[side].T_world_frame = T
            self.tasks.contacts[side].set(True, self.config.foot_priority)
            self.tasks.contacts[side].hold(T)
        self.com_stand_m = self.robot.com_world().copy()
        self._q_ref = np.clip(np.asarray(state.joint_pos_rad, float), *self._joint_limits.T)
        self._qd_ref = np.zeros(len(g1.JOINT_NAMES))
        self._com_offset = np.zeros(3)
        yaw = yaw_of(self.robot.get_T_world_frame("pelvis")[:3, :3])
        self._R_world_torso_ref = rot.rotation_about_z(yaw)
        self._contacts_ref = (True, True)
        self._steps = None
        self._last_tau = np.zeros(len(g1.JOINT_NAMES))
        self._last_qp_tau: np.ndarray | None = None  # the last successful solve's torques
        self._hold_q = None
        self._failure_run = 0
        self.fall = None

    # -- the reference
    def set_reference(self, q_ref_joints: np.ndarray, qd_ref_joints: np.ndarray | None = None,
                      com_offset_m: np.ndarray | None = None, R_world_torso: np.ndarray | None = None,
                      contacts: Sequence[bool] = (True, True), steps: StepTargets | None = None) -> None:
        """What to track from the next step on. q_ref_joints: (29,) rad, JOINT_NAMES order
        (clipped to the joint limits); qd_ref_joints: (29,) rad/s (default 0);
        com_offset_m: (3,) CoM target minus the standing CoM of `reset` (world; z clipped to
        `com_z_offset_range_m`, xy clamped inside the support polygon); R_world_torso:
        (3, 3) torso orientation (default upright, the heading at reset); contacts:
        (left, right) feet in support (a foot whose contact is off keeps its task, lighter;
        its contact comes back on only once it touches); steps: a walk's targets at this
        instant (StepTargets: its supports replace `contacts`, its swing feet, capture
        point and trunk orientation replace the planted feet, the standing CoM and
        R_world_torso). Raises ControlReferenceError,
        naming the field, on a wrong shape or a non-finite value; the previous reference stays."""
        n = len(g1.JOINT_NAMES)
        fields = {"q_ref_joints": (q_ref_joints, (n,)), "qd_ref_joints": (qd_ref_joints, (n,)),
                  "com_offset_m": (com_offset_m, (3,)), "R_world_torso": (R_world_torso, (3, 3))}
        checked = {name: None if value is None else _checked_array(name, value, shape)
                   for name, (value, shape) in fields.items()}
        if steps is not None:
            _check_step_targets(steps)
            contacts = steps.supports
        contacts = tuple(bool(c) for c in contacts)
        if len(contacts) != 2:
            raise ControlReferenceError("contacts", f"must be (left, right), got {contacts}")
        if not any(contacts):
            raise ControlReferenceError("contacts", "at least one foot must support (stage 1 has no flight)")
        self._q_ref = np.clip(checked["q_ref_joints"], *self._joint_limits.T)
        self._qd_ref = checked["qd_ref_joints"] if checked["qd_ref_joints"] is not None else np.zeros(n)
        self._com_offset = checked["com_offset_m"] if checked["com_offset_m"] is not None else np.zeros(3)
        if checked["R_world_torso"] is not None:
            self._R_world_torso_ref = checked["R_world_torso"]
        self._contacts_ref = contacts
        self._steps = steps

    # -- safety
    def estop(self) -> None:
        """Hold the current pose (PD + the last QP torque as gravity feed-forward) until `release()`."""
        self._hold_q = np.asarray(self.robot.state.q[self._q_idx], float).copy()
        self.last_message = "e-stop: holding the pose"
        log.warning(self.last_message)

    def release(self) -> None:
        """Leave the e-stop; the QP takes over again from the next step."""
        self._hold_q = None

    @property
    def estopped(self) -> bool:
        return self._hold_q is not None

    # -- the control tick
    def step(self, state: RobotState) -> np.ndarray:
        """One control tick: (29,) torques N m, JOINT_NAMES order, finite and within the URDF efforts."""
        c = self.config
        self._load_state(state)
        self.stats.ticks += 1
        qd_joints = np.asarray(state.joint_vel_rad_s, float)
        if self.fall is None:
            self.fall = self.fall_detector.check(state)
            if self.fall is not None:
                self._report_fall()
        if self.fall is not None:
            return self._finish(-c.fallen_damping_nm_s_per_rad * qd_joints)
        if self._hold_q is not None:
            return self._finish(self._pd_gravity(self._hold_q, state))
        self._update_targets(state)
        self._extra_force[6:] = g1.DAMPING_NM_S_PER_RAD * self.robot.state.qd[6:]
        self.solver.extra_force = self._extra_force
        t0 = time.perf_counter()
        tau = self._solve()
        self.stats.solve_times_s.append(time.perf_counter() - t0)
        if tau is not None:
            self._failure_run = 0
            self._last_qp_tau = np.clip(tau, -self.torque_limits_nm, self.torque_limits_nm)
            return self._finish(tau)
        self.stats.qp_failures += 1
        self._failure_run += 1
        tau = self._relaxed_solve(state)
        if tau is not None:
            self.stats.relaxed_solves += 1
            self.last_message = f"t={state.time_s:.3f} s: QP infeasible, the relaxed re-solve drove the motors"
        else:
            self.stats.pd_fallbacks += 1
            tau = self._pd_gravity(self._q_ref, state)
            self.last_message = (f"t={state.time_s:.3f} s: QP and relaxed QP infeasible, PD + gravity "
                                 "compensation toward the reference drove the motors")
        log.warning(self.last_message)
        if self._failure_run * c.control_dt_s >= c.fall_after_failures_s:
            self.fall = FallEvent(float(state.time_s), f"{self._failure_run} consecutive failed solves",
                                  *self._tilt_height(state))
            self._report_fall()
        return self._finish(tau)

    def _update_targets(self, state: RobotState) -> None:
        c, t, steps = self.config, self.tasks, self._steps
        feet_down = state.foot_contact
        active = []
        for i, (side, frame) in enumerate(zip(SIDES, SOLE_FRAMES)):
            contact, task = t.contacts[side], t.feet[side]
            was_active = contact.active
            # a contact switches on at measured touchdown, never on the clock
            contact.active = self._contacts_ref[i] and (contact.active or bool(feet_down[i]))
            if contact.active and not was_active:  # touchdown: the foot is held where it landed
                self._planted[side] = flatten_sole(self.robot.get_T_world_frame(frame))
                contact.hold(self._planted[side])
            if contact.active or steps is None:
                task.T_world_frame = self._planted[side]
                task.position().dtarget_world = np.zeros(3)
                w_pos, w_ori = ((c.foot_position_weight, c.foot_orientation_weight) if contact.active
                                else (c.swing_foot_weight, c.swing_foot_weight))
            else:  # a step's swing foot follows the plan; once the plan has it down, it reaches below the floor
                T = steps.T_world_sole[i].copy()
                if steps.supports[i]:
                    T[2, 3] = -c.touchdown_reach_m
                task.T_world_frame = T
                task.position().dtarget_world = np.asarray(steps.v_world_sole_m_s[i], float)
                w_pos = w_ori = c.step_swing_weight
            task.configure(f"{side}_foot", c.foot_priority, w_pos, w_ori)
            active.append(contact.active)
        if not any(active):  # never leave the QP without support while the robot stands
            for side in SIDES:
                t.contacts[side].active = True
        margin = c.support_margin_m if steps is None else c.step_support_margin_m
        polygon = self._support_polygon(margin_m=margin)
        com = self.robot.com_world()
        dcom = self.robot.com_jacobian() @ self.robot.state.qd
        offset_z = float(np.clip(self._com_offset[2], *c.com_z_offset_range_m))
        com_ref = self.com_stand_m + np.array([self._com_offset[0], self._com_offset[1], offset_z])
        com_ref[:2] = _clamp_to_polygon(com_ref[:2], polygon)
        omega = math.sqrt(GRAVITY_M_S2 / max(com[2], 0.2))
        dcm = com[:2] + dcom[:2] / omega
        # capture-point law: d(xi)/dt = d(xi_ref)/dt - k (xi - xi_ref); standing, xi_ref = zmp_ref = the CoM target
        if steps is None:
            dcm_ref, zmp_ref, gain = com_ref[:2], com_ref[:2], c.dcm_gain_1_s
        else:
            dcm_ref, zmp_ref = steps.dcm_xy_m, steps.zmp_xy_m
            gain = c.step_dcm_gain_1_s if steps.dcm_gain_1_s is None else steps.dcm_gain_1_s
        zmp = _clamp_to_polygon(zmp_ref + (1.0 + gain / omega) * (dcm - dcm_ref), polygon)
        t.com_xy.target_world = com
        t.com_xy.dtarget_world = dcom
        t.com_xy.ddtarget_world = np.array([*(omega ** 2 * (com[:2] - zmp)), 0.0])
        t.com_z.target_world = com_ref
        t.com_z.dtarget_world = np.zeros(3)
        t.torso.R_world_frame = self._R_world_torso_ref if steps is None else steps.R_world_trunk
        for name, q, qd in zip(g1.JOINT_NAMES, self._q_ref, self._qd_ref):
            t.posture.set_joint(name, float(q), float(qd), 0.0)

    def _support_polygon(self, margin_m: float) -> np.ndarray:
        """(K, 2) CCW hull of the active soles' CoP rectangles, shrunk by margin_m."""
        c = self.config
        half = np.array([c.sole_length_m / 2 - margin_m, c.sole_width_m / 2 - margin_m])
        corners_sole = np.array(CORNER_SIGNS, float) * half  # (4, 2) in the sole's plane
        corners = []
        for side, frame in zip(SIDES, SOLE_FRAMES):
            if self.tasks.contacts[side].active:
                T = self.robot.get_T_world_frame(frame)
                corners.append(corners_sole @ T[:2, :2].T + T[:2, 3])  # (4, 2) world xy
        return convex_hull_ccw(np.concatenate(corners))

    def _solve(self) -> np.ndarray | None:
        try:
            res = self.solver.solve(False)
        except RuntimeError as error:  # placo raises on some degenerate problems
            self.last_message = f"QP raised: {error}"
            return None
        if not res.success:
            return None
        tau = np.asarray(res.tau)[self._v_idx]
        return tau if np.all(np.isfinite(tau)) else None

    def _relaxed_solve(self, state: RobotState) -> np.ndarray | None:
        """Soft everything, lighter CoM and torso, no torque or joint limits (the torques are
        clipped, the joints stop at MuJoCo's ranges), contacts only on feet that touch; the
        tasks and limits are restored afterwards."""
        c, t = self.config, self.tasks
        k = c.relaxed_weight_scale
        was_active = {side: t.contacts[side].active for side in SIDES}
        for i, side in enumerate(SIDES):
            t.contacts[side].set(was_active[side] and bool(state.foot_contact[i]), "soft")
            t.feet[side].configure(f"{side}_foot", "soft", c.foot_position_weight, c.foot_orientation_weight)
        t.com_xy.configure("com_xy", "soft", k * c.com_xy_weight)
        t.com_z.configure("com_z", "soft", k * c.com_z_weight)
        t.torso.configure("torso", "soft", k * c.torso_weight)
        t.posture.configure("posture", "soft", c.posture_weight)
        self.solver.enable_torque_limits(False)
        self.solver.enable_joint_limits(False)  # a joint measured past its limit makes the braking constraint infeasible
        try:
            return self._solve()
        finally:
            self.solver.enable_torque_limits(True)
            self.solver.enable_joint_limits(True)
            for side in SIDES:
                t.contacts[side].set(was_active[side], c.foot_priority)
                t.feet[side].configure(f"{side}_foot", c.foot_priority, c.foot_position_weight,
                                       c.foot_orientation_weight)
            t.com_xy.configure("com_xy", c.com_priority, c.com_xy_weight)
            t.com_z.configure("com_z", c.com_priority, c.com_z_weight)
            t.torso.configure("torso", "soft", c.torso_weight)
            t.posture.configure("posture", c.posture_priority, c.posture_weight)

    def _pd_gravity(self, q_target: np.ndarray, state: RobotState) -> np.ndarray:
        """PD toward q_target (config.fallback_gains) + a gravity feed-forward: the last
        successful QP torque (it balanced the robot on its actual support), or, before any,
        static gravity compensation on the one foot in contact (none with two: the static
        model would put all the weight on one foot)."""
        gains = self.config.fallback_gains
        if self._last_qp_tau is not None:
            feed_forward = self._last_qp_tau
        elif sum(state.foot_contact) == 1:
            support = SOLE_FRAMES[int(state.foot_contact[1])]
            feed_forward = np.asarray(self.robot.static_gravity_compensation_torques(support))[self._v_idx]
        else:
            feed_forward = np.zeros(len(g1.JOINT_NAMES))
        tau = (gains.kp() * (q_target - np.asarray(state.joint_pos_rad, float))
               - gains.kd() * np.asarray(state.joint_vel_rad_s, float) + feed_forward)
        return tau if np.all(np.isfinite(tau)) else self._last_tau

    def _finish(self, tau: np.ndarray) -> np.ndarray:
        tau = np.clip(np.asarray(tau, float), -self.torque_limits_nm, self.torque_limits_nm)  # +-inf: the limit
        tau[np.isnan(tau)] = 0.0
        self._last_tau = tau
        return tau.copy()

    def _tilt_height(self, state: RobotState) -> tuple[float, float]:
        return trunk_tilt_deg(state.base_quat_wxyz), float(state.base_pos_m[2])

    def _report_fall(self) -> None:
        self.stats.falls += 1
        self.last_message = f"fall at t={self.fall.time_s:.3f} s: {self.fall.reason}; damping only until reset"
        log.warning(self.last_message)

    # -- measurements
    def sole_positions_m(self) -> dict[str, np.ndarray]:
        """World position of each sole centre at the last loaded state."""
        return {side: self.robot.get_T_world_frame(frame)[:3, 3].copy() for side, frame in zip(SIDES, SOLE_FRAMES)}
