"""The motion library: every skill alone obeys the contact rules, and the skills that act
on objects reach them (engine.synth.skills, solved by engine.synth.compose)."""

import numpy as np
import pytest

from engine import skeleton as sk
from engine.limits import joint_limit_violations
from engine.metrics import air_ratio, ground_penetration, planted_foot_displacement_mm
from engine.scene import seat_height_m, table_top_height_m
from engine.synth.compose import MotionComposer
from engine.synth.skills import SKILLS, BodyState, Skill
from engine.synth.skills.interactions import KickBall, PickBox, ReachTable

J = sk.JOINT_INDEX
FPS = 30.0
FAST_JOINTS = {  # joints allowed up to 10 m/s in these skills (the rest: 6 m/s)
    "kick_ball": ("left_ankle", "right_ankle", "left_foot", "right_foot", "left_knee", "right_knee"),
    "punch": ("left_wrist", "right_wrist", "left_hand", "right_hand", "left_elbow", "right_elbow"),
}
NAMES = ("stand", "walk_forward", "walk_backward", "turn_left", "turn_right", "side_step", "look_around", "wave",
         "raise_both_hands", "clap", "dance_a", "dance_b", "kick_ball", "reach_table", "pick_box", "squat",
         "bend_down", "jump", "punch", "point_at", "bow", "sit_chair")


def joints_of(motion):
    return sk.joints_from_pose(motion.pose_aa.astype(np.float64), motion.trans.astype(np.float64))


def compose(names, seed, total_s=(240 - 1) / FPS, start=None):
    """Compose `names` in equal shares of an 8 s clip, as the synthetic world does."""
    rng = np.random.default_rng(seed)
    start = start or BodyState.standing(tuple(rng.uniform(-1, 1, 2)), float(rng.uniform(-np.pi, np.pi)))
    composer = MotionComposer(FPS, start)
    targets = []
    for name in names:
        skill = SKILLS[name]
        params = skill.sample_params(rng, total_s / len(names))
        state = composer.state
        target = skill.place_target(rng, state, params)
        if target is not None:
            targets.append((name, state, params, target))
        composer.append(skill, params, target, len(targets) - 1 if target is not None else None)
    return composer.finish(240), targets


def assert_rules(motion, names):
    """The contact, floor, air, limit and smoothness rules of issue 3."""
    joints = joints_of(motion)
    assert motion.pose_aa.shape == (240, 24, 3) and motion.trans.shape == (240, 3) and motion.contacts.shape == (240, 4)
    assert np.isfinite(motion.pose_aa).all() and np.isfinite(motion.trans).all()
    for contacts in (motion.contacts, None):  # planned contacts and detected ones
        sliding = planted_foot_displacement_mm(joints, contacts)
        assert np.isnan(sliding) or sliding < 2.0, (names, contacts is None, sliding)
    assert ground_penetration(joints).max_depth_m <= 0.01, names
    if "jump" not in names:
        assert air_ratio(joints) < 0.02, names
    assert not joint_limit_violations(motion.pose_aa).any(), names
    step = np.linalg.norm(np.diff(joints, axis=0), axis=-1)  # (T-1, 24) m per frame
    limit = np.full(24, 6.0 / FPS)
    for name in names:
        for joint in FAST_JOINTS.get(name, ()):
            limit[J[joint]] = 10.0 / FPS
    worst = (step / limit).max(0)
    assert worst.max() < 1.0, (names, sk.JOINT_NAMES[int(worst.argmax())], step.max())


def test_the_library_has_exactly_the_22_skills_of_the_narrations():
    import json

    from assets import asset_path

    assert set(SKILLS) == set(NAMES)
    narrated = json.loads(asset_path("synth", "narrations.json").read_text())["skills"]
    assert set(narrated) == set(SKILLS)
    for name, skill in SKILLS.items():
        assert isinstance(skill, Skill) and skill.name == name
        assert skill.needs in (None, "ball", "table", "box", "chair")


@pytest.mark.parametrize("name", NAMES)
def test_every_skill_alone_keeps_the_rules(name):
    for seed in range(3):
        motion, _ = compose([name], seed)
        assert_rules(motion, [name])
        assert motion.segments[0][0] == name and motion.segments[0][1] == 0.0
        assert abs(motion.segments[-1][2] - (240 - 1) / FPS) < 1e-6


