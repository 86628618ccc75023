"""robot/control.py: the placo whole-body balance controller on the real MuJoCo G1 (no mocks)."""

import dataclasses

import numpy as np
import pytest

from robot import g1
from robot.control import ControllerConfig, ControlReferenceError, FallDetector, WholeBodyController, trunk_tilt_deg
from robot.reference import stand_motion
from robot.tracking import track
from robot.sim import SimulatedG1

DT_S = ControllerConfig().control_dt_s
PUSH_START_S, PUSH_DURATION_S = 0.5, 0.2


@pytest.fixture(scope="module")
def sim():
    return SimulatedG1(realtime=False)


@pytest.fixture(scope="module")
def controller():
    return WholeBodyController()


def run(sim, ctrl, seconds, push_n=None, reference=None):
    """Closed loop from the stand keyframe; push_n (3,) N on the pelvis for PUSH_DURATION_S
    from PUSH_START_S. Returns (min pelvis height m, max tilt deg, first fall or None)."""
    sim.reset()
    ctrl.reset(sim.observe())
    min_z, max_tilt = np.inf, 0.0
    for k in range(int(round(seconds / DT_S))):
        t = k * DT_S
        force = push_n if push_n is not None and PUSH_START_S <= t < PUSH_START_S + PUSH_DURATION_S else np.zeros(3)
        sim.data.xfrc_applied[sim._base_body, :3] = force
        if reference is not None:
            reference(ctrl, t)
        state = sim.observe()
        tau = ctrl.step(state)
        assert np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= ctrl.torque_limits_nm + 1e-9)
        min_z = min(min_z, float(state.base_pos_m[2]))
        max_tilt = max(max_tilt, trunk_tilt_deg(state.base_quat_wxyz))
        if ctrl.fall is not None:
            break
        sim.act(tau)
        sim.step(ctrl.config.physics_steps_per_tick)
    sim.data.xfrc_applied[:] = 0.0
    return min_z, max_tilt, ctrl.fall


def test_stands_5_s(sim, controller):
    min_z, max_tilt, fall = run(sim, controller, 5.0)
    assert fall is None
    assert min_z > 0.75 and max_tilt < 3.0, (min_z, max_tilt)
    com_drift = np.linalg.norm(controller.robot.com_world() - controller.com_stand_m)
    assert com_drift < 0.01
    assert np.median(controller.stats.solve_times_s) < 2e-3  # s per QP


@pytest.mark.parametrize("direction", [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0)], ids=["front", "side"])
def test_survives_20_n_push(sim, controller, direction):
    failures = controller.stats.qp_failures
    min_z, max_tilt, fall = run(sim, controller, 2.0, push_n=20.0 * np.array(direction))
    assert fall is None and min_z > 0.7 and max_tilt < 10.0, (min_z, max_tilt)
    assert controller.stats.qp_failures == failures
    slip = max(np.linalg.norm((controller.sole_positions_m()[s] - controller.T_world_sole_start[s][:3, 3])[:2])
               for s in ("left", "right"))
    assert slip < 0.01


def test_follows_a_squat_reference(sim, controller):
    """A reference whose pelvis drops 0.12 m (cosine, 1.5 s): the robot's pelvis drops > 5 cm."""
    motion = stand_motion(sim, 2.5, fps=50.0)
    t = np.arange(motion.n_frames) / motion.fps
    drop = 0.12 * 0.5 * (1 - np.cos(np.pi * np.clip((t - 0.5) / 1.5, 0, 1)))
    root = motion.root_pos.copy()
    root[:, 2] -= drop
    motion = dataclasses.replace(motion, root_pos=root)
    result = track(sim, motion, controller, ramp_in_s=0.2)
    assert result.falls == 0
    assert result.pelvis_height_m[0] - result.pelvis_height_m.min() > 0.05
    assert result.foot_slip_m < 0.01
    assert result.real_time_factor > 0 and np.isfinite(result.solve_time_median_ms)


def test_non_finite_reference_is_refused_and_the_command_stays(sim, controller):
    sim.reset()
    controller.reset(sim.observe())
    sim.act(controller.step(sim.observe()))
    sim.step(2)
    tau = controller.step(sim.observe())
    sim.act(tau)
    before = sim.data.ctrl.copy()
    q_bad = sim.stand_joint_pos_rad.copy()
    q_bad[g1.JOINT_INDEX["left_knee_joint"]] = np.nan
    with pytest.raises(ControlReferenceError, match="q_ref_joints.*left_knee_joint") as error:
        controller.set_reference(q_bad)
    assert error.value.field == "q_ref_joints"
    with pytest.raises(ControlReferenceError, match="com_offset_m"):
        controller.set_reference(sim.stand_joint_pos_rad, com_offset_m=[0.0, np.inf, 0.0])
    assert np.array_equal(sim.data.ctrl, before)
    after = controller.step(sim.observe())  # the previous (finite) reference is still tracked
    assert np.all(np.isfinite(after)) and np.abs(after - tau).max() < 5.0


