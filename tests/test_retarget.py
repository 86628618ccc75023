"""robot.retarget: SMPL joints -> G1 with the real placo solver and the real G1 URDF."""

from __future__ import annotations

import time

import numpy as np
import pytest

from engine import skeleton as sk
from robot import g1
from robot.retarget import FRAMES, RetargetConfig, Retargeter, RetargetInputError, scaled_targets
from robot.retarget_quality import arm_clearance_m, lowest_sole_z_m, set_robot_state

FPS = 30.0


def _on_floor(joints: np.ndarray) -> np.ndarray:
    """Lower each frame so the lower SMPL ankle is at its standing height (soles on the floor)."""
    drop = (joints[:, [7, 8], 2] - sk.STANDING_HEIGHT_M["left_ankle"]).min(axis=1)  # (T,)
    return joints - np.stack([0 * drop, 0 * drop, drop], axis=1)[:, None]


def reachable_motion(n_frames: int = 60) -> np.ndarray:
    """(T, 24, 3): from the upright rest pose, a slow arm raise and a ~9 cm squat."""
    pose, trans = sk.rest_pose_upright(n_frames)
    s = np.linspace(0.0, 1.0, n_frames)
    bump = np.sin(np.pi * s)
    pose[:, 16, 2] = -1.2 + 0.8 * s  # left shoulder: arm from hanging to raised sideways (SMPL body z)
    pose[:, 17, 2] = 1.2 - 0.8 * s
    pose[:, [18, 19], 1] = np.stack([-0.4 * s, 0.4 * s], axis=1)  # elbows bend a little
    pose[:, [1, 2], 0] = -0.5 * bump[:, None]  # hips flex
    pose[:, [4, 5], 0] = 1.0 * bump[:, None]  # knees bend
    pose[:, [7, 8], 0] = -0.5 * bump[:, None]  # ankles keep the soles flat
    return _on_floor(sk.joints_from_pose(pose, trans))


def step_motion(n_frames: int = 90) -> np.ndarray:
    """(T, 24, 3): shift the weight onto the left foot, lift the right foot ~15 cm and put
    it back, shift back. The left foot never leaves the floor."""
    pose, trans = sk.rest_pose_upright(n_frames)
    t = np.arange(n_frames)
    third = n_frames // 3
    shift = np.clip(np.minimum(t, n_frames - 1 - t) / third, 0.0, 1.0)  # 0 -> 1 (held) -> 0
    trans[:, 1] += 0.08 * (0.5 - 0.5 * np.cos(np.pi * shift))  # world +y: toward the left foot
    lift = np.where((t >= third) & (t < 2 * third), np.sin(np.pi * (t - third) / third), 0.0)
    pose[:, 2, 0] = -0.6 * lift  # right hip flexes
    pose[:, 5, 0] = 1.0 * lift  # right knee bends
    pose[:, 8, 0] = -0.4 * lift
    return sk.joints_from_pose(pose, trans)


@pytest.fixture(scope="module")
def retargeter() -> Retargeter:
    return Retargeter(RetargetConfig())


@pytest.fixture(scope="module")
def reach(retargeter):
    joints = reachable_motion()
    start = time.perf_counter()
    motion = retargeter.retarget_clip(joints, FPS)
    elapsed = time.perf_counter() - start
    print(f"\nretarget_clip: {len(joints)} frames in {elapsed:.3f} s = {len(joints) / elapsed:.0f} frames/s "
          f"(1 core, {retargeter.config.iterations_per_frame} QP iterations a frame)")
    return joints, motion


@pytest.fixture(scope="module")
def step(retargeter):
    joints = step_motion()
    return joints, retargeter.retarget_clip(joints, FPS)


def test_scales_come_from_the_two_skeletons(retargeter):
    s = retargeter.config.scales
    print(f"\nscales: {s}; ankle frame {retargeter.geometry.sole_height_m * 100:.2f} cm above the sole")
    assert 0.7 < s.root < 0.95 and 0.7 < s.leg < 0.95 and 0.6 < s.arm < 0.85
    # The G1 standing at the scaled rest pose: the scaled pelvis is at the G1's zero-pose height.
    pose, trans = sk.rest_pose_upright(1)
    targets = scaled_targets(sk.joints_from_pose(pose, trans)[0], s, retargeter.geometry)
    assert targets.positions["pelvis"][2] == pytest.approx(0.7569 + retargeter.geometry.sole_height_m, abs=2e-3)


def test_keypoints_follow_the_scaled_targets(retargeter, reach):
    joints, motion = reach
    errors: dict[str, float] = {}
    for t in range(len(joints)):
        set_robot_state(retargeter, motion, t)
        targets = scaled_targets(joints[t], retargeter.config.scales, retargeter.geometry, joints[0, 0, :2])
        for name, target in targets.positions.items():
            error = np.linalg.norm(retargeter.robot.get_T_world_frame(FRAMES[name])[:3, 3] - target)
            errors[name] = max(errors.get(name, 0.0), float(error))
    print("\nmax keypoint error (cm): " + ", ".join(f"{k} {v * 100:.2f}" for k, v in errors.items()))
    assert max(errors.values()) < 0.05, errors
    # The motion happened: the arms rose and the pelvis dropped.
    assert motion.root_pos[:, 2].max() - motion.root_pos[:, 2].min() > 0.05


def test_joint_limits_are_never_exceeded(reach, step):
    lower = np.array([j.lower_rad for j in g1.g1_joints()])
    upper = np.array([j.upper_rad for j in g1.g1_joints()])
    for _, motion in (reach, step):
        assert np.all(motion.joint_pos >= lower - 1e-6) and np.all(motion.joint_pos <= upper + 1e-6)


