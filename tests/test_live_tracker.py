"""robot/live.py on the real MuJoCo G1 with the real placo controller: a reference that
jumps is followed no faster than the speed limit and without a fall; bad reference
frames never reach the motors."""

import os

import numpy as np
import pytest

from engine import skeleton as sk
from robot.live import LiveConfig, LiveTracker
from robot.sim import SimulatedG1

os.environ.setdefault("MUJOCO_GL", "egl")

SMPL_L_SHOULDER, SMPL_R_SHOULDER = 16, 17


def _pose(right_arm_up: bool) -> np.ndarray:
    """(24, 3) SMPL joints standing, arms down, or the right arm straight up."""
    pose, trans = sk.rest_pose_upright(1)
    pose[0, SMPL_L_SHOULDER] = [0, 0, -1.3]
    pose[0, SMPL_R_SHOULDER] = [0, 0, -1.4 if right_arm_up else 1.3]
    return sk.joints_from_pose(pose, trans)[0]


@pytest.fixture()
def sim():
    sim = SimulatedG1(realtime=False)
    yield sim
    sim.close()


@pytest.fixture()
def trackers():
    """LiveTracker(sim, ...) made here are closed (their footwork planner's process ends) after the test."""
    made = []

    def make(*args, **kwargs):
        made.append(LiveTracker(*args, **kwargs))
        return made[-1]

    yield make
    for tracker in made:
        tracker.close()


def _wrist_z(tracker):
    return float(tracker.controller.robot.get_T_world_frame("right_wrist_yaw_link")[2, 3])


def test_a_jumping_reference_is_followed_at_the_speed_limit_without_a_fall(sim, trackers):
    down, up = _pose(False), _pose(True)
    tracker = trackers(sim, config=LiveConfig(max_joint_speed_rad_s=4.0))
    reference = lambda t_s: up if t_s >= 1.0 else down  # noqa: E731
    tracker.reset(reference)
    targets, wrist = [], []
    while tracker.clock_s < 3.0:
        report = tracker.tick(reference)
        assert report.fell is None, report.fell
        targets.append(report.q_ref_rad)
        wrist.append(_wrist_z(tracker))
    steps = np.abs(np.diff(np.array(targets), axis=0)).max(axis=1)  # (ticks - 1,) rad per tick
    assert steps.max() <= 4.0 * tracker.dt_s + 1e-9
    assert tracker.speed_limited_ticks > 10  # the jump was slowed, over many ticks
    at_1s = int(1.0 / tracker.dt_s)
    assert max(wrist) > wrist[at_1s] + 0.4, f"the wrist rose {max(wrist) - wrist[at_1s]:.2f} m"
    assert tracker.falls == 0


def test_bad_reference_frames_never_reach_the_motors(sim, trackers):
    down = _pose(False)
    broken = down.copy()
    broken[5] = np.nan
    tracker = trackers(sim)
    tracker.reset(lambda t_s: down)
    while tracker.clock_s < 0.6:
        tracker.tick(lambda t_s: down)
    held = tracker.tick(lambda t_s: down).q_ref_rad
    for _ in range(50):
        report = tracker.tick(lambda t_s: broken)
        assert np.isfinite(report.torques_nm).all() and np.isfinite(report.q_ref_rad).all()
    assert tracker.reference_errors >= 1
    assert "joint 'right_knee' is [nan nan nan] (NaN or infinite)" in report.reference_error
    assert np.abs(report.q_ref_rad - held).max() < 0.05  # the last good frame goes on
    assert tracker.falls == 0


def test_a_reference_refused_at_the_restart_holds_the_pose_until_a_good_one(sim, trackers):
    """The loop never dies on a bad reference: the robot holds its pose (the e-stop), says why,
    and follows again once release() finds a good reference."""
    up = _pose(True)
    absurd = np.full((24, 3), 1e308)
    tracker = trackers(sim)
    tracker.reset(lambda t_s: absurd)  # what a (re)start reads first is refused
    assert "the reference at the restart was refused" in tracker.held_reason and "beyond 10.0 m" in tracker.held_reason
    base_z = []
    while tracker.clock_s < 1.0:
        report = tracker.tick(lambda t_s: absurd)
        assert report.held and np.isfinite(report.torques_nm).all()
        base_z.append(float(sim.observe().base_pos_m[2]))
    assert tracker.falls == 0 and min(base_z) > 0.7  # held standing
    assert not tracker.release(lambda t_s: absurd) and "still refused" in tracker.held_reason
    assert tracker.release(lambda t_s: up) and tracker.held_reason == ""
    wrist0 = _wrist_z(tracker)
    while tracker.clock_s < 3.0:
        assert not tracker.tick(lambda t_s: up).held
    assert _wrist_z(tracker) > wrist0 + 0.3 and tracker.falls == 0 and tracker.holds == 1  # it follows again


