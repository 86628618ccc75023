"""robot.sim: the Robot interface and the simulated G1 (state, torques, PD, pacing, camera)."""

import time

import numpy as np
import pytest

from engine.data.clip import SceneObject
from engine.scene import Scene, import_mujoco
from engine.synth.render import project_points
from robot import g1
from robot.sim import PDGains, Robot, RobotState, SimulatedG1, TorqueCommandError, cull_meshes_outside_view

mujoco = import_mujoco()

BALL_CENTRE_M = np.array([3.0, 0.0, 1.2])  # ahead of the head camera, about at its height
SCENE = Scene(objects=(SceneObject("ball", tuple(BALL_CENTRE_M), size=(0.3, 0.3, 0.3), rgba=(0.9, 0.05, 0.05, 1.0)),))


@pytest.fixture(scope="module")
def robot():
    with SimulatedG1(SCENE, realtime=False) as sim:
        yield sim


@pytest.fixture
def fresh(robot):
    robot.reset()
    robot.realtime = False
    return robot


def test_simulated_g1_is_a_robot(fresh):
    assert isinstance(fresh, Robot)
    state = fresh.observe()
    assert isinstance(state, RobotState) and state.time_s == 0.0
    assert state.joint_pos_rad.shape == state.joint_vel_rad_s.shape == (29,)
    np.testing.assert_allclose(state.joint_pos_rad, fresh.stand_joint_pos_rad)
    np.testing.assert_allclose(state.base_quat_wxyz, [1, 0, 0, 0])
    assert 0.7 < state.base_pos_m[2] < 0.85 and state.foot_contact == (True, True)
    assert fresh.timestep_s == 0.002


def test_base_velocities_are_in_the_world_frame(fresh):
    d = fresh.data
    yaw = 0.7
    d.qpos[fresh._base_qpos + 3:fresh._base_qpos + 7] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
    d.qvel[fresh._base_dof:fresh._base_dof + 6] = [0.3, -0.2, 0.1, 0.5, 1.0, -0.4]
    mujoco.mj_forward(fresh.model, d)
    expected = np.zeros(6)  # (angular, linear) at the body origin, world frame
    mujoco.mj_objectVelocity(fresh.model, d, mujoco.mjtObj.mjOBJ_XBODY, fresh._base_body, expected, 0)
    state = fresh.observe()
    np.testing.assert_allclose(state.base_ang_vel_rad_s, expected[:3], atol=1e-12)
    np.testing.assert_allclose(state.base_lin_vel_m_s, expected[3:], atol=1e-12)


def test_act_clips_to_the_effort_limits(fresh):
    fresh.act(np.full(29, 1e4))
    np.testing.assert_array_equal(fresh.data.ctrl, fresh.torque_limits_nm)
    knee = g1.JOINT_INDEX["left_knee_joint"]
    assert fresh.torque_limits_nm[knee] == 139 and fresh.torque_limits_nm[g1.JOINT_INDEX["left_wrist_yaw_joint"]] == 5
    fresh.act(-np.full(29, 1e4))
    np.testing.assert_array_equal(fresh.data.ctrl, -fresh.torque_limits_nm)


def test_act_refuses_non_finite_torques_naming_the_joint(fresh):
    fresh.act(np.ones(29))
    bad = np.ones(29)
    bad[g1.JOINT_INDEX["left_knee_joint"]] = np.nan
    with pytest.raises(TorqueCommandError, match=r"left_knee_joint \(index 3\) = nan"):
        fresh.act(bad)
    with pytest.raises(TorqueCommandError, match=r"shape \(28,\)"):
        fresh.act(np.ones(28))
    np.testing.assert_array_equal(fresh.data.ctrl, np.ones(29))  # the previous command stays


def test_pd_gains_grouped_by_body_part():
    gains = PDGains()
    kp, kd = dict(zip(g1.JOINT_NAMES, gains.kp())), dict(zip(g1.JOINT_NAMES, gains.kd()))
    assert kp["right_knee_joint"] == 150 and kd["right_knee_joint"] == 4
    assert kp["left_ankle_roll_joint"] == 40 and kp["waist_pitch_joint"] == 150 and kd["waist_yaw_joint"] == 3
    assert kp["left_elbow_joint"] == 50 and kp["right_wrist_yaw_joint"] == 20 and kd["right_wrist_yaw_joint"] == 1
    with pytest.raises(ValueError, match="PDGains.leg_kp must be 6"):
        PDGains(leg_kp=(1.0, 2.0))


def test_pd_torques(fresh):
    target = fresh.stand_joint_pos_rad + 0.1
    np.testing.assert_allclose(fresh.pd_torques(target), 0.1 * PDGains().kp())  # at rest: kp * error
    np.testing.assert_allclose(fresh.pd_torques(target, kp=2.0, kd=0.0), np.full(29, 0.2))


@pytest.mark.xfail(strict=True, reason=(
    "plain PD with Unitree's gains cannot hold the G1: the ankle pitch stiffness 2 x 40 N m/rad is below "
    "m g h ~ 200 N m/rad (33 kg, CoM 0.64 m above the ankles), so the stance is an unstable inverted "
    "pendulum; measured: the pelvis drops 5 cm after ~0.85 s from the stand keyframe (~1.4 s with the CoM "
    "placed over the ankles). Balance is the controller's job (issue 7, placo dynamics QP)."))