@pytest.mark.parametrize("name", NAMES)
def test_every_skill_fits_a_short_budget_and_ends_standing(name):
    rng = np.random.default_rng(7)
    skill = SKILLS[name]
    params = skill.sample_params(rng, 1.6)
    assert 0 < params["duration_s"] <= 1.6 + 1e-9
    state = BodyState.standing((0.5, 0.5), 1.0)
    composer = MotionComposer(FPS, state)
    composer.append(skill, params, skill.place_target(rng, state, params), 0)
    motion = composer.finish(240)
    assert_rules(motion, [name])
    end = composer.state
    standing = BodyState.standing(tuple(end.position_xy), end.heading_rad)
    end_joints = sk.joints_from_pose(end.pose_aa[None], end.trans[None])[0]
    standing_joints = sk.joints_from_pose(standing.pose_aa[None], standing.trans[None])[0]
    assert np.abs(end_joints - standing_joints).max() < 0.02  # ends in the neutral stance


def test_sampled_parameters_say_the_side_and_vary():
    rng = np.random.default_rng(0)
    for name in ("wave", "side_step", "kick_ball", "reach_table", "punch", "point_at"):
        sides = {SKILLS[name].sample_params(rng, 4.0)["side"] for _ in range(40)}
        allowed = {"left", "right", "both"} if name in ("wave", "punch") else {"left", "right"}
        assert sides == allowed, (name, sides)
    speeds = {round(SKILLS["walk_forward"].sample_params(rng, 4.0)["step_time_s"], 3) for _ in range(10)}
    assert len(speeds) == 10


def test_a_skill_is_deterministic_given_the_rng():
    a, _ = compose(["dance_b", "kick_ball"], 4)
    b, _ = compose(["dance_b", "kick_ball"], 4)
    np.testing.assert_array_equal(a.pose_aa, b.pose_aa)
    np.testing.assert_array_equal(a.trans, b.trans)
    assert a.interactions == b.interactions


def _interaction(motion, joint_suffix=""):
    return [i for i in motion.interactions if i.joint.endswith(joint_suffix)]


def test_the_kick_meets_the_ball_where_it_lies():
    walked_up = 0
    for seed in range(8):
        motion, targets = compose(["kick_ball"], seed)
        (_, state, params, ball), = targets
        forward = np.array([np.cos(state.heading_rad), np.sin(state.heading_rad)])
        left = np.array([-forward[1], forward[0]])
        rel = np.asarray(ball.pos[:2]) - state.position_xy
        low, high = KickBall.DISTANCE_M
        assert low <= rel @ forward <= high and abs(ball.pos[2] - ball.size[0] / 2) < 1e-9
        assert (rel @ left > 0) == (params["side"] == "left")
        (kick,) = _interaction(motion, "_foot")
        assert kick.joint == f"{params['side']}_foot" and kick.object_index == 0
        joints = joints_of(motion)
        frame = int(round(kick.time_s * FPS))
        toe = joints[frame, J[kick.joint]]
        assert np.linalg.norm(toe - np.asarray(ball.pos)) < 0.10
        assert (params["prestep_s"] > 0) == (rel @ forward > KickBall.PRESTEP_BEYOND_M)
        if params["prestep_s"] > 0:  # a far ball is walked up to: the kicking foot steps first, half way
            ankle = joints[:, J[f"{params['side']}_ankle"], :2]
            planted = int(round((0.15 + params["prestep_s"]) * FPS))
            assert (ankle[planted] - ankle[0]) @ forward > 0.15
            walked_up += 1
    assert 0 < walked_up < 8  # the seeds see near and far balls