def test_tilt_limit_leans_back_to_the_limit_and_keeps_the_heading():
    from engine import rotations as rot
    from robot.follower import tilt_limited as _tilt_limited

    upright_turned = np.asarray(rot.axis_angle_to_matrix(np.array([0, 0, 0.7])))
    assert np.allclose(_tilt_limited(upright_turned, 40.0), upright_turned)
    leaned = upright_turned @ np.asarray(rot.axis_angle_to_matrix(np.array([0, np.radians(70), 0])))
    limited = _tilt_limited(leaned, 40.0)
    assert np.degrees(np.arccos(limited[2, 2])) == pytest.approx(40.0, abs=1e-6)
    heading = lambda R: np.arctan2(R[1, 0], R[0, 0])  # noqa: E731
    assert heading(limited) == pytest.approx(heading(leaned), abs=1e-6)
    assert np.allclose(limited.T @ limited, np.eye(3), atol=1e-9)


def test_a_squat_deeper_than_the_robot_holds_is_followed_to_the_limit(sim, trackers):
    pose, trans = sk.rest_pose_upright(1)
    for shoulder, angle in ((SMPL_L_SHOULDER, -1.3), (SMPL_R_SHOULDER, 1.3)):
        pose[0, shoulder] = [0, 0, angle]
    standing = sk.joints_from_pose(pose, trans)[0]
    deep = pose.copy()
    deep[0, 1] = deep[0, 2] = [-2.0, 0, 0]  # hips flexed (SMPL x: pitch)
    deep[0, 4] = deep[0, 5] = [2.2, 0, 0]  # knees bent
    deep_joints = sk.joints_from_pose(deep, trans)[0]
    deep_joints -= [0, 0, deep_joints[:, 2].min() - standing[:, 2].min()]  # soles back on the floor
    tracker = trackers(sim, config=LiveConfig(max_squat_m=0.2, stepping=False))  # this squat's ankles move
    reference = lambda t_s: deep_joints if t_s >= 0.8 else standing  # noqa: E731
    tracker.reset(reference)
    com_z = []
    while tracker.clock_s < 4.0:
        report = tracker.tick(reference)
        assert report.fell is None, report.fell
        com_z.append(float(tracker.controller.robot.com_world()[2]))
    drop_m = com_z[-1] - com_z[int(0.7 / tracker.dt_s)]
    assert -0.3 < drop_m < -0.1, f"the CoM went {drop_m:.2f} m"  # it squats, to about the limit
    assert tracker.falls == 0


def test_a_reference_that_turns_on_the_spot_does_not_twist_the_planted_robot(sim, trackers):
    """A whole-body turn (90 deg in 3 s, the model's "stand still" drifts ~35 deg in 90 s) is
    turned back onto the planted feet: the torso target keeps the feet's heading, the soles do
    not spin on the floor, and the tracker says the reference turns."""
    from engine import rotations as rot
    from robot.live import feet_heading_rad
    from robot.retarget import yaw_of

    down = _pose(False)

    def turned(t_s: float) -> np.ndarray:
        yaw = np.radians(90.0) * min(max(t_s - 0.5, 0.0) / 3.0, 1.0)
        return down @ rot.rotation_about_z(yaw).T

    assert abs(feet_heading_rad(turned(5.0)) - feet_heading_rad(down) - np.radians(90.0)) < 1e-6
    tracker = trackers(sim, config=LiveConfig(stepping=False))  # the feet planted
    tracker.reset(turned)
    soles0 = [yaw_of(tracker.controller.robot.get_T_world_frame(f)[:3, :3]) for f in ("left_foot", "right_foot")]
    while tracker.clock_s < 5.0:
        assert tracker.tick(turned).fell is None
    soles = [yaw_of(tracker.controller.robot.get_T_world_frame(f)[:3, :3]) for f in ("left_foot", "right_foot")]
    assert max(abs(np.degrees(a - b)) for a, b in zip(soles, soles0)) < 3.0
    torso_yaw = yaw_of(tracker.controller.robot.get_T_world_frame("torso_link")[:3, :3])
    assert abs(np.degrees(torso_yaw)) < 10.0
    assert tracker.walking_reference and tracker.falls == 0