def test_planted_foot_stays_put_and_soles_sit_on_the_floor(retargeter, step):
    joints, motion = step
    assert motion.contacts[:, 0].all(), "the left foot is planted throughout"
    assert not motion.contacts[:, 1].all(), "the right foot lifts"
    left = []
    for t in range(len(joints)):
        set_robot_state(retargeter, motion, t)
        left.append(retargeter.robot.get_T_world_frame(FRAMES["left_foot"])[:3, 3].copy())
    drift = np.linalg.norm(np.array(left) - left[0], axis=1).max()
    sole_errors = []
    for t in range(len(joints)):
        set_robot_state(retargeter, motion, t)
        for i, side in enumerate(("left", "right")):
            if motion.contacts[t, i]:
                sole_errors.append(abs(lowest_sole_z_m(retargeter, side)))
            else:
                assert lowest_sole_z_m(retargeter, side) > -0.01, f"frame {t}: the {side} swing foot sinks"
    print(f"\nplanted left foot drift {drift * 1000:.2f} mm; stance sole |z| max {max(sole_errors) * 1000:.2f} mm")
    assert drift < 0.005
    assert max(sole_errors) < 0.01


def test_interaction_target_is_reached_at_its_frame(retargeter):
    joints = reachable_motion()
    frame = 40
    scaled = scaled_targets(joints[frame], retargeter.config.scales, retargeter.geometry,
                            joints[0, 0, :2]).positions["right_hand"]
    ball = scaled + np.array([0.15, 0.05, -0.10])  # an object 19 cm from where the scaled hand would be
    motion = retargeter.retarget_clip(joints, FPS, interactions=[(frame, "right_hand", ball)])
    set_robot_state(retargeter, motion, frame)
    error = np.linalg.norm(retargeter.robot.get_T_world_frame(FRAMES["right_hand"])[:3, 3] - ball)
    print(f"\ninteraction: right hand {error * 100:.2f} cm from the object at frame {frame}")
    assert error < 0.03


@pytest.mark.parametrize("corrupt, words", [
    (lambda j: j.__setitem__((7, 20, 0), np.nan), ["frame 7", "left_wrist", "NaN"]),
    (lambda j: j.__setitem__((5,), j[5] + 20.0), ["frame 5", "beyond 10.0 m"]),
    (lambda j: j.__setitem__((3, 20), j[3, 20] + 1.0), ["frame 3", "left_elbow -> left_wrist", "rest length"]),
])
def test_bad_frames_are_refused_naming_the_frame(retargeter, corrupt, words):
    joints = reachable_motion(10)
    corrupt(joints)
    with pytest.raises(RetargetInputError) as info:
        retargeter.retarget_clip(joints, FPS)
    for word in words:
        assert word in str(info.value)
    assert info.value.frame == int(words[0].split()[1])


def test_online_step_is_the_offline_path(retargeter, reach):
    joints, motion = reach
    retargeter.reset(joints[0], (True, True))
    latencies = []
    for t in range(1, len(joints)):
        start = time.perf_counter()
        frame = retargeter.step(joints[t], (True, True), frame_index=t)
        latencies.append(time.perf_counter() - start)
    print(f"\nonline step latency: median {np.median(latencies) * 1e3:.2f} ms, max {max(latencies) * 1e3:.2f} ms")
    np.testing.assert_allclose(frame.joint_pos, motion.joint_pos[-1], atol=1e-9)
    with pytest.raises(RetargetInputError, match="frame 12"):
        retargeter.step(np.full((24, 3), np.nan), (True, True), frame_index=12)


def test_the_robot_starts_where_the_person_does(retargeter):
    joints = reachable_motion(10) + np.array([3.0, -2.0, 0.0])  # 3.6 m from the world origin
    motion = retargeter.retarget_clip(joints, FPS)
    assert np.linalg.norm(motion.root_pos[0, :2] - joints[0, 0, :2]) < 0.01
    assert np.allclose(retargeter.anchor_xy, joints[0, 0, :2])


@pytest.mark.parametrize("offset_m", [(0.10, 0.0, 0.0), (0.02, 0.0, 0.05)])
def test_a_hand_pulled_into_the_chest_stays_out_of_it(offset_m):
    """An interaction target inside the torso capsule: the self-collision task keeps the
    arm out (within 1.5 cm); with its weight at 0 the hand goes 5+ cm in."""
    import dataclasses

    pose, trans = sk.rest_pose_upright(40)
    joints = _on_floor(sk.joints_from_pose(pose, trans))
    clearances = []
    for weight in (RetargetConfig().self_collision_weight, 0.0):
        rt = Retargeter(dataclasses.replace(RetargetConfig(), self_collision_weight=weight))
        rt.reset(joints[0])
        target = rt.robot.get_T_world_frame("torso_link")[:3, 3] + np.array(offset_m)
        motion = rt.retarget_clip(joints, FPS, interactions=[(30, "right_hand", target)])
        gaps = []
        for t in range(motion.n_frames):
            set_robot_state(rt, motion, t)
            gaps.append(arm_clearance_m(rt))
        clearances.append(min(gaps))
    print(f"\nsmallest arm-torso gap: {clearances[0] * 100:.1f} cm with the task, {clearances[1] * 100:.1f} cm without")
    assert clearances[0] > -0.015
    assert clearances[1] < -0.05
