"""Interactions kept through retargeting: a synthetic kick's contact is found from its
joints, and the retargeted G1's foot reaches the ball (the real placo retargeter and
the real MuJoCo G1 measure it)."""

from __future__ import annotations

import numpy as np
import pytest

from engine import skeleton as sk
from engine.data.clip import SceneObject
from engine.synth.world import synthesize_clip
from robot import g1
from robot.interactions import contact_interactions, surface_distance_m
from robot.retarget import Retargeter


def test_surface_distance_of_a_ball_and_a_turned_box():
    ball = SceneObject("ball", (1.0, 0.0, 0.11), size=(0.22, 0.22, 0.22))
    assert surface_distance_m(np.array([1.0, 0.0, 0.5]), ball) == pytest.approx(0.5 - 0.11 - 0.11)
    assert surface_distance_m(np.array([1.0, 0.05, 0.11]), ball) == 0.0  # inside
    c, s = np.cos(np.pi / 8), np.sin(np.pi / 8)  # 45 degrees about z
    box = SceneObject("box", (0.0, 0.0, 0.5), quat_wxyz=(c, 0.0, 0.0, s), size=(1.0, 0.2, 1.0))
    along_long_side = np.array([np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0])
    assert surface_distance_m(np.array([0, 0, 0.5]) + 0.6 * along_long_side, box) == pytest.approx(0.1)
    across = np.array([-np.sin(np.pi / 4), np.cos(np.pi / 4), 0.0])
    assert surface_distance_m(np.array([0, 0, 0.5]) + 0.3 * across, box) == pytest.approx(0.2)


@pytest.fixture(scope="module")
def kick():
    synth = synthesize_clip(0, 3, skills=("kick_ball",), streams="text")
    clip = synth.clip
    joints = sk.joints_from_pose(clip.pose_aa.astype(np.float64), clip.trans.astype(np.float64))
    return synth, joints


def test_a_kick_is_found_where_the_synthetic_world_planned_it(kick):
    synth, joints = kick
    planned = [(round(i.time_s * synth.clip.fps), i.joint) for i in synth.interactions]
    found = contact_interactions(joints, synth.clip.scene, synth.clip.fps)
    assert len(planned) == 1 and planned[0][1].endswith("_foot")
    feet = [f for f in found if f[1] == planned[0][1]]  # SMPL "right_foot" (toe) -> the robot's right foot
    assert len(feet) == 1, found
    assert abs(feet[0][0] - planned[0][0]) <= 3
    assert not any(f[1].endswith("_foot") and f[1] != planned[0][1] for f in found)  # the standing foot is not


def _closest_foot_to_ball_m(motion, ball, side: int, frames=None) -> float:
    mujoco = g1.import_mujoco()
    model = g1.build_g1_model()
    data = mujoco.MjData(model)
    idx = g1.joint_qpos_indices(model)
    best = np.inf
    for t in range(motion.n_frames) if frames is None else frames:
        data.qpos[:] = model.key_qpos[0]
        data.qpos[0:3], data.qpos[3:7] = motion.root_pos[t], motion.root_quat_wxyz[t]
        data.qpos[idx] = motion.joint_pos[t]
        mujoco.mj_kinematics(model, data)
        best = min(best, float(surface_distance_m(g1.foot_box_corners(model, data)[side], ball).min()))
    return best


def test_the_retargeted_kick_reaches_the_ball(kick):
    synth, joints = kick
    clip = synth.clip
    ball = next(o for o in clip.scene if o.kind == "ball")
    found = contact_interactions(joints, clip.scene, clip.fps)
    frame, effector, _ = next(f for f in found if f[1].endswith("_foot"))
    side = 0 if effector.startswith("left") else 1
    around = range(max(0, frame - 3), frame + 4)  # the robot kicks when the person does, not later or earlier
    kept = _closest_foot_to_ball_m(Retargeter(fps=clip.fps).retarget_clip(joints, clip.fps, interactions=found),
                                   ball, side, around)
    plain = _closest_foot_to_ball_m(Retargeter(fps=clip.fps).retarget_clip(joints, clip.fps), ball, side, around)
    print(f"\nrobot foot to ball at the kick: {kept * 100:.1f} cm with the interaction kept, {plain * 100:.1f} cm "
          "without")
    assert kept < 0.01