def _standing() -> np.ndarray:
    return _pose(False)


@pytest.mark.parametrize("kind", ["walk", "left", "right"])
def test_the_live_robot_steps_where_the_reference_walks_and_turns(sim, trackers, kind):
    """A reference that walks forward (0.5 m/s) or turns on the spot (90 deg in 3 s) is stepped:
    walks planned in the footwork process from where the robot stands, at its own pace, no fall."""
    from engine import rotations as rot
    from robot.retarget import yaw_of

    stand = _standing()

    def reference(t_s: float) -> np.ndarray:
        u = max(0.0, t_s - 1.0)
        if kind == "walk":
            return stand + np.array([0.5 * min(u, 6.0), 0.0, 0.0])
        sign = 1.0 if kind == "left" else -1.0
        return stand @ rot.rotation_about_z(sign * np.radians(90.0) * min(u / 3.0, 1.0)).T

    tracker = trackers(sim)
    tracker.reset(reference)
    stepped = False
    while tracker.clock_s < 9.0:
        assert tracker.tick(reference).fell is None
        stepped |= tracker.stepping
    state = sim.observe()
    yaw_deg = np.degrees(yaw_of(np.asarray(rot.quat_wxyz_to_matrix(state.base_quat_wxyz))))
    assert stepped and tracker.falls == 0 and tracker.walk_error == ""
    if kind == "walk":  # the first walk's next is planned from where it ends and stepped on at once
        assert state.base_pos_m[0] > 0.8 and abs(yaw_deg) < 10, (state.base_pos_m, yaw_deg)
        assert tracker.chained_walks >= 1
    else:
        assert (yaw_deg > 20) if kind == "left" else (yaw_deg < -20), yaw_deg  # ~5 deg/s: its own pace
        assert np.linalg.norm(state.base_pos_m[:2]) < 0.2


def test_a_walk_goes_at_most_its_length_and_the_robot_lags_at_most_its_lag(sim, trackers):
    """A reference 3 m ahead in 2 s: the next walk goes 0.4 m (walk_max_m) the reference's way, and
    the robot is tied to at most 0.8 m (max_lag_m) behind it: it is never asked to catch up."""
    stand = _standing()
    far = stand + np.array([3.0, 0.0, 0.0])
    reference = lambda t_s: stand if t_s < 0.5 else far  # noqa: E731
    tracker = trackers(sim, config=LiveConfig(walk_max_m=0.4, max_lag_m=0.8))
    tracker.reset(reference)
    left, right = tracker._walk_goal(reference, 0.0)
    start_x = tracker._robot_stance()[0]
    assert 0.5 * (left[0, 3] + right[0, 3]) - start_x == pytest.approx(0.4, abs=1e-3)
    assert tracker._walk_anchor[1][0] - start_x == pytest.approx(0.8, abs=1e-3)  # the anchor slid: 0.8 m, not 3
    left, right = tracker._walk_goal(lambda t_s: far, 0.0)  # the reference stands there: 0.8 m still to go
    assert 0.5 * (left[0, 3] + right[0, 3]) - start_x == pytest.approx(0.4, abs=1e-3)


def test_a_walk_takes_at_most_walk_max_steps_footsteps(sim, trackers):
    """A side step of 1 m to the left: at the live steps' 0.08 m a step (max_step_side_m) the next
    walk goes 6 steps' worth (walk_max_steps), 0.48 m, not walk_max_m's 0.8."""
    stand = _standing()
    beside = stand + np.array([0.0, 1.0, 0.0])
    reference = lambda t_s: stand if t_s < 0.5 else beside  # noqa: E731
    tracker = trackers(sim, config=LiveConfig(walk_max_m=0.8, walk_max_steps=6))
    tracker.reset(reference)
    start_x, start_y, _ = tracker._robot_stance()
    left, right = tracker._walk_goal(reference, 0.0)
    side_m = tracker.config.step_config.max_step_side_m
    assert 6 * side_m < 0.8
    assert 0.5 * (left[1, 3] + right[1, 3]) - start_y == pytest.approx(6 * side_m, abs=1e-3)
    assert abs(0.5 * (left[0, 3] + right[0, 3]) - start_x) < 0.01



