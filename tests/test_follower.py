"""robot/follower.py, the one reference follower of `robot track` and the live app, on the real
MuJoCo G1 under the real placo controller: the ramp-in, the live limits, stepping; and both loops
going through it."""

import os

import numpy as np
import pytest

from robot.control import WholeBodyController
from robot.follower import FollowConfig, ReferenceFollower
from robot.reference import ReferenceFrame, RobotReference, stand_motion, walk_motion
from robot.sim import SimulatedG1

os.environ.setdefault("MUJOCO_GL", "egl")

RIGHT_SHOULDER_PITCH = 22  # JOINT_NAMES index


@pytest.fixture()
def rig():
    sim = SimulatedG1(realtime=False)
    sim.reset()
    controller = WholeBodyController()
    controller.reset(sim.observe())
    yield sim, controller
    sim.close()


def _reference(sim, controller, motion) -> RobotReference:
    state = sim.observe()
    return RobotReference(motion, controller.robot.get_T_world_frame("pelvis")[:3, :3], state.base_pos_m)


class Squat:
    """A reference (a ReferenceSource) standing with its CoM `depth_m` lower: deeper than the legs hold."""

    soles = contacts = None
    fps = 30.0

    def __init__(self, q_rad, R_torso, depth_m):
        self.q_rad, self.R_torso, self.depth_m = q_rad, R_torso, depth_m

    def steps(self) -> bool:
        return False

    def frame(self, t_s):
        return ReferenceFrame(self.q_rad, np.zeros(29), np.array([0.0, 0.0, -self.depth_m]), self.R_torso,
                              (True, True))


def _run(sim, follower, seconds, t0=0.0):
    targets, t = [], t0
    dt = follower.controller.config.control_dt_s
    while t < t0 + seconds - 1e-9:
        tau = follower.tick(sim.observe(), t)
        targets.append(follower.last_target)
        sim.act(tau)
        sim.step(follower.controller.config.physics_steps_per_tick)
        t += dt
    return targets


def test_the_ramp_in_goes_from_the_pose_at_the_start_to_the_reference(rig):
    sim, controller = rig
    reference = _reference(sim, controller, stand_motion(sim, 2.0))
    sim.reset()
    controller.reset(sim.observe())
    q_from = reference.joint_pos[0].copy()
    q_from[RIGHT_SHOULDER_PITCH] -= 0.6  # the arm raised forward
    follower = ReferenceFollower(controller, FollowConfig(ramp_in_s=0.4))
    follower.start(reference, 0.0, q_from)
    assert not follower.stepping  # standing: no footwork
    targets = _run(sim, follower, 0.8)
    shoulder = np.array([t.q_rad[RIGHT_SHOULDER_PITCH] for t in targets])
    stand = reference.joint_pos[0, RIGHT_SHOULDER_PITCH]
    assert shoulder[0] == pytest.approx(q_from[RIGHT_SHOULDER_PITCH], abs=1e-9)
    assert stand - 0.6 < shoulder[len(shoulder) // 4] < stand  # half way into the ramp: in between
    assert shoulder[-1] == pytest.approx(stand, abs=1e-9)  # after it: the reference
    assert np.all(np.diff(shoulder) >= -1e-12)  # monotonic (smoothstep)
    assert controller.fall is None


def test_the_live_limits_slow_a_jump_and_stop_a_squat_at_its_depth(rig):
    sim, controller = rig
    q_stand = np.asarray(sim.observe().joint_pos_rad, float)
    R_torso = controller.robot.get_T_world_frame("torso_link")[:3, :3].copy()
    q_jump = q_stand.copy()
    q_jump[RIGHT_SHOULDER_PITCH] -= 1.5
    follower = ReferenceFollower(controller, FollowConfig(ramp_in_s=0.0, max_joint_speed_rad_s=4.0, max_squat_m=0.2))
    follower.start(Squat(q_jump, R_torso, depth_m=0.35), 0.0, q_stand)
    targets = _run(sim, follower, 1.0)
    steps = np.abs(np.diff([t.q_rad for t in targets], axis=0)).max(axis=1)
    assert steps.max() <= 4.0 * controller.config.control_dt_s + 1e-9  # never faster than 4 rad/s
    assert follower.speed_limited_ticks > 50  # 1.5 rad at 4 rad/s: ~0.375 s of ticks
    assert targets[-1].q_rad[RIGHT_SHOULDER_PITCH] == pytest.approx(q_jump[RIGHT_SHOULDER_PITCH], abs=1e-9)
    assert all(t.com_offset_m[2] == pytest.approx(-0.2) for t in targets)  # the squat stops at its limit
    assert controller.fall is None


def test_a_walking_reference_is_stepped_and_planted_when_stepping_is_off(rig):
    sim, controller = rig
    reference = _reference(sim, controller, walk_motion(sim, 0.5, 0.0, walk_s=3.0, turn_s=0.5))
    sim.reset()
    controller.reset(sim.observe())
    q0 = reference.joint_pos[0]
    follower = ReferenceFollower(controller, FollowConfig())
    follower.start(reference, 0.0, q0)
    assert reference.steps() and follower.stepping
    _run(sim, follower, 1.5)
    assert follower.last_steps is not None and follower.footwork.footsteps > 0
    planted = ReferenceFollower(controller, FollowConfig(stepping=False))
    planted.start(reference, 0.0, q0)
    assert not planted.stepping


def test_both_loops_go_through_the_follower(rig):
    """`robot track` and the live tracker set the controller's reference through ReferenceFollower:
    the live one with the live limits and its online reference, stepping off (feet planted)."""
    import robot.tracking
    from engine import skeleton as sk
    from robot.live import LiveConfig, LiveTracker, OnlineReference

    sim, _ = rig
    assert robot.tracking.ReferenceFollower is ReferenceFollower
    tracker = LiveTracker(sim, config=LiveConfig(max_joint_speed_rad_s=3.0, max_squat_m=0.1))
    pose, trans = sk.rest_pose_upright(1)
    pose[0, 16], pose[0, 17] = [0, 0, -1.3], [0, 0, 1.3]
    joints = sk.joints_from_pose(pose, trans)[0]
    tracker.reset(lambda t_s: joints)
    for _ in range(50):
        tracker.tick(lambda t_s: joints)
    follower = tracker.follower
    assert isinstance(follower, ReferenceFollower) and isinstance(follower.source, OnlineReference)
    assert (follower.config.max_joint_speed_rad_s, follower.config.max_squat_m) == (3.0, 0.1)
    assert follower.config.stepping is False and not follower.stepping
    assert np.array_equal(tracker.controller._q_ref, np.clip(follower.last_target.q_rad,
                                                             *tracker.controller._joint_limits.T))
