"""robot/stepping.py: waypoints from a reference's footsteps, placo footstep plans and walk
patterns, and the closed loop walking on the real MuJoCo G1 (no mocks)."""

import math

import numpy as np
import pytest

from robot.control import ControllerConfig, ControlReferenceError, StepTargets, WholeBodyController
from robot.reference import walk_motion
from robot.tracking import track
from robot.retarget import yaw_of
from robot.sim import SimulatedG1
from robot.stepping import (StepConfig, StepSequence, Swing, SwingPlan, WalkPlanError, fit_swing_to_envelope,
                            flatten_sole, free_swings, kick_swing_path, plan_walk, run_swing, side_by_side,
                            waypoints_from_soles)


def sole(x, y, yaw_deg=0.0):
    T = np.eye(4)
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = x, y
    return T


def stepping_reference(stances, frames_per_step=10):
    """Soles (T, 2, 4, 4) and contacts (T, 2) of a reference that steps through `stances`
    ((x, y, yaw_deg) of the feet's midpoint), moving one foot at a time: 4 frames in the air."""
    soles, contacts = [], []
    feet = None
    for x, y, yaw in stances:
        c, s = math.cos(math.radians(yaw)), math.sin(math.radians(yaw))
        target = [sole(x - 0.12 * s, y + 0.12 * c, yaw), sole(x + 0.12 * s, y - 0.12 * c, yaw)]
        if feet is None:
            feet = target
            soles.append(list(feet))
            contacts.append([True, True])
            continue
        for i in range(2):
            for k in range(frames_per_step):
                up = 2 <= k < 6
                if k == 6:
                    feet[i] = target[i]
                soles.append(list(feet))
                contacts.append([not up if j == i else True for j in range(2)])
    return np.array(soles), np.array(contacts)


def test_side_by_side_keeps_the_midpoint_heading_and_spacing():
    left, right = side_by_side(sole(0.3, 0.12, 10.0), sole(0.0, -0.12, 30.0))
    assert np.allclose((left[:3, 3] + right[:3, 3]) / 2, [0.15, 0.0, 0.0])
    assert math.degrees(yaw_of(left[:3, :3])) == pytest.approx(20.0) and np.allclose(left[:3, :3], right[:3, :3])
    heading = np.array([math.cos(math.radians(20)), math.sin(math.radians(20))])
    assert abs((left[:2, 3] - right[:2, 3]) @ heading) < 1e-9  # side by side: nothing along the heading


def test_a_straight_walk_is_one_waypoint_where_it_ends():
    soles, contacts = stepping_reference([(0.0, 0.0, 0.0), (0.3, 0.0, 0.0), (0.6, 0.0, 0.0), (0.9, 0.0, 0.0)])
    waypoints = waypoints_from_soles(soles, contacts)
    assert len(waypoints) == 1
    left, right = waypoints[0]
    assert np.allclose(left[:2, 3], [0.9, 0.12]) and np.allclose(right[:2, 3], [0.9, -0.12])


def test_a_corner_is_kept_and_standing_has_no_waypoints():
    corner = [(0.0, 0.0, 0.0), (0.5, 0.0, 0.0), (1.0, 0.0, 0.0), (1.0, 0.5, 90.0), (1.0, 1.0, 90.0)]
    waypoints = waypoints_from_soles(*stepping_reference(corner))
    mids = [0.5 * (a[:2, 3] + b[:2, 3]) for a, b in waypoints]
    assert len(waypoints) == 2 and np.allclose(mids[0], [1.0, 0.0]) and np.allclose(mids[1], [1.0, 1.0])
    assert math.degrees(yaw_of(waypoints[1][0][:3, :3])) == pytest.approx(90.0)
    still = np.repeat(np.array([[sole(0, 0.12), sole(0, -0.12)]]), 50, axis=0)
    assert waypoints_from_soles(still, np.ones((50, 2), bool)) == []
    with pytest.raises(WalkPlanError, match=r"soles must be \(T, 2, 4, 4\)"):
        waypoints_from_soles(still[:, :1], np.ones((50, 1), bool))