def test_fallback_engages_when_the_qp_is_infeasible(sim):
    """Hard CoM, feet and posture tasks that contradict each other: the first solve fails,
    the relaxed re-solve (soft, no torque limits) drives the motors; with an extra
    contradictory pair of hard tasks even that fails and PD + gravity takes over."""
    config = ControllerConfig(foot_priority="hard", com_priority="hard", posture_priority="hard")
    ctrl = WholeBodyController(config)
    sim.reset()
    ctrl.reset(sim.observe())
    q_ref = sim.stand_joint_pos_rad + 0.6  # far from the pose, hard: inconsistent with hard feet and CoM
    ctrl.set_reference(q_ref, com_offset_m=[0.0, 0.0, -0.2])
    tau = ctrl.step(sim.observe())
    assert ctrl.stats.qp_failures == 1 and ctrl.stats.relaxed_solves == 1, ctrl.last_message
    assert "relaxed" in ctrl.last_message
    assert np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= ctrl.torque_limits_nm)

    for target in (0.0, 1.0):  # qdd_knee = kp (target - q) twice, hard: never both
        extra = ctrl.solver.add_joints_task()
        extra.set_joint("left_knee_joint", target, 0.0, 0.0)
        extra.configure(f"contradiction_{target}", "hard", 1.0)
    tau = ctrl.step(sim.observe())
    assert ctrl.stats.pd_fallbacks == 1, ctrl.last_message
    assert "PD + gravity" in ctrl.last_message
    assert np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= ctrl.torque_limits_nm)
    sim.act(tau)
    for _ in range(20):  # 0.08 s of failures > fall_after_failures_s: declared a fall
        sim.act(ctrl.step(sim.observe()))
        sim.step(2)
    assert ctrl.fall is not None and "failed solves" in ctrl.fall.reason


def test_fall_detection_fires_on_a_large_push(sim, controller):
    _, _, fall = run(sim, controller, 3.0, push_n=np.array([0.0, 600.0, 0.0]))
    assert fall is not None, "a 600 N side push must tip the G1 over"
    assert ("tilt" in fall.reason or "pelvis height" in fall.reason or "failed solves" in fall.reason)
    assert controller.stats.falls >= 1
    tau = controller.step(sim.observe())  # fallen: damping only, still finite and limited
    assert np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= controller.torque_limits_nm)


def test_track_stops_at_max_falls_instead_of_resetting(sim, controller):
    """track(max_falls=1) ends the run at the first fall (bench/kick_hold.py counts kicks this way);
    without it a fall is reset and the run goes on to the reference's end."""
    def push(sim_, t_s):
        sim_.data.xfrc_applied[sim_._base_body, :3] = (0.0, 600.0, 0.0) if 0.5 <= t_s < 0.7 else (0.0, 0.0, 0.0)

    motion = stand_motion(sim, 4.0)
    stopped = track(sim, motion, controller, ramp_in_s=0.0, on_tick=push, max_falls=1)
    assert stopped.falls == 1 and stopped.time_s[-1] < 3.0
    went_on = track(sim, motion, controller, ramp_in_s=0.0, on_tick=push)
    assert went_on.falls == 1 and went_on.time_s[-1] > 3.9
    sim.data.xfrc_applied[:] = 0.0
    with pytest.raises(ValueError, match="max_falls"):
        track(sim, motion, controller, max_falls=0)

def test_trunk_tilt_is_the_pelvis_z_axis_from_vertical():
    for angle_deg, axis in ((0.0, (1, 0, 0)), (30.0, (1, 0, 0)), (75.0, (0.6, 0.8, 0)), (120.0, (0, 1, 0))):
        half = np.radians(angle_deg) / 2
        q = np.concatenate([[np.cos(half)], np.sin(half) * np.asarray(axis, float)])
        assert trunk_tilt_deg(2.5 * q) == pytest.approx(angle_deg, abs=1e-6)  # any norm
    assert trunk_tilt_deg(np.array([np.cos(0.4), 0.0, 0.0, np.sin(0.4)])) == pytest.approx(0.0, abs=1e-6)  # yaw only
    assert np.isnan(trunk_tilt_deg(np.zeros(4)))


def test_fall_detector_thresholds(sim):
    sim.reset()
    assert FallDetector().check(sim.observe()) is None
    sim.data.qpos[sim._base_qpos + 3:sim._base_qpos + 7] = (np.cos(0.5), np.sin(0.5), 0.0, 0.0)  # 57 deg roll
    event = FallDetector(max_tilt_deg=45.0).check(sim.observe())
    assert event is not None and "trunk tilt 57 deg" in event.reason
    sim.data.qpos[sim._base_qpos + 2] = 0.3
    assert "pelvis height 0.30 m" in FallDetector().check(sim.observe()).reason
    sim.reset()


def test_estop_holds_the_pose(sim, controller):
    run(sim, controller, 0.5)
    q0 = sim.observe().joint_pos_rad
    controller.estop()
    assert controller.estopped
    for _ in range(250):  # 1 s
        sim.act(controller.step(sim.observe()))
        sim.step(2)
    state = sim.observe()
    assert np.abs(state.joint_pos_rad - q0).max() < 0.05
    assert controller.fall is None and state.base_pos_m[2] > 0.75
    controller.release()
    assert not controller.estopped


def test_config_is_validated():
    with pytest.raises(ValueError, match="foot_priority"):
        ControllerConfig(foot_priority="scaled")
    with pytest.raises(ValueError, match="com_xy_weight"):
        ControllerConfig(com_xy_weight=-1.0)
    with pytest.raises(ValueError, match="sole_contact must be 'corners' or 'planar'"):
        ControllerConfig(sole_contact="flat")


def test_standing_feet_do_not_creep_on_the_floor():
    """MuJoCo's soft friction let standing soles creep apart (~0.3 mm/s: 3.2 cm in 100 s, and an idle
    live robot fell once its stance had widened); with a cost on the corner contacts' sideways forces
    (ControllerConfig.corner_tangential_weight) they stay put."""
    sim = SimulatedG1(realtime=False)
    controller = WholeBodyController()
    result = track(sim, stand_motion(sim, 15.0), controller, ramp_in_s=0.0)
    assert result.falls == 0
    assert result.foot_slip_m < 1e-3, f"the soles crept {1e3 * result.foot_slip_m:.1f} mm in 15 s"
    sim.close()
