"""Footsteps and walk patterns for the whole-body controller (issue 7, locomotion).

A reference that walks, turns or side-steps is followed by stepping, not by sliding
the planted feet:

1. `waypoints_from_soles`: where the reference's feet land. At each touchdown of
   either foot in the reference (a contact run after a swing) the two feet where they
   last landed, put side by side (same midpoint and heading), are a stance; the
   waypoints are the fewest stances that keep the walk within
   `StepConfig.path_tolerance_m` of the stances' path, ending with the last stance.
2. `plan_walk`: from the robot's measured feet, placo's naive footstep planner goes to
   each waypoint in turn within the G1's step limits (`StepConfig`), the footsteps are
   joined (alternating feet), and placo's walk pattern generator (a ZMP preview over a
   linear inverted pendulum) turns them into timed supports, swing-foot trajectories and
   a CoM / capture-point / ZMP trajectory.
3. `WalkPlan.targets(t_s)` -> `robot.control.StepTargets`, what the controller tracks
   each tick: the swing feet, the capture point and ZMP, the trunk orientation.

The controller switches a contact on at measured touchdown only, holds a supporting
foot where it landed, and closes the capture-point loop on the measured CoM, so the
plan is a reference, not a script of the robot's state.

    plan = plan_walk(T_left, T_right, com, [(T_left_goal, T_right_goal)])
    ctrl.set_reference(q_ref, steps=plan.targets(t_s))
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from engine import rotations as rot
from engine.errors import EgoPriMoError
from robot.control import SOLE_FRAMES, StepTargets, flatten_sole, g1_urdf_with_soles
from robot.retarget import SIDES, yaw_of

log = logging.getLogger(__name__)

Pair = tuple[np.ndarray, np.ndarray]  # (left, right) (4, 4) sole poses, world


class WalkPlanError(EgoPriMoError, ValueError):
    """A walk that cannot be planned (no waypoints, a goal out of reach of the step limits)."""


@dataclass(frozen=True)
class StepConfig:
    """The walk pattern (placo HumanoidParameters) and the step limits of the G1.

    Durations in s; distances in m (per step, in the support foot's frame); turns in rad
    per step. The sole rectangle matches ControllerConfig's CoP rectangle."""

    single_support_s: float = 0.5
    double_support_ratio: float = 0.4  # double support = this x single support
    start_end_double_support_ratio: float = 2.0  # ... at the start and the end of the walk
    foot_height_m: float = 0.03  # 0.05 and 0.04 fell in 3 of 10 synthetic walks here, 0.03 in none
    foot_rise_ratio: float = 0.2  # share of the swing spent rising straight up (and coming down)
    max_step_forward_m: float = 0.10
    max_step_backward_m: float = 0.05
    max_step_side_m: float = 0.05
    max_turn_rad: float = 0.15
    sole_length_m: float = 0.18
    sole_width_m: float = 0.065
    zmp_margin_m: float = 0.02
    planner_timesteps: int = 10  # per single support: the ZMP preview's resolution
    preview_timesteps: int = 48
    path_tolerance_m: float = 0.10  # waypoints keep the walk this close to the reference's stances' path
    max_waypoint_steps: int = 200  # a plan with more footsteps than this is refused
    free_swings: bool = True  # carry out the reference's kicks and lifts in single support (SwingPlan), their
    # paths fitted into the envelope below; off: the kick's approach and landing are walked, the swing left out.
    # Of the synthetic world's first 24 kicks of seeds 0, 1 and 2, retargeted (bench/kick_hold.py), 65 of 72 hold
    # with it (7 fall in the swing or just after landing, the pelvis rolling toward the swinging foot); off, all 72
    swing_shift_s: float = 1.5  # a free swing's balance shift onto the standing foot (and back); the last third holds
    swing_slowdown: float = 1.0  # a free swing plays the reference's path this much slower
    # a free swing's path is fitted into the envelope the G1 was seen to hold on one foot (the balance ladder's
    # kicks, kick_swing_path): its sole flat, at most this far ahead of / behind where it lands and this high,
    # over at least swing_min_s (the reference's path is scaled, not clipped: its shape and timing are kept)
    swing_forward_max_m: float = 0.25
    swing_back_max_m: float = 0.10
    swing_height_max_m: float = 0.12
    swing_min_s: float = 1.0
    # a walk phase (the walk to a swing's stance, or to the reference's last) whose goal stances are all this close
    # to where the feet stand is not stepped: after a kick the feet land 2-4 cm and a few degrees off the
    # reference's last stance, and with the two squaring-up steps 21 of the first 48 synthetic kicks (seeds 0, 1)
    # held, without them 44
    stance_tolerance_m: float = 0.05
    stance_tolerance_deg: float = 10.0
    # placo's footsteps must end this close to a waypoint (else WalkPlanError); the live robot, which plans its next
    # walk from where this one ends, takes 0.08 (its planner ended 3-5 cm short of 8 goals in 150 s of prompts)
    reach_tolerance_m: float = 0.02
    # None: placo's naive planner's own step limits. A number: a walk's limits are shared out among its axes, each
    # step going the same share of the walk, its forward, side and turn, each as a share of its limit, adding up to
    # at most this (the live robot's, LIVE_STEPS: in curves it fell in steps near all three limits at once; offline,
    # the nine walks of bench/gait_sweep.py took 17 % longer with it, and held without it)
    combined_step_limit: float | None = None
    # None: off. A number: a walk of at least this long whose way lies within face_the_way_deg of both where the
    # feet point and where they are to point (a curve, not a side step or a walk back) goes through a stance half
    # way, facing the way (the live robot's: its curves' first steps went sideways)
    face_the_way_m: float | None = None
    face_the_way_deg: float = 60.0

    def __post_init__(self):
        positive = ("single_support_s", "double_support_ratio", "start_end_double_support_ratio", "foot_height_m",
                    "max_step_forward_m", "max_step_backward_m", "max_step_side_m", "max_turn_rad",
                    "sole_length_m", "sole_width_m", "path_tolerance_m", "stance_tolerance_m",
                    "stance_tolerance_deg", "reach_tolerance_m")
        bad = {n: getattr(self, n) for n in positive if not (math.isfinite(getattr(self, n)) and getattr(self, n) > 0)}
        bad.update({n: getattr(self, n) for n in ("combined_step_limit", "face_the_way_m")
                    if getattr(self, n) is not None and not (math.isfinite(getattr(self, n)) and getattr(self, n) > 0)})
        if bad:
            raise ValueError(f"StepConfig: these must be positive finite numbers: {bad}")


@lru_cache(maxsize=1)
def _planning_urdf() -> tuple[str, str]:
    """The sole-frame URDF plus the `trunk` frame (at torso_link) placo's HumanoidRobot needs."""
    root, text = g1_urdf_with_soles()
    trunk = ('<link name="trunk"/><joint name="trunk_fixed" type="fixed"><origin xyz="0 0 0" rpy="0 0 0"/>'
             '<parent link="torso_link"/><child link="trunk"/></joint>\n')
    return root, text.replace("</robot>", trunk + "</robot>")


def _planning_robot():
    """A placo HumanoidRobot of the G1 (kinematics only: the pattern generator reads its frames)."""
    import placo

    root, text = _planning_urdf()
    return placo.HumanoidRobot(root, placo.Flags.ignore_collisions, text)


def _parameters(config: StepConfig, com_height_m: float, feet_spacing_m: float):
    import placo

    p = placo.HumanoidParameters()
    p.single_support_duration = config.single_support_s
    p.single_support_timesteps = config.planner_timesteps
    p.double_support_ratio = config.double_support_ratio
    p.startend_double_support_ratio = config.start_end_double_support_ratio
    p.planned_timesteps = config.preview_timesteps
    p.walk_com_height = com_height_m  # constant from t = 0: the measured height, so the plan starts where the robot is
    p.walk_foot_height = config.foot_height_m
    p.walk_foot_rise_ratio = config.foot_rise_ratio
    p.walk_trunk_pitch = 0.0
    p.foot_length, p.foot_width = config.sole_length_m, config.sole_width_m
    p.feet_spacing = feet_spacing_m
    p.zmp_margin = config.zmp_margin_m
    p.foot_zmp_target_x = p.foot_zmp_target_y = 0.0
    p.walk_max_dx_forward, p.walk_max_dx_backward = config.max_step_forward_m, config.max_step_backward_m
    p.walk_max_dy, p.walk_max_dtheta = config.max_step_side_m, config.max_turn_rad
    return p


def _facing_the_way(current: Pair, waypoints: Sequence[Pair], config: StepConfig, spacing_m: float) -> list[Pair]:
    """The waypoints, each curve among them (StepConfig.face_the_way_m / _deg) preceded by a
    stance half way along it, facing the way."""
    out: list[Pair] = []
    here = side_by_side(*current, spacing_m)
    for goal in waypoints:
        there = side_by_side(flatten_sole(goal[0]), flatten_sole(goal[1]), spacing_m)
        mid_here, mid_there = 0.5 * (here[0][:3, 3] + here[1][:3, 3]), 0.5 * (there[0][:3, 3] + there[1][:3, 3])
        way = mid_there - mid_here
        heading_here, heading_there = yaw_of(here[0][:3, :3]), yaw_of(there[0][:3, :3])
        way_heading = math.atan2(float(way[1]), float(way[0]))
        limit = math.radians(config.face_the_way_deg)
        if (float(np.linalg.norm(way[:2])) >= config.face_the_way_m and abs(_wrap(way_heading - heading_here)) <= limit
                and abs(_wrap(way_heading - heading_there)) <= limit
                and abs(_wrap(way_heading - heading_here)) > math.radians(10.0)):
            across = np.array([-math.sin(way_heading), math.cos(way_heading), 0.0])
            half = []
            for sign in (1.0, -1.0):
                T = np.eye(4)
                T[:3, :3] = rot.rotation_about_z(way_heading)
                T[:3, 3] = mid_here + 0.5 * way + sign * 0.5 * spacing_m * across
                T[2, 3] = 0.0
                half.append(T)
            out.append((half[0], half[1]))
        out.append(goal)
        here = there
    return out


def _share_step_limits(params, config: StepConfig, current: Pair, goal: Pair) -> None:
    """Set params' step limits for the walk from `current` to `goal` (StepConfig.combined_step_limit):
    in the frame of the current stance the walk is (dx, dy, dyaw); at the config's limits it takes
    n = the largest of |dx| / forward (or backward), |dy| / side, |dyaw| / turn steps; each limit
    becomes its axis' share of the walk per step, the shares scaled down so that they add up to at
    most combined_step_limit, and kept at least a quarter of the config's (the last steps correct
    what is left on every axis)."""
    here, there = side_by_side(*current), side_by_side(*goal)
    T_rel = np.linalg.inv(here[0]) @ there[0]  # left sole to left sole, in the current stance's heading
    dx, dy, dyaw = float(T_rel[0, 3]), float(T_rel[1, 3]), yaw_of(T_rel[:3, :3])
    forward = config.max_step_forward_m if dx >= 0 else config.max_step_backward_m
    shares = np.array([abs(dx) / forward, abs(dy) / config.max_step_side_m, abs(dyaw) / config.max_turn_rad])
    n = max(float(shares.max()), 1e-9)
    shares = shares / n
    shares *= min(1.0, config.combined_step_limit / max(float(shares.sum()), 1e-9))
    shares = np.maximum(shares, 0.25)
    params.walk_max_dx_forward = config.max_step_forward_m * (shares[0] if dx >= 0 else 1.0)
    params.walk_max_dx_backward = config.max_step_backward_m * (shares[0] if dx < 0 else 1.0)
    params.walk_max_dy = config.max_step_side_m * shares[1]
    params.walk_max_dtheta = config.max_turn_rad * shares[2]


def pair_change(a: Pair, b: Pair) -> tuple[float, float]:
    """(largest sole displacement m, largest heading change rad) between two pairs."""
    move = max(float(np.linalg.norm(a[i][:2, 3] - b[i][:2, 3])) for i in range(2))
    turn = max(abs(_wrap(yaw_of(a[i][:3, :3]) - yaw_of(b[i][:3, :3]))) for i in range(2))
    return move, turn


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def side_by_side(left: np.ndarray, right: np.ndarray, spacing_m: float | None = None) -> Pair:
    """The stance a pair of soles stands for: both feet side by side about their midpoint,
    facing their mean heading, as far apart (across that heading) as the pair, or
    spacing_m apart when given."""
    yaw_l, yaw_r = yaw_of(left[:3, :3]), yaw_of(right[:3, :3])
    heading = yaw_r + 0.5 * _wrap(yaw_l - yaw_r)
    mid = 0.5 * (left[:3, 3] + right[:3, 3])
    across = np.array([-math.sin(heading), math.cos(heading), 0.0])  # toward the left foot
    half = 0.5 * (abs(float((left[:3, 3] - right[:3, 3]) @ across)) if spacing_m is None else spacing_m)
    pair = []
    for sign in (1.0, -1.0):
        T = np.eye(4)
        T[:3, :3] = rot.rotation_about_z(heading)
        T[:3, 3] = mid + sign * half * across
        T[2, 3] = 0.0
        pair.append(T)
    return pair[0], pair[1]


def waypoints_from_soles(soles: np.ndarray, contacts: np.ndarray, config: StepConfig = StepConfig()) -> list[Pair]:
    """Where the reference's feet land, as (left, right) sole-pose pairs to step to.

    soles: (T, 2, 4, 4) the reference's sole poses per frame (world); contacts: (T, 2)
    bool. A foot lands at the first frame of each of its contact runs after frame 0; the
    stance then is both feet where they last landed, put side by side (`side_by_side`:
    the same midpoint and heading). Of these stances the waypoints are the fewest that
    keep the path of their midpoints within `path_tolerance_m` (Douglas-Peucker), ending
    with the reference's last stance; the footstep planner turns the feet on the way
    (many close waypoints made it close the feet at each and fall while turning).
    [] when the reference does not step."""
    soles = np.asarray(soles, float)
    contacts = np.asarray(contacts, bool)
    if soles.ndim != 4 or soles.shape[1:] != (2, 4, 4) or contacts.shape != soles.shape[:2]:
        raise WalkPlanError(f"soles must be (T, 2, 4, 4) and contacts (T, 2), got {soles.shape} and {contacts.shape}")
    landed = [flatten_sole(soles[0, 0]), flatten_sole(soles[0, 1])]
    stances: list[Pair] = [side_by_side(*landed)]
    for k in range(1, len(soles)):
        touched = [i for i in range(2) if contacts[k, i] and not contacts[k - 1, i]]
        for i in touched:
            landed[i] = flatten_sole(soles[k, i])
        if touched:
            stances.append(side_by_side(*landed))
    stances.append(side_by_side(flatten_sole(soles[-1, 0]), flatten_sole(soles[-1, 1])))
    if len(stances) < 2 or (max(pair_change(stances[0], s)[0] for s in stances) < 0.02 and
                            max(pair_change(stances[0], s)[1] for s in stances) < math.radians(3.0)):
        return []
    mids = np.array([0.5 * (a[:2, 3] + b[:2, 3]) for a, b in stances])  # (S, 2)
    keep = sorted(_simplify(mids, 0, len(mids) - 1, config.path_tolerance_m) | {len(mids) - 1})
    return [stances[i] for i in keep if i > 0]


def _simplify(points: np.ndarray, a: int, b: int, tolerance_m: float) -> set[int]:
    """Douglas-Peucker: indices of `points` (N, 2) between a and b that keep the polyline
    within tolerance_m of the full one (b included, a not)."""
    if b <= a + 1:
        return {b}
    chord = points[b] - points[a]
    length = float(np.linalg.norm(chord))
    rel = points[a + 1:b] - points[a]
    if length < 1e-9:
        gaps = np.linalg.norm(rel, axis=1)
    else:
        gaps = np.abs(chord[0] * rel[:, 1] - chord[1] * rel[:, 0]) / length
    worst = int(np.argmax(gaps))
    if gaps[worst] <= tolerance_m:
        return {b}
    split = a + 1 + worst
    return _simplify(points, a, split, tolerance_m) | _simplify(points, split, b, tolerance_m)


@dataclass(frozen=True)
class Footstep:
    side: str  # "left" or "right"
    T_world_sole: np.ndarray  # (4, 4)


class WalkPlan:
    """A timed walk: footsteps, supports and the CoM / capture-point / ZMP trajectory of
    placo's walk pattern generator, queried by time from the plan's start (s)."""

    def __init__(self, trajectory, footsteps: list[Footstep], com_height_m: float):
        self._trajectory = trajectory
        self.footsteps = footsteps
        self.com_height_m = com_height_m
        self.omega_1_s = math.sqrt(9.81 / com_height_m)
        self.duration_s = float(trajectory.t_end)

    @property
    def n_steps(self) -> int:
        """Footsteps taken (the two starting feet are not steps)."""
        return max(0, len(self.footsteps) - 2)

    def supports(self, t_s: float) -> tuple[bool, bool]:
        traj = self._trajectory
        t_s = min(max(t_s, 0.0), self.duration_s)
        if traj.support_is_both(t_s):  # support_side raises in double support
            return True, True
        side = str(traj.support_side(t_s))
        return side == "left", side == "right"

    def sole(self, side: str, t_s: float) -> np.ndarray:
        """(4, 4) the plan's sole pose of `side` at t_s."""
        t_s = min(max(t_s, 0.0), self.duration_s)
        get = self._trajectory.get_T_world_left if side == "left" else self._trajectory.get_T_world_right
        return np.asarray(get(t_s), float)

    def targets(self, t_s: float) -> StepTargets:
        """What the controller tracks at t_s (clamped to the plan: after its end the robot stands)."""
        traj, dt = self._trajectory, 0.01
        t_s = min(max(t_s, 0.0), self.duration_s)
        a, b = max(t_s - dt, 0.0), min(t_s + dt, self.duration_s)
        soles = tuple(self.sole(side, t_s) for side in SIDES)
        velocities = tuple((self.sole(side, b)[:3, 3] - self.sole(side, a)[:3, 3]) / max(b - a, 1e-9) for side in SIDES)
        return StepTargets(
            T_world_sole=soles, v_world_sole_m_s=velocities, supports=self.supports(t_s),
            dcm_xy_m=np.asarray(traj.get_p_world_DCM(t_s, self.omega_1_s), float)[:2],
            zmp_xy_m=np.asarray(traj.get_p_world_ZMP(t_s, self.omega_1_s), float)[:2],
            R_world_trunk=np.asarray(traj.get_R_world_trunk(t_s), float))


def plan_walk(T_left: np.ndarray, T_right: np.ndarray, com_world_m: np.ndarray, waypoints: Sequence[Pair],
              config: StepConfig = StepConfig(), q_robot: np.ndarray | None = None) -> WalkPlan:
    """Footsteps from the feet (T_left, T_right: measured sole poses) through each
    waypoint pair, within the step limits, and their walk pattern from the measured CoM
    (3,). q_robot: placo configuration of the robot (only its frames are read; default
    the URDF's zero pose, which is enough for planning). Each goal is taken at the feet's
    current spacing, about its midpoint. Raises WalkPlanError without waypoints, when the
    steps would exceed config.max_waypoint_steps, when placo's footstep planner does not
    reach a goal or its walk pattern generator finds no CoM trajectory."""
    import placo

    if not waypoints:
        raise WalkPlanError("a walk needs at least one waypoint (a pair of sole poses to step to)")
    com_world_m = np.asarray(com_world_m, float)
    current = (flatten_sole(T_left), flatten_sole(T_right))
    spacing = float(np.linalg.norm(current[0][:2, 3] - current[1][:2, 3]))
    params = _parameters(config, float(com_world_m[2]), spacing)
    side_enum = {"left": placo.HumanoidRobot_Side.left, "right": placo.HumanoidRobot_Side.right}
    placo_steps = None
    footsteps: list[Footstep] = [Footstep("left", current[0]), Footstep("right", current[1])]
    flying = "left"
    for goal in (waypoints if config.face_the_way_m is None else _facing_the_way(current, waypoints, config, spacing)):
        # placo's naive planner puts the feet params.feet_spacing apart and never reaches a stance of another
        # spacing (a 29 cm goal from 24 cm took its cap of 100 footsteps): each goal is put at the walk's spacing
        goal = side_by_side(flatten_sole(goal[0]), flatten_sole(goal[1]), spacing)
        move, turn = pair_change(current, goal)
        if move < 0.01 and turn < math.radians(2.0):
            continue
        if config.combined_step_limit is not None:
            _share_step_limits(params, config, current, goal)
        planner = placo.FootstepsPlannerNaive(params)  # it reads the step limits when made
        planner.configure(goal[0], goal[1])
        planned = planner.plan(side_enum[flying], current[0], current[1])
        new = list(planned)[2:]  # the first two are the feet where they stand
        if placo_steps is None:
            placo_steps = list(planned)
        else:
            placo_steps += new
        for step in new:
            footsteps.append(Footstep(str(step.side), np.asarray(step.frame, float)))
        if new:
            last = footsteps[-1]
            flying = "right" if last.side == "left" else "left"
            left = next(f for f in reversed(footsteps) if f.side == "left").T_world_sole
            right = next(f for f in reversed(footsteps) if f.side == "right").T_world_sole
            current = (left, right)
            # the naive planner can end with the feet staggered (a 1 m walk backward: the last foot on its goal, the
            # other 4 cm short of it): one more step of the other foot squares them up on the goal
            i = SIDES.index(flying)
            if pair_change((current[i], current[i]), (goal[i], goal[i]))[0] > 0.01:
                step = placo.Footstep(params.foot_width, params.foot_length)
                step.side, step.frame = side_enum[flying], goal[i]
                placo_steps.append(step)
                footsteps.append(Footstep(flying, goal[i].copy()))
                current = (goal[0], current[1]) if flying == "left" else (current[0], goal[1])
                flying = "right" if flying == "left" else "left"
        off_m, off_rad = pair_change(current, goal)
        if off_m > config.reach_tolerance_m or off_rad > math.radians(3.0):
            mid = np.round(0.5 * (goal[0][:2, 3] + goal[1][:2, 3]), 2).tolist()
            raise WalkPlanError(f"placo's footstep planner did not reach the stance at {mid} m: its {len(new)} "
                                f"footsteps end {off_m:.2f} m and {math.degrees(off_rad):.0f} deg from it")
        if len(footsteps) - 2 > config.max_waypoint_steps:
            raise WalkPlanError(f"the walk needs more than {config.max_waypoint_steps} footsteps; "
                                "split the reference or raise StepConfig.max_waypoint_steps")
    if placo_steps is None:
        raise WalkPlanError("the waypoints are where the feet already are: nothing to step")
    robot = _planning_robot()
    if q_robot is not None:
        robot.state.q = np.asarray(q_robot, float)
    robot.update_kinematics()
    supports = placo.FootstepsPlanner.make_supports(placo_steps, 0.0, True, params.has_double_support(), True)
    try:
        trajectory = placo.WalkPatternGenerator(robot, params).plan(supports, com_world_m, 0.0)
    except RuntimeError as error:  # placo's ZMP preview QP found no CoM trajectory for these footsteps
        raise WalkPlanError(f"placo's walk pattern generator failed on {len(footsteps) - 2} footsteps from the CoM at "
                            f"{np.round(com_world_m, 3).tolist()} m: {error}") from error
    return WalkPlan(trajectory, footsteps, float(com_world_m[2]))


# ----------------------------------------------------------------------------- free swings (kicks)

FREE_SWING_MIN_HEIGHT_M = 0.10  # a swing whose sole rises this high is a kick or a lift, not a step
SWING_DCM_GAIN_1_S = 20.0  # a free swing holds the balance over the standing foot as firmly as standing does
SWING_BLEND_SHARE = 0.4  # a free swing blends from where the robot's foot is into the reference's path


@dataclass(frozen=True)
class Swing:
    """One foot off the ground in the reference while the other stands: frames [lift, land)."""

    side: str
    lift: int  # first frame in the air
    land: int  # first frame down again


def free_swings(soles: np.ndarray, contacts: np.ndarray, min_height_m: float = FREE_SWING_MIN_HEIGHT_M) -> list[Swing]:
    """The reference's kicks and lifts: contact-off runs of one foot, the other foot down
    throughout, whose sole rises at least min_height_m (steps stay lower)."""
    swings = []
    for i, side in enumerate(SIDES):
        off = ~np.asarray(contacts[:, i], bool)
        k = 0
        while k < len(off):
            if not off[k]:
                k += 1
                continue
            start = k
            while k < len(off) and off[k]:
                k += 1
            other_down = bool(np.all(contacts[start:k, 1 - i]))
            if start > 0 and k < len(off) and other_down and soles[start:k, i, 2, 3].max() >= min_height_m:
                swings.append(Swing(side, start, k))
    return sorted(swings, key=lambda s: s.lift)


class SwingPlan:
    """A free swing (a kick) in single support, at the reference's pace, after a shift of
    the balance onto the standing foot and before a shift back:

        [0, shift_s)            both feet down; capture point and ZMP slide onto the standing sole
                                (over the first two thirds; the CoM catches up in the last)
        [shift_s, + swing_s)    the swinging sole follows the reference's, seen from the reference's
                                standing sole and put on the robot's standing sole
        then                    the plan has it down (the controller reaches for the floor and
                                switches the contact on at touchdown); the balance slides back to
                                the middle of the feet over the first two thirds of back_s and
                                holds there (the CoM was still moving 8 cm/s sideways at the end
                                of a slide over all of it, and the walk after is planned from rest)

    T_stand / T_swing_land: the robot's standing sole and where the swinging one should land;
    ref_soles (n, 4, 4): the reference's swinging sole from lift to land, in the frame of the
    reference's standing sole."""

    def __init__(self, side: str, T_stand: np.ndarray, T_swing_start: np.ndarray, ref_soles_in_stand: np.ndarray,
                 fps: float, shift_s: float = 1.5, back_s: float = 1.5, slowdown: float = 1.0):
        self.side = side
        self.i = SIDES.index(side)
        self.T_stand = flatten_sole(T_stand)
        self.T_swing_start = flatten_sole(T_swing_start)
        self.path = np.array([self.T_stand @ T for T in ref_soles_in_stand])  # (n, 4, 4) world
        # the robot's swinging foot starts where it is: the path starts there and blends into the
        # reference's over the first BLEND_SHARE of the swing
        n = len(self.path)
        offset = self.T_swing_start[:3, 3] - self.path[0][:3, 3]
        offset[2] = 0.0
        blend = np.array([_smoothstep(k / max(1.0, SWING_BLEND_SHARE * (n - 1))) for k in range(n)])
        self.path[:, :3, 3] += (1.0 - blend)[:, None] * offset[None]
        self.path[:, 2, 3] = np.maximum(self.path[:, 2, 3], 0.0)
        self.T_land = flatten_sole(self.path[-1])
        self.fps = fps / slowdown  # the path's frames played this much slower than the reference
        self.shift_s, self.back_s = shift_s, back_s
        self.swing_s = (len(self.path) - 1) / self.fps
        self.duration_s = shift_s + self.swing_s + back_s

    def _swing_sole(self, u_s: float) -> np.ndarray:
        x = min(max(u_s * self.fps, 0.0), len(self.path) - 1.0)
        k = min(int(x), len(self.path) - 2)
        a = x - k
        T = self.path[k].copy()
        T[:3, 3] = (1 - a) * self.path[k][:3, 3] + a * self.path[k + 1][:3, 3]
        return T

    def targets(self, t_s: float) -> StepTargets:
        t_s = min(max(t_s, 0.0), self.duration_s)
        stand_xy = self.T_stand[:2, 3]
        start_mid = 0.5 * (stand_xy + self.T_swing_start[:2, 3])
        end_mid = 0.5 * (stand_xy + self.T_land[:2, 3])
        u = t_s - self.shift_s
        if u < 0:  # shifting onto the standing foot over the first 2/3, then holding there
            a = _smoothstep(1.5 * t_s / self.shift_s)
            balance = (1 - a) * start_mid + a * stand_xy
            swing, v, down = self.T_swing_start, np.zeros(3), True
        elif u < self.swing_s:
            balance = stand_xy
            swing = self._swing_sole(u)
            v = (self._swing_sole(u + 0.01)[:3, 3] - self._swing_sole(u - 0.01)[:3, 3]) / 0.02
            down = False
        else:  # landed (or reaching for the floor), sliding back
            a = _smoothstep(1.5 * (u - self.swing_s) / self.back_s)
            balance = (1 - a) * stand_xy + a * end_mid
            swing, v, down = self.T_land, np.zeros(3), True
        soles = [None, None]
        soles[self.i], soles[1 - self.i] = swing, self.T_stand
        velocities = [np.zeros(3), np.zeros(3)]
        velocities[self.i] = v
        supports = [True, True]
        supports[self.i] = down
        return StepTargets(T_world_sole=(soles[0], soles[1]), v_world_sole_m_s=(velocities[0], velocities[1]),
                           supports=(supports[0], supports[1]), dcm_xy_m=np.array(balance, float),
                           zmp_xy_m=np.array(balance, float), R_world_trunk=rot.rotation_about_z(yaw_of(self.T_stand[:3, :3])),
                           dcm_gain_1_s=SWING_DCM_GAIN_1_S)


def kick_swing_path(T_stand: np.ndarray, T_swing: np.ndarray, swing_s: float = 2.0, forward_m: float = 0.25,
                    height_m: float = 0.12, back_m: float = 0.10, fps: float = 30.0) -> np.ndarray:
    """(n, 4, 4) a designed kick of the swinging sole, in the standing sole's frame, for a
    SwingPlan (the balance ladder's single-support kick): from where it stands it rises
    (height_m at mid-swing, a half sine), draws back_m behind its start over the first 30 %,
    strikes forward_m ahead of it by 55 % and comes back to land where it started, over
    swing_s at fps frames per second."""
    rel = np.linalg.inv(flatten_sole(T_stand)) @ flatten_sole(T_swing)
    n = max(2, int(round(swing_s * fps)) + 1)
    u = np.linspace(0.0, 1.0, n)
    x = np.interp(u, (0.0, 0.3, 0.55, 1.0), (0.0, -back_m, forward_m, 0.0))
    path = np.repeat(rel[None], n, axis=0)
    path[:, 0, 3] += x
    path[:, 2, 3] = height_m * np.sin(np.pi * u)
    return path


@dataclass(frozen=True)
class SwingResult:
    """What `run_swing` measured: falls (0 or 1: the run stops at a fall), the swinging
    sole's highest point and its farthest reach ahead of where it started (m), the
    standing sole's largest slide on the floor (m) and turn (deg), the standing hip's
    largest yaw (rad), the solver's failures, the feet in contact at the end."""

    falls: int
    highest_m: float
    reach_m: float
    stance_slip_m: float
    stance_turn_deg: float
    stance_hip_yaw_rad: float
    qp_failures: int
    pd_fallbacks: int
    contacts_at_end: tuple[bool, bool]


def run_swing(sim, controller, plan: SwingPlan, settle_s: float = 0.5) -> SwingResult:
    """Carry out one SwingPlan in the simulator from the robot's current state (the
    controller reset on it), holding the stand pose in the posture task, for its
    duration plus settle_s; stops at a fall."""
    i = plan.i
    frames = (SOLE_FRAMES[i], SOLE_FRAMES[1 - i])
    hip_yaw = controller.robot.get_joint_offset(f"{SIDES[1 - i]}_hip_yaw_joint")
    T_swing0, T_stand0 = (flatten_sole(controller.robot.get_T_world_frame(f)) for f in frames)
    forward = T_stand0[:3, 0]
    failures0, fallbacks0 = controller.stats.qp_failures, controller.stats.pd_fallbacks
    highest = reach = slip = turn = yaw = 0.0
    t0 = sim.time_s
    while sim.time_s - t0 < plan.duration_s + settle_s and controller.fall is None:
        controller.set_reference(controller.stand_joint_pos_rad, steps=plan.targets(sim.time_s - t0))
        sim.act(controller.step(sim.observe()))
        sim.step(controller.config.physics_steps_per_tick)
        T_swing, T_stand = (controller.robot.get_T_world_frame(f) for f in frames)
        highest = max(highest, float(T_swing[2, 3]))
        reach = max(reach, float((T_swing[:3, 3] - T_swing0[:3, 3]) @ forward))
        slip = max(slip, float(np.linalg.norm((T_stand[:3, 3] - T_stand0[:3, 3])[:2])))
        turn = max(turn, abs(math.degrees(_wrap(yaw_of(T_stand[:3, :3]) - yaw_of(T_stand0[:3, :3])))))
        yaw = max(yaw, abs(float(controller.robot.state.q[hip_yaw])))
    return SwingResult(int(controller.fall is not None), highest, reach, slip, turn, yaw,
                       controller.stats.qp_failures - failures0, controller.stats.pd_fallbacks - fallbacks0,
                       tuple(bool(c) for c in sim.observe().foot_contact))


def fit_swing_to_envelope(path: np.ndarray, forward_max_m: float, back_max_m: float,
                          height_max_m: float) -> np.ndarray:
    """(n, 4, 4) a free swing's sole path (in the standing sole's frame) fitted into what
    the G1 holds on one foot: the sole kept flat, its heading turning evenly from lift-off
    to landing (a retargeted kick's pointed foot reads as a 60-95 degree yaw mid-swing,
    which spun the robot over), across the standing sole where the reference lands (a kick
    that swung 3 cm outward tipped the robot toward the swinging side), its excursion ahead
    of and behind the landing point and its height each scaled down (never up) to the
    limits (m); the timing is the reference's."""
    n = len(path)
    yaw0, yaw1 = yaw_of(path[0][:3, :3]), yaw_of(path[-1][:3, :3])
    out = np.repeat(np.eye(4)[None], n, axis=0)
    out[:, :3, :3] = rot.rotation_about_z(yaw0 + _wrap(yaw1 - yaw0) * np.linspace(0.0, 1.0, n))
    x_land = float(path[-1, 0, 3])
    dx = path[:, 0, 3] - x_land
    ahead, behind = max(float(dx.max()), 1e-9), max(float(-dx.min()), 1e-9)
    dx = np.where(dx > 0, dx * min(1.0, forward_max_m / ahead), dx * min(1.0, back_max_m / behind))
    z = np.maximum(path[:, 2, 3], 0.0)
    out[:, 0, 3] = x_land + dx
    out[:, 1, 3] = path[-1, 1, 3]
    out[:, 2, 3] = z * min(1.0, height_max_m / max(float(z.max()), 1e-9))
    return out


def _smoothstep(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return x * x * (3 - 2 * x)




# ----------------------------------------------------------------------------- a reference's footwork


class StepSequence:
    """Carries out a reference's footwork as phases planned one at a time, each from where
    the robot's feet and CoM are when the previous ends: walks (WalkPlan, to where the
    reference's feet land) and free swings (SwingPlan, the reference's kicks and lifts).

    Without free swings (none in the reference, or StepConfig.free_swings off): one walk
    through `waypoints_from_soles` (none when the reference does not step). With them: per
    swing, a walk to the reference's stance at lift-off, then the swing; at the end a walk to
    the reference's last stance. A walk with nothing to step, or only to stances within
    StepConfig's stance tolerance, is skipped. soles (T, 2, 4, 4), contacts (T, 2): the
    reference's, in the simulator's world; fps its frame rate."""

    def __init__(self, soles: np.ndarray, contacts: np.ndarray, fps: float, config: StepConfig = StepConfig()):
        self.config = config
        self.fps = float(fps)
        self._soles = np.asarray(soles, float)
        self.swings = free_swings(self._soles, contacts) if config.free_swings else []
        self.phases: list[tuple[str, object]] = []
        if not self.swings:
            waypoints = waypoints_from_soles(self._soles, contacts, config)
            if waypoints:
                self.phases.append(("walk", waypoints))
        else:
            for swing in self.swings:
                self.phases.append(("walk", [self._stance_before(swing)]))
                self.phases.append(("swing", swing))
            self.phases.append(("walk", [(flatten_sole(self._soles[-1, 0]), flatten_sole(self._soles[-1, 1]))]))
        self.restart()

    def _stance_before(self, swing: Swing) -> Pair:
        """The stance to walk to before a swing: the standing foot where the reference's stands
        at lift-off, the swinging foot beside it (the footstep planner does not reach staggered
        stances; the swing starts from beside and blends into the reference's path)."""
        i = SIDES.index(swing.side)
        before = swing.lift - 1
        T_stand = flatten_sole(self._soles[before, 1 - i])
        rel = np.linalg.inv(T_stand) @ flatten_sole(self._soles[before, i])
        across = max(abs(float(rel[1, 3])), 0.2) * (1.0 if swing.side == "left" else -1.0)
        T_beside = T_stand.copy()
        T_beside[:3, 3] = T_stand[:3, 3] + T_stand[:3, :3] @ np.array([0.0, across, 0.0])
        return (T_beside, T_stand) if swing.side == "left" else (T_stand, T_beside)

    def restart(self) -> None:
        """From the first phase again (after a fall and a reset)."""
        self._next = 0
        self._plan = None
        self._t0 = 0.0
        self._finished = False
        self.footsteps = 0
        self.swings_done = 0

    @property
    def active(self) -> bool:
        """Whether the reference has footwork at all."""
        return bool(self.phases)

    @property
    def done(self) -> bool:
        return self._next >= len(self.phases) and (self._plan is None or self._finished)

    def targets(self, t_s: float, controller) -> StepTargets | None:
        """StepTargets at t_s (s since the start) for `controller` (a WholeBodyController,
        read for its measured soles and CoM when a phase is planned); after the last phase,
        the last plan's final targets (the robot stands where it ended); None before any
        phase could be planned."""
        while self._plan is None or (t_s - self._t0 >= self._plan.duration_s and self._next < len(self.phases)):
            if self._next >= len(self.phases):
                return None
            plan = self._plan_phase(self.phases[self._next], controller)
            self._next += 1
            if plan is not None:
                self._plan, self._t0 = plan, t_s
        self._finished = t_s - self._t0 >= self._plan.duration_s
        return self._plan.targets(t_s - self._t0)

    def _within_tolerance(self, measured: list[np.ndarray], goals: Sequence[Pair]) -> bool:
        """Whether every goal stance, taken at the feet's spacing as plan_walk takes it, is within
        the config's stance tolerance of the measured soles."""
        spacing = float(np.linalg.norm(measured[0][:2, 3] - measured[1][:2, 3]))
        for goal in goals:
            move, turn = pair_change((measured[0], measured[1]),
                                      side_by_side(flatten_sole(goal[0]), flatten_sole(goal[1]), spacing))
            if move > self.config.stance_tolerance_m or turn > math.radians(self.config.stance_tolerance_deg):
                return False
        return True

    def _plan_phase(self, phase, controller):
        kind, what = phase
        measured = [flatten_sole(controller.robot.get_T_world_frame(f)) for f in SOLE_FRAMES]
        if kind == "walk":
            if self._within_tolerance(measured, what):
                return None  # close enough: no steps
            try:
                plan = plan_walk(measured[0], measured[1], controller.robot.com_world(), what, self.config,
                                 q_robot=controller.robot.state.q)
            except WalkPlanError as error:
                log.warning("stepping: a walk phase is left out: %s", error)
                return None  # nothing to step (or not reachable): the next phase starts from here
            self.footsteps += plan.n_steps
            return plan
        swing: Swing = what
        i = SIDES.index(swing.side)
        before = swing.lift - 1
        T_ref_stand = flatten_sole(self._soles[before, 1 - i])
        c = self.config
        path = np.array([np.linalg.inv(T_ref_stand) @ self._soles[k, i] for k in range(before, swing.land + 1)])
        path = fit_swing_to_envelope(path, c.swing_forward_max_m, c.swing_back_max_m, c.swing_height_max_m)
        slowdown = max(c.swing_slowdown, c.swing_min_s * self.fps / max(len(path) - 1, 1))
        self.swings_done += 1
        return SwingPlan(swing.side, measured[1 - i], measured[i], path, self.fps, c.swing_shift_s, c.swing_shift_s,
                         slowdown)