def test_a_plan_alternates_feet_within_the_step_limits_and_ends_at_the_goal():
    config = StepConfig()
    start = (sole(0.0, 0.12), sole(0.0, -0.12))
    goal = (sole(0.6 - 0.12 * math.sin(0.5), 0.12 * math.cos(0.5), math.degrees(0.5)),
            sole(0.6 + 0.12 * math.sin(0.5), -0.12 * math.cos(0.5), math.degrees(0.5)))
    plan = plan_walk(*start, np.array([0.0, 0.0, 0.68]), [goal], config)
    sides = [f.side for f in plan.footsteps]
    assert sides[:2] == ["left", "right"] and plan.n_steps >= 6
    assert all(a != b for a, b in zip(sides[2:], sides[3:]))  # the feet take turns
    last = {}
    for step in plan.footsteps:
        other = last.get("right" if step.side == "left" else "left")
        if other is not None:  # each step, seen from the support foot, is within the limits
            rel = np.linalg.inv(other) @ step.T_world_sole
            assert -config.max_step_backward_m - 1e-6 <= rel[0, 3] <= config.max_step_forward_m + 1e-6
            assert abs(yaw_of(rel[:3, :3])) <= config.max_turn_rad + 1e-6
        last[step.side] = step.T_world_sole
    assert np.allclose(last["left"][:2, 3], goal[0][:2, 3], atol=0.01)
    assert np.allclose(last["right"][:2, 3], goal[1][:2, 3], atol=0.01)
    assert plan.supports(0.0) == (True, True) and plan.supports(plan.duration_s) == (True, True)
    swings = {plan.supports(t) for t in np.linspace(0, plan.duration_s, 400)}
    assert {(True, False), (False, True)} <= swings  # single supports on each foot
    targets = [plan.targets(t) for t in np.linspace(0, plan.duration_s, 50)]
    assert all(np.all(np.isfinite(t.dcm_xy_m)) and np.all(np.isfinite(t.zmp_xy_m)) for t in targets)
    assert max(t.T_world_sole[0][2, 3] for t in targets) <= config.foot_height_m + 1e-6
    with pytest.raises(WalkPlanError, match="nothing to step"):
        plan_walk(*start, np.array([0.0, 0.0, 0.68]), [start], config)
    with pytest.raises(WalkPlanError, match="at least one waypoint"):
        plan_walk(*start, np.array([0.0, 0.0, 0.68]), [], config)



def test_a_stance_wider_than_the_feet_is_walked_to_at_their_spacing():
    """placo's naive planner keeps the feet its spacing apart: a 30 cm goal stance from 24 cm
    took its cap of 100 footsteps (72 s of stepping in place before a kick); the goal is put
    at the walk's spacing, about its midpoint."""
    start = (sole(0.0, 0.12), sole(0.0, -0.12))
    goal = (sole(0.27, 0.17), sole(0.27, -0.13))
    plan = plan_walk(*start, np.array([0.0, 0.0, 0.68]), [goal])
    assert plan.n_steps <= 6 and plan.duration_s < 8.0
    left, right = (next(f for f in reversed(plan.footsteps) if f.side == side).T_world_sole for side in ("left", "right"))
    np.testing.assert_allclose(left[:2, 3], [0.27, 0.14], atol=0.01)
    np.testing.assert_allclose(right[:2, 3], [0.27, -0.10], atol=0.01)


def test_a_walk_backward_ends_with_both_feet_on_its_goal():
    """placo's naive planner ends a 1 m walk backward with the last foot on the goal and the
    other 4 cm short (it was refused as not reaching the stance, and `robot track` stood
    still): one more step squares the feet up on the goal."""
    start = (sole(0.0, 0.12), sole(0.0, -0.12))
    goal = (sole(-1.0, 0.12), sole(-1.0, -0.12))
    plan = plan_walk(*start, np.array([0.0, 0.0, 0.68]), [goal])
    for side, T_goal in zip(("left", "right"), goal):
        np.testing.assert_allclose(plan.sole(side, plan.duration_s)[:2, 3], T_goal[:2, 3], atol=0.01)
    sides = [f.side for f in plan.footsteps[2:]]
    assert all(a != b for a, b in zip(sides, sides[1:]))  # the feet still alternate