def test_a_reference_that_turns_on_and_on_is_followed_the_way_it_turns(sim, trackers):
    """The model's "turn left" turns ~40 deg/s for seconds, far faster than the robot: the robot
    turns left all along, walk after walk (the lag was once held only between walks: by a
    walk's end the reference was 184 deg past the robot, which reads as 176 deg to the right,
    and the robot turned back 117 deg)."""
    from engine import rotations as rot
    from robot.retarget import yaw_of

    stand = _standing()
    reference = lambda t_s: stand @ rot.rotation_about_z(np.radians(40.0) * max(0.0, t_s - 1.0)).T  # noqa: E731
    tracker = trackers(sim)
    tracker.reset(reference)
    turned_deg, last = 0.0, 0.0
    while tracker.clock_s < 14.0:
        assert tracker.tick(reference).fell is None
        yaw = float(np.degrees(yaw_of(np.asarray(rot.quat_wxyz_to_matrix(sim.observe().base_quat_wxyz)))))
        step = (yaw - last + 180.0) % 360.0 - 180.0
        turned_deg, last = turned_deg + step, yaw
        assert turned_deg > -10.0, tracker.clock_s
    assert turned_deg > 120.0 and tracker.chained_walks >= 1, (turned_deg, tracker.chained_walks)


def test_a_reference_far_from_the_origin_is_followed(sim, trackers):
    """A long session's plan walks far from the engine's origin (11.6 m after 140 s of prompts):
    the live reference is checked for its shape, not for where it stands, and followed."""
    far = _pose(True) + np.array([40.0, -25.0, 0.0])
    tracker = trackers(sim, config=LiveConfig(stepping=False))
    tracker.reset(lambda t_s: far)
    while tracker.clock_s < 1.5:
        report = tracker.tick(lambda t_s: far)
    assert not tracker.held_reason and tracker.reference_errors == 0 and report.fell is None
    assert _wrist_z(tracker) > 1.2  # the raised arm is followed


def _lying() -> np.ndarray:
    """(24, 3) the standing body laid on its back on the floor (pelvis 0.15 m up)."""
    stand = _standing()
    R_back = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])  # pitched 90 deg: up -> -x
    return (stand - stand[0]) @ R_back.T + np.array([0.0, 0.0, 0.15])


def test_stand_in_rules_name_what_the_robot_cannot_do():
    from robot.stand_in import StandInRules

    rules = StandInRules()
    stand = _standing()
    assert rules.kind(stand) == ""
    assert rules.kind(stand + np.array([0.0, 0.0, 0.15])) == "jump"  # both feet up
    one_foot = stand.copy()
    one_foot[[7, 10], 2] += 0.3  # a kick: one foot up is not a jump
    assert rules.kind(one_foot) == ""
    assert rules.kind(_lying()) == "lying down"
    half_down = _lying() + np.array([0.0, 0.0, 0.3])  # lying 0.45 m up: on the way down (or up)
    assert rules.kind(half_down) == "lying down"
    bow = _standing()
    upper = [3, 6, 9] + list(range(12, 24))  # the spine, the head and the arms, bent 90 deg forward at the pelvis
    bow[upper] = bow[0] + (bow[upper] - bow[0]) @ np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]).T
    assert rules.kind(bow) == "", "a bow from the hips is not lying down"
    assert rules.kind(stand, pelvis_speed_m_s=3.0) == "run" and rules.kind(stand, pelvis_speed_m_s=1.2) == ""


@pytest.mark.parametrize("kind", ["jump", "lying down"])
def test_a_reference_the_robot_cannot_do_gets_the_stand_pose_instead_and_no_fall(sim, trackers, kind):
    """A jump's flight (the body 0.2 m up for 0.4 s) or lying on the floor (1 s to 4 s): the
    robot stands instead, says so (stand_in, stand_ins), and takes the reference up again after."""
    stand = _pose(True)  # the right arm up: followed before and after, dropped (the stand pose) during
    away = stand + np.array([0.0, 0.0, 0.2]) if kind == "jump" else _lying()
    end_s = 1.4 if kind == "jump" else 4.0
    reference = lambda t_s: away if 1.0 <= t_s < end_s else stand  # noqa: E731
    tracker = trackers(sim)
    tracker.reset(reference)
    seen, wrist_during = set(), []
    while tracker.clock_s < end_s + 1.5:
        assert tracker.tick(reference).fell is None
        seen.add(tracker.stand_in)
        if 1.0 + 0.5 < tracker.clock_s < end_s:
            wrist_during.append(_wrist_z(tracker))
    assert seen == {"", kind} and tracker.stand_ins == {kind: 1}
    assert tracker.stand_in == "" and tracker.falls == 0 and tracker.reference_errors == 0
    assert _wrist_z(tracker) > 1.2  # the raised arm is followed again
    if kind == "lying down":  # ... and was let down while the robot stood in for the reference
        assert min(wrist_during) < 1.0, min(wrist_during)