def test_pd_to_the_stand_pose_stays_upright_for_2_s(fresh):
    z0 = fresh.observe().base_pos_m[2]
    for _ in range(1000):
        fresh.act(fresh.pd_torques(fresh.stand_joint_pos_rad))
        fresh.step()
        assert abs(fresh.observe().base_pos_m[2] - z0) < 0.05, f"fell at t = {fresh.time_s:.3f} s"


def test_reset_restores_the_keyframe_exactly(fresh):
    key = fresh._key
    rng = np.random.default_rng(0)
    for _ in range(50):
        fresh.act(rng.uniform(-20, 20, 29))
        fresh.step()
    assert fresh.time_s > 0
    fresh.reset()
    np.testing.assert_array_equal(fresh.data.qpos, fresh.model.key_qpos[key])
    assert not fresh.data.qvel.any() and not fresh.data.ctrl.any() and fresh.time_s == 0.0


def test_realtime_pacing_keeps_to_the_wall_clock(fresh):
    fresh.realtime = True
    fresh.reset()
    start = time.perf_counter()
    fresh.step(25)
    fresh.step(25)  # 0.1 s simulated
    wall = time.perf_counter() - start
    assert wall >= 0.099 and 0.7 < fresh.real_time_factor <= 1.01


def test_head_camera_sees_the_red_ball_where_the_intrinsics_say(fresh):
    size = 128
    image = fresh.render_head_camera(size, size)
    assert image.shape == (size, size, 3) and image.dtype == np.uint8 and image.std() > 5
    r, g, b = (image[..., c].astype(int) for c in range(3))
    red = (r > 120) & (g < 70) & (b < 70)
    assert red.sum() > 20
    v, u = np.nonzero(red)
    uv, in_front = project_points(BALL_CENTRE_M, fresh.head_camera_pose(), g1.HEAD_CAMERA_FOVY_DEG, size, size)
    assert in_front[0]
    np.testing.assert_allclose([u.mean(), v.mean()], uv[0], atol=1.5)  # same pinhole model
    assert np.hypot(u.mean() - (size - 1) / 2, v.mean() - (size - 1) / 2) < 12  # ahead, near the centre


def test_d435_renders(fresh):
    image = fresh.render_camera(g1.D435_CAMERA, 64, 48)
    assert image.shape == (48, 64, 3) and image.std() > 1
    with pytest.raises(KeyError, match="no camera 'eye'"):
        fresh.render_camera("eye", 8, 8)


@pytest.mark.parametrize("camera, size", [(g1.HEAD_CAMERA, (128, 128)), (g1.D435_CAMERA, (64, 48))])
def test_culling_meshes_outside_the_view_leaves_the_pixels_as_they_were(fresh, camera, size):
    """The head camera's renders drop the G1 meshes it cannot see: the same image as MuJoCo's
    own renderer draws with every mesh, standing and with the hands raised into the view."""
    width, height = size
    plain = mujoco.Renderer(fresh.model, height=height, width=width)
    camera_id = mujoco.mj_name2id(fresh.model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    raised = {"shoulder_pitch": -1.4, "elbow": -0.3, "shoulder_roll": 0.0}  # forearms up before the face
    try:
        for pose in ({}, raised):
            for side in ("left", "right"):
                for joint, angle in pose.items():
                    address = fresh.model.jnt_qposadr[fresh.model.joint(f"{side}_{joint}_joint").id]
                    fresh.data.qpos[address] = angle
            mujoco.mj_forward(fresh.model, fresh.data)
            plain.update_scene(fresh.data, camera=camera_id)
            meshes = sum(g.type == mujoco.mjtGeom.mjGEOM_MESH for g in plain.scene.geoms[: plain.scene.ngeom])
            expected = plain.render()
            np.testing.assert_array_equal(fresh.render_camera(camera, width, height), expected)
            dropped = cull_meshes_outside_view(plain.scene, fresh.data.cam_xpos[camera_id],
                                               fresh.data.cam_xmat[camera_id].reshape(3, 3),
                                               float(fresh.model.cam_fovy[camera_id]), width / height)
            assert 0 < dropped < meshes  # something is culled, and not everything (the head's own mesh holds the camera)
    finally:
        plain.close()


def test_object_poses_name_every_scene_object_cheaply(fresh):
    poses = fresh.object_poses()
    assert list(poses) == list(fresh.object_names) == ["obj0_ball"]
    np.testing.assert_allclose(poses["obj0_ball"], [*BALL_CENTRE_M, 1, 0, 0, 0])
    fresh.step(50)  # the free ball falls: its pose comes from its joint, current after every step
    address = fresh._object_qpos[0]
    np.testing.assert_array_equal(fresh.object_poses()["obj0_ball"], fresh.data.qpos[address:address + 7])
    assert fresh.object_poses()["obj0_ball"][2] < BALL_CENTRE_M[2] - 0.05
    start = time.perf_counter()
    for _ in range(300):
        fresh.object_poses()
    assert (time.perf_counter() - start) / 300 < 1e-3  # the live loop reads them at 30 Hz
    with SimulatedG1(realtime=False) as empty:
        assert empty.object_poses() == {} and empty.object_names == ()