def test_a_free_swing_is_fitted_into_the_envelope_the_robot_holds():
    """A retargeted kick's sole path (standing sole's frame): the heading turns evenly from
    lift-off to landing, whatever the pointed foot read as mid-swing; the sole stays across
    the standing one where it lands; the reach ahead of and behind the landing point and
    the height are scaled down to the limits; a small swing in line is left as it was."""
    n = 31
    u = np.linspace(0.0, 1.0, n)
    path = np.repeat(np.eye(4)[None], n, axis=0)
    path[:, 0, 3] = np.interp(u, (0, 0.3, 0.6, 1), (-0.4, -0.45, 0.3, 0.02))
    path[:, 1, 3] = -0.26 + 0.05 * np.sin(np.pi * u)
    path[:, 2, 3] = 0.2 * np.sin(np.pi * u)
    path[10, :3, :3] = [[0, 1, 0], [-1, 0, 0], [0, 0, 1]]  # reads as a -90 degree heading
    fitted = fit_swing_to_envelope(path, forward_max_m=0.25, back_max_m=0.10, height_max_m=0.12)
    dx = fitted[:, 0, 3] - 0.02
    assert math.isclose(dx.max(), 0.25) and math.isclose(dx.min(), -0.10) and math.isclose(fitted[:, 2, 3].max(), 0.12)
    np.testing.assert_allclose(fitted[:, 1, 3], -0.26)
    np.testing.assert_allclose(fitted[[0, -1], :3, 3], [[0.02 - 0.10 * 0.42 / 0.47, -0.26, 0.0], [0.02, -0.26, 0.0]], atol=1e-12)
    np.testing.assert_allclose(fitted[:, :3, :3], np.repeat(np.eye(3)[None], n, axis=0), atol=1e-12)
    small = path.copy()
    small[:, :3, :3] = np.eye(3)
    small[:, 1, 3] = -0.26
    small[:, 0, 3] = 0.02 + 0.1 * np.sin(np.pi * u)
    small[:, 2, 3] = 0.05 * np.sin(np.pi * u)
    np.testing.assert_allclose(fit_swing_to_envelope(small, 0.25, 0.10, 0.12), small, atol=1e-12)

def test_non_finite_step_targets_are_refused():
    ctrl = WholeBodyController()
    good = StepTargets((np.eye(4), np.eye(4)), (np.zeros(3), np.zeros(3)), (True, True), np.zeros(2), np.zeros(2),
                       np.eye(3))
    ctrl.set_reference(ctrl.stand_joint_pos_rad, steps=good)
    bad = StepTargets(good.T_world_sole, good.v_world_sole_m_s, (True, False), np.array([0.0, np.nan]),
                      good.zmp_xy_m, good.R_world_trunk)
    with pytest.raises(ControlReferenceError, match="steps.dcm_xy_m"):
        ctrl.set_reference(ctrl.stand_joint_pos_rad, steps=bad)
    with pytest.raises(ControlReferenceError, match="steps.supports"):
        ctrl.set_reference(ctrl.stand_joint_pos_rad, steps=StepTargets(
            good.T_world_sole, good.v_world_sole_m_s, (False, False), good.dcm_xy_m, good.zmp_xy_m, good.R_world_trunk))


@pytest.mark.slow
def test_walks_2_m_forward_and_turns_90_degrees_in_the_simulator():
    sim = SimulatedG1(realtime=False)
    result = track(sim, walk_motion(sim, 2.0, 90.0), WholeBodyController())
    state = sim.observe()
    assert result.falls == 0 and result.pd_fallbacks == 0
    assert result.footsteps >= 20
    assert result.end_error_m < 0.05 and result.end_yaw_error_deg < 5.0, result.row()
    assert result.foot_slip_m < 0.02  # supporting soles stay where they landed
    assert state.base_pos_m[0] > 1.9


def test_free_swings_are_the_high_single_support_swings():
    soles, contacts = stepping_reference([(0.0, 0.0, 0.0), (0.3, 0.0, 0.0)])
    assert free_swings(soles, contacts) == []  # steps stay on the floor
    lifted = soles.copy()
    lifted[3:7, 0, 2, 3] = 0.15  # the left foot rises 15 cm while in the air (frames 3-6)
    assert free_swings(lifted, contacts) == [Swing("left", 3, 7)]
    assert StepSequence(lifted, contacts, 30.0).swings == [Swing("left", 3, 7)]  # on by default
    assert StepSequence(lifted, contacts, 30.0, StepConfig(free_swings=False)).swings == []


def _standing_robot(config=None):
    sim = SimulatedG1(realtime=False)
    ctrl = WholeBodyController(config or ControllerConfig())
    sim.reset()
    ctrl.reset(sim.observe())
    left, right = (ctrl.robot.get_T_world_frame(f) for f in ("left_foot", "right_foot"))
    return sim, ctrl, left, right



@pytest.mark.parametrize("dx_m,turn_deg,steps", [(0.03, 0.0, False), (0.0, 8.0, False), (0.08, 0.0, True),
                                                 (0.0, 15.0, True)])
def test_a_walk_to_a_stance_within_the_tolerance_is_not_stepped(dx_m, turn_deg, steps):
    """StepConfig.stance_tolerance_m / _deg (5 cm, 10 deg): a reference that shuffles its feet less
    than that is stood through; one that moves them more is stepped."""
    sim, ctrl, left, right = _standing_robot()
    try:
        mid = 0.5 * (left[:3, 3] + right[:3, 3])
        soles, contacts = stepping_reference([(mid[0], mid[1], 0.0), (mid[0] + dx_m, mid[1], turn_deg)])
        sequence = StepSequence(soles, contacts, 30.0)
        assert sequence.active
        targets = sequence.targets(0.0, ctrl)
        assert (targets is not None) == steps and (sequence.footsteps >= 2) == steps
        assert sequence.done != steps
    finally:
        sim.close()