def test_a_reference_on_the_floor_at_the_restart_is_held_and_says_why(sim, trackers):
    tracker = trackers(sim)
    tracker.reset(lambda t_s: _lying())
    assert "lying down" in tracker.held_reason
    for _ in range(100):
        assert tracker.tick(lambda t_s: _lying()).fell is None
    assert tracker.release(lambda t_s: _standing()) and not tracker.held_reason


def test_a_reference_that_kicks_is_swung_on_one_foot(sim, trackers):
    """The right leg swung forward and up (hip flexed 0.8 rad, 1.2-2.3 s) while the left foot
    stands: the live robot shifts onto its left foot and swings its right one (a free swing,
    robot.stepping.SwingPlan), lands it and stands on, without a fall."""
    pose, trans = sk.rest_pose_upright(1)
    for shoulder, angle in ((SMPL_L_SHOULDER, -1.3), (SMPL_R_SHOULDER, 1.3)):
        pose[0, shoulder] = [0, 0, angle]

    def reference(t_s: float) -> np.ndarray:
        up = float(np.clip((t_s - 1.2) / 0.4, 0, 1)) * float(np.clip((2.3 - t_s) / 0.4, 0, 1))
        kicked = pose.copy()
        kicked[0, 2] = [-0.8 * up * up * (3 - 2 * up), 0.0, 0.0]  # the right hip flexed (SMPL x: pitch)
        return sk.joints_from_pose(kicked, trans)[0]

    tracker = trackers(sim)
    tracker.reset(reference)
    kicking, right_sole_z = False, []
    while tracker.clock_s < 7.0:
        assert tracker.tick(reference).fell is None
        kicking |= tracker.kicking
        right_sole_z.append(float(tracker.controller.robot.get_T_world_frame("right_foot")[2, 3]))
    assert kicking and tracker.kicks == 1 and tracker.walks == 0 and tracker.falls == 0
    assert max(right_sole_z) > 0.05, f"the right sole rose {max(right_sole_z):.3f} m"
    assert right_sole_z[-1] < 0.02 and not tracker.stepping  # landed, planted again


def test_in_one_world_the_robot_walks_to_where_the_reference_will_stand(sim, trackers):
    """reference_to_sim set (the live session, its engine planning from the robot's path): no
    anchor; the walk goes toward the reference's stance 2 s ahead, at most walk_max_m (6 footsteps
    of 0.2 m), and a reference standing where the robot stands asks for no walk."""
    stand = _standing()
    ahead = stand + np.array([2.0, 0.0, 0.0])
    tracker = trackers(sim)
    tracker.reset(lambda t_s: stand)
    tracker.reference_to_sim = lambda pose: pose  # the same world
    start_x = tracker._robot_stance()[0]
    assert tracker._walk_goal(lambda t_s: stand, 0.0) is None
    left, right = tracker._walk_goal(lambda t_s: ahead, 0.0)
    walk_m = min(tracker.config.walk_max_m, 6 * tracker.config.step_config.max_step_forward_m)
    assert 0.5 * (left[0, 3] + right[0, 3]) - start_x == pytest.approx(walk_m, abs=0.01)
    assert tracker._walk_anchor is None
    assert tracker._lag_m(lambda t_s: ahead, 0.0) == pytest.approx(2.0 - start_x + stand[[7, 8], 0].mean(), abs=0.05)


def test_a_kick_the_reference_makes_while_the_robot_walks_to_it_is_swung_after_the_walk(sim, trackers):
    """The reference steps 0.4 m forward (1-2 s), then kicks with its right foot (3.2-4.3 s): the
    robot, slower, is still walking when the kick happens; it swings the kick once it gets there."""
    pose, trans = sk.rest_pose_upright(1)
    for shoulder, angle in ((SMPL_L_SHOULDER, -1.3), (SMPL_R_SHOULDER, 1.3)):
        pose[0, shoulder] = [0, 0, angle]

    def reference(t_s: float) -> np.ndarray:
        moved = trans + np.array([[0.4 * float(np.clip(t_s - 1.0, 0, 1)), 0.0, 0.0]])
        up = float(np.clip((t_s - 3.2) / 0.4, 0, 1)) * float(np.clip((4.3 - t_s) / 0.4, 0, 1))
        kicked = pose.copy()
        kicked[0, 2] = [-0.8 * up * up * (3 - 2 * up), 0.0, 0.0]
        return sk.joints_from_pose(kicked, moved)[0]

    tracker = trackers(sim)
    tracker.reset(reference)
    walked_at_kick = None
    while tracker.clock_s < 14.0:
        assert tracker.tick(reference).fell is None
        if tracker.kicking and walked_at_kick is None:
            walked_at_kick = tracker.walks
    assert tracker.kicks == 1 and walked_at_kick is not None and walked_at_kick >= 1, (tracker.kicks, walked_at_kick)
    assert sim.observe().base_pos_m[0] > 0.2 and tracker.falls == 0