def test_a_far_ball_kick_fits_a_short_budget():
    """A kick walked up to (a far ball) squeezed into a short share of a clip still plans:
    its phases leave room for the body's start, the walk-up's pause and the frame rounding
    (`data synth --seed 5 --skills kick_ball` stopped at its clip 317 on a 1.9 s share)."""
    walked_up = 0
    for duration_s in np.linspace(1.5, 3.0, 31):  # 1.75 and 1.95 s failed; the world gives a skill >= 1.6 s
        for seed in range(16):
            rng = np.random.default_rng(seed)
            params = KickBall().sample_params(rng, float(duration_s))
            state = BodyState.standing((0.0, 0.0), 0.0)
            MotionComposer(FPS, state).append(KickBall(), params, KickBall().place_target(rng, state, params), 0)
            walked_up += params["prestep_s"] > 0
    assert walked_up > 100  # 248 of these 496

def test_the_hand_touches_the_reach_point_on_the_table():
    for seed in range(8):
        motion, targets = compose(["reach_table"], seed)
        (_, state, params, table), = targets
        assert table.kind == "table" and 0.72 <= table.size[2] <= 0.8
        point = ReachTable.reach_point(state, params, table)
        assert abs(point[2] - table_top_height_m(table) - 0.02) < 1e-9
        forward = np.array([np.cos(state.heading_rad), np.sin(state.heading_rad)])
        near_edge = (np.asarray(table.pos[:2]) - state.position_xy) @ forward - table.size[1] / 2
        assert 0.25 - 1e-9 <= near_edge <= 0.35 + 1e-9
        (touch,) = motion.interactions
        frame = int(round(touch.time_s * FPS))
        hand = joints_of(motion)[frame, J[f"{params['side']}_hand"]]
        assert touch.joint == f"{params['side']}_hand"
        assert np.linalg.norm(hand - point) < 0.05, (seed, np.linalg.norm(hand - point))


def test_both_hands_grip_the_box_sides():
    for seed in range(8):
        motion, targets = compose(["pick_box"], seed)
        (_, state, params, box), = targets
        assert box.kind == "box" and 0.3 <= min(box.size) and max(box.size) <= 0.45
        grips = PickBox.grasp_points(state, box)
        frames = {int(round(i.time_s * FPS)) for i in motion.interactions}
        assert len(frames) == 1 and {i.joint for i in motion.interactions} == {"left_hand", "right_hand"}
        hands = joints_of(motion)[frames.pop(), [J["left_hand"], J["right_hand"]]]
        assert np.linalg.norm(hands - grips, axis=-1).max() < 0.08, seed


def test_the_forearm_points_at_the_object():
    for seed in range(8):
        motion, targets = compose(["point_at"], seed)
        (_, state, params, obj), = targets
        assert obj.kind in ("ball", "box") and 1.5 <= np.linalg.norm(np.asarray(obj.pos[:2]) - state.position_xy) <= 3.0
        (point,) = motion.interactions
        frame = int(round(point.time_s * FPS))
        joints = joints_of(motion)[frame]
        side = params["side"]
        forearm = joints[J[f"{side}_wrist"]] - joints[J[f"{side}_elbow"]]
        to_obj = np.asarray(obj.pos) - joints[J[f"{side}_elbow"]]
        cos = forearm @ to_obj / np.linalg.norm(forearm) / np.linalg.norm(to_obj)
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))) < 15.0, seed


def test_the_sitter_comes_down_onto_the_chair_behind():
    for seed in range(6):
        motion, targets = compose(["sit_chair"], seed)
        (_, state, params, chair), = targets
        heading = state.heading_rad
        assert chair.kind == "chair"
        yaw = 2 * np.arctan2(chair.quat_wxyz[3], chair.quat_wxyz[0])
        assert abs(np.angle(np.exp(1j * (yaw - heading)))) < 1e-6  # facing the same way
        forward = np.array([np.cos(heading), np.sin(heading)])
        assert (np.asarray(chair.pos[:2]) - state.position_xy) @ forward < -0.3  # behind
        (sit,) = motion.interactions
        frame = int(round(sit.time_s * FPS))
        pelvis = joints_of(motion)[frame, 0]
        assert abs(pelvis[2] - (seat_height_m(chair) + 0.1)) < 0.03
        assert np.linalg.norm(pelvis[:2] - np.asarray(chair.pos[:2])) < 0.12  # above the seat
        assert joints_of(motion)[:, 0, 2].max() > seat_height_m(chair) + 0.4  # and stands up again