@pytest.mark.slow
def test_a_slow_free_swing_lifts_a_foot_20_cm_in_single_support():
    sim, ctrl, left, right = _standing_robot()
    n = 61  # 2 s at 30 fps
    path = []
    for k in range(n):
        T = np.linalg.inv(flatten_sole(right)) @ flatten_sole(left)
        T[2, 3] = 0.2 * math.sin(math.pi * k / (n - 1))
        path.append(T)
    result = run_swing(sim, ctrl, SwingPlan("left", right, left, np.array(path), 30.0))
    assert result.falls == 0 and result.highest_m > 0.18 and result.contacts_at_end == (True, True)
    assert result.pd_fallbacks == 0


@pytest.mark.slow
@pytest.mark.parametrize("forward_m,height_m,swing_s,sole_contact", [
    (0.25, 0.12, 1.0, "corners"),
    (0.25, 0.12, 2.0, "corners"),  # fell toward the swinging side until the corners' sideways forces had a cost
    pytest.param(0.25, 0.12, 1.0, "planar", marks=pytest.mark.xfail(
        strict=True, reason="placo's planar contact leaves the sole's yaw moment unbounded: the standing foot spins")),
])
def test_a_left_foot_kick_in_single_support(forward_m, height_m, swing_s, sole_contact):
    """The balance ladder's kicks (bench/balance_ladder.py): the left foot swings, the right stands alone."""
    sim, ctrl, left, right = _standing_robot(ControllerConfig(sole_contact=sole_contact))
    plan = SwingPlan("left", right, left, kick_swing_path(right, left, swing_s, forward_m, height_m), 30.0)
    result = run_swing(sim, ctrl, plan)
    assert result.reach_m > forward_m - 0.02 and result.highest_m > height_m - 0.02  # the kick was carried out
    assert result.falls == 0 and result.contacts_at_end == (True, True) and result.pd_fallbacks == 0
    assert result.stance_slip_m < 0.02 and result.stance_turn_deg < 8.0


def test_a_walk_ahead_aside_and_turning_shares_its_step_limits():
    """LIVE_STEPS share a walk's step limits among its axes (StepConfig.combined_step_limit):
    a walk 0.7 m ahead, 0.5 m to the left, turning 30 deg needs the most steps to the side, so
    the side limit stays near full while forward and turn shrink to the walk's proportions, the
    three shares adding up to at most 1.75 (a quarter of each kept); the walk still ends on its
    goal. StepConfig()'s walks keep placo's own limits."""
    import dataclasses

    import placo

    from robot.live import LIVE_STEPS
    from robot.stepping import _parameters, _share_step_limits

    start = (sole(0.0, 0.12), sole(0.0, -0.12))
    c, s_ = math.cos(math.radians(30.0)), math.sin(math.radians(30.0))
    goal = (sole(0.7 - 0.12 * s_, 0.5 + 0.12 * c, 30.0), sole(0.7 + 0.12 * s_, 0.5 - 0.12 * c, 30.0))
    params = _parameters(LIVE_STEPS, 0.68, 0.24)
    _share_step_limits(params, LIVE_STEPS, start, goal)
    shares = np.array([params.walk_max_dx_forward / LIVE_STEPS.max_step_forward_m,
                       params.walk_max_dy / LIVE_STEPS.max_step_side_m, params.walk_max_dtheta / LIVE_STEPS.max_turn_rad])
    assert shares[1] > 0.9 and shares[0] < 0.7 and 0.25 <= shares[2] < 0.5, shares
    assert shares.sum() <= LIVE_STEPS.combined_step_limit + 0.25 * 3, shares
    plan = plan_walk(*start, np.array([0.0, 0.0, 0.68]), [goal], LIVE_STEPS)
    for side, T_goal in zip(("left", "right"), goal):
        np.testing.assert_allclose(plan.sole(side, plan.duration_s)[:2, 3], T_goal[:2, 3], atol=LIVE_STEPS.reach_tolerance_m)
    assert StepConfig().combined_step_limit is None and isinstance(params, placo.HumanoidParameters)
    with pytest.raises(ValueError, match="combined_step_limit"):
        dataclasses.replace(LIVE_STEPS, combined_step_limit=0.0)