def test_a_walk_stops_short_of_an_object_in_the_way():
    """A box 1 m ahead, the reference 3 m ahead: the walk ends with the feet's middle 0.3 m
    (object_clearance_m) clear of the circle round the box's footprint, and says what blocked it;
    a box 0.75 m ahead leaves nothing to step."""
    from engine.data.clip import SceneObject
    from engine.scene import Scene

    stand = _standing()
    far = stand + np.array([3.0, 0.0, 0.0])
    for box_x, expect_walk in ((1.0, True), (0.75, False)):
        box = SceneObject("box", (box_x, 0.0, 0.175), size=(0.4, 0.35, 0.35))
        sim = SimulatedG1(Scene(objects=(box,)), realtime=False)
        tracker = LiveTracker(sim, config=LiveConfig(stepping=False))  # the goal only: no planner needed
        try:
            tracker.reset(lambda t_s: stand)
            goal = tracker._walk_goal(lambda t_s: stand if t_s < 0.5 else far, 0.0)
            radius = 0.5 * np.hypot(0.4, 0.35)
            if expect_walk:
                mid_x = 0.5 * (goal[0][0, 3] + goal[1][0, 3])
                assert box_x - radius - 0.3 - 0.03 <= mid_x <= box_x - radius - 0.3 + 1e-6, mid_x
            else:
                assert goal is None
            assert tracker.blocked_by == "obj0_box"
        finally:
            sim.close()


def test_a_walk_stops_inside_the_walls():
    """In a 3 m x 3 m room, the reference 3 m ahead: the walk ends with the feet's middle
    wall_clearance_m inside the wall at +x (walked straight at it, the swinging toe stubbed on
    the wall and the robot fell), and says so; a walk away from it is not held back."""
    from engine.scene import Room, Scene

    stand = _standing()
    sim = SimulatedG1(Scene(room=Room(size_m=(3.0, 3.0))), realtime=False)
    tracker = LiveTracker(sim, config=LiveConfig(stepping=False, walk_max_m=3.0, walk_max_steps=50))
    try:
        tracker.reset(lambda t_s: stand)
        for dx, expect_x, blocked in ((3.0, 1.5 - 0.4, "wall_px"), (-1.0, -1.0, "")):
            tracker._walk_anchor = None
            goal = tracker._walk_goal(lambda t_s: stand if t_s < 0.5 else stand + np.array([dx, 0.0, 0.0]), 0.0)
            mid_x = 0.5 * (goal[0][0, 3] + goal[1][0, 3])
            assert mid_x == pytest.approx(expect_x, abs=0.05), (dx, mid_x)
            assert tracker.blocked_by == blocked
    finally:
        sim.close()


def test_the_arms_follow_the_reference_part_way_while_stepping(sim, trackers):
    """A reference that walks forward with its right arm straight up: while the robot steps, the
    right arm goes arm_share_while_stepping of the way from the stand pose to the reference's
    (the wrist well above where it hangs), the left stays down."""
    up = _pose(True)

    def reference(t_s: float) -> np.ndarray:
        return up + np.array([0.5 * min(max(0.0, t_s - 1.0), 6.0), 0.0, 0.0])

    tracker = trackers(sim)
    tracker.reset(lambda t_s: _standing())
    hanging_z = _wrist_z(tracker)
    tracker.reset(reference)
    stepped_s, wrist_z = 0.0, []
    while tracker.clock_s < 6.0:
        assert tracker.tick(reference).fell is None
        if tracker.stepping:
            stepped_s += tracker.dt_s
            if stepped_s > 1.5:  # past the walk's blend
                wrist_z.append(_wrist_z(tracker))
    assert wrist_z and min(wrist_z) > hanging_z + 0.15, (hanging_z, min(wrist_z) if wrist_z else None)
