"""robot.g1: the G1 MuJoCo model built from example-robot-data's URDF in an engine.scene world."""

import importlib.metadata

import numpy as np
import pytest

from engine.data.clip import SceneObject
from engine.scene import Scene, import_mujoco
from engine.synth.world import CameraMount
from robot import g1

mujoco = import_mujoco()

BALL_RADIUS_M = 0.11
SCENE = Scene(objects=(
    SceneObject("ball", (1.0, -2.0, BALL_RADIUS_M), size=(2 * BALL_RADIUS_M,) * 3, rgba=(0.9, 0.1, 0.1, 1.0)),
    SceneObject("table", (2.0, 1.5, 0.375), size=(0.8, 0.6, 0.75), rgba=(0.6, 0.4, 0.2, 1.0)),
    SceneObject("box", (-1.5, 1.5, 0.15), size=(0.3, 0.3, 0.3), rgba=(0.2, 0.3, 0.8, 1.0)),
))


@pytest.fixture(scope="module")
def model():
    return g1.build_g1_model(SCENE)


def _id(model, kind, name):
    return mujoco.mj_name2id(model, kind, name)


def test_urdf_joints_in_order_with_the_documented_limits():
    joints = g1.g1_joints()
    assert tuple(j.name for j in joints) == g1.JOINT_NAMES
    effort = {j.name: j.effort_nm for j in joints}
    assert effort["left_hip_pitch_joint"] == 88 and effort["right_knee_joint"] == 139
    assert effort["left_ankle_roll_joint"] == 35 and effort["waist_pitch_joint"] == 35
    assert effort["left_wrist_yaw_joint"] == 5 and effort["right_elbow_joint"] == 25
    assert all(20 <= j.velocity_rad_s <= 37 and j.lower_rad < j.upper_rad for j in joints)


def test_missing_assets_package_is_named(monkeypatch):
    def missing(name):
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "distribution", missing)
    with pytest.raises(g1.G1AssetsNotFoundError, match="pip install example-robot-data"):
        g1.g1_urdf_path()


def test_motors_are_the_29_joints_with_the_urdf_effort_limits(model):
    assert model.nu == 29
    joints = g1.g1_joints()
    for i, joint in enumerate(joints):
        assert model.actuator(i).name == joint.name
        assert model.actuator_trnid[i, 0] == _id(model, mujoco.mjtObj.mjOBJ_JOINT, joint.name)
        np.testing.assert_array_equal(model.actuator_ctrlrange[i], [-joint.effort_nm, joint.effort_nm])
        assert model.actuator_ctrllimited[i] and model.actuator_gear[i, 0] == 1
        dof = g1.joint_dof_index(model, joint.name)
        assert model.dof_armature[dof] == g1.ARMATURE_KG_M2 and model.dof_damping[dof] == g1.DAMPING_NM_S_PER_RAD
        np.testing.assert_allclose(model.jnt_range[_id(model, mujoco.mjtObj.mjOBJ_JOINT, joint.name)],
                                   [joint.lower_rad, joint.upper_rad])
    np.testing.assert_array_equal(g1.actuator_indices(model), np.arange(29))


def test_free_base_step_and_no_shadows(model):
    base = _id(model, mujoco.mjtObj.mjOBJ_JOINT, g1.BASE_JOINT)
    assert model.jnt_type[base] == mujoco.mjtJoint.mjJNT_FREE
    assert model.body(model.jnt_bodyid[base]).name == "pelvis"
    assert model.opt.timestep == 0.002
    assert model.vis.quality.shadowsize == 0 and not model.light_castshadow.any()


def test_index_helpers_match_mujoco(model):
    for name in ("left_hip_pitch_joint", "waist_yaw_joint", "right_wrist_yaw_joint"):
        joint = _id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        assert g1.joint_qpos_index(model, name) == model.jnt_qposadr[joint]
        assert g1.joint_dof_index(model, name) == model.jnt_dofadr[joint]
    assert len(set(g1.joint_qpos_indices(model))) == 29 and len(set(g1.joint_dof_indices(model))) == 29
    with pytest.raises(KeyError, match="no joint 'neck_joint'"):
        g1.joint_qpos_index(model, "neck_joint")


def test_robot_collides_only_through_foot_boxes_and_capsules(model):
    robot_bodies = {model.body(b).name for b in range(model.nbody)} - {"world"}
    robot_bodies -= {f"obj{i}_{o.kind}" for i, o in enumerate(SCENE.objects)}
    colliders = [g for g in range(model.ngeom) if model.body(model.geom_bodyid[g]).name in robot_bodies
                 and (model.geom_contype[g] or model.geom_conaffinity[g])]
    types = {int(model.geom_type[g]) for g in colliders}
    assert types == {mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CAPSULE}
    assert len(colliders) == 2 + len(g1.COLLISION_CAPSULES)
    visual_meshes = [g for g in range(model.ngeom) if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH]
    assert len(visual_meshes) >= 30 and all(model.geom_contype[g] == 0 for g in visual_meshes)
    for body, geom in zip(g1.FOOT_BODIES, g1.FOOT_GEOMS):  # the box spans the sole mesh's footprint
        g = _id(model, mujoco.mjtObj.mjOBJ_GEOM, geom)
        vertices = g1._read_stl_vertices(g1.g1_mesh_dir() / f"{body}.STL")
        np.testing.assert_allclose(2 * model.geom_size[g, :2], np.ptp(vertices[:, :2], axis=0), atol=1e-6)
        assert model.geom_pos[g, 2] - model.geom_size[g, 2] == pytest.approx(vertices[:, 2].min(), abs=1e-6)


def test_stand_keyframe_has_soles_flat_on_the_floor(model):
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, _id(model, mujoco.mjtObj.mjOBJ_KEY, g1.STAND_KEYFRAME))
    mujoco.mj_forward(model, data)
    soles = g1.foot_box_corners(model, data)[:, :, 2]  # (2, 8) corner heights
    bottoms = np.sort(soles, axis=1)[:, :4]  # the four lowest corners of each box: the sole
    assert np.all(np.abs(bottoms) < 0.002), bottoms
    assert soles.min() > -1e-6  # no penetration
    for i in range(data.ncon):
        assert data.contact[i].dist > -1e-6
    knee = data.qpos[g1.joint_qpos_index(model, "left_knee_joint")]
    assert 0.1 < knee < 0.6  # slightly bent


def test_cameras_head_forward_with_the_synthetic_intrinsics_and_d435_pitched_down(model):
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, _id(model, mujoco.mjtObj.mjOBJ_KEY, g1.STAND_KEYFRAME))
    mujoco.mj_forward(model, data)
    head = _id(model, mujoco.mjtObj.mjOBJ_CAMERA, g1.HEAD_CAMERA)
    assert model.body(model.cam_bodyid[head]).name == "head_link"
    assert model.cam_fovy[head] == CameraMount().fovy_deg
    R = data.cam_xmat[head].reshape(3, 3)
    np.testing.assert_allclose(-R[:, 2], [1, 0, 0], atol=1e-9)  # looks along world +x
    np.testing.assert_allclose(R[:, 1], [0, 0, 1], atol=1e-9)  # image up is world up
    assert 1.1 < data.cam_xpos[head, 2] < 1.4
    d435 = _id(model, mujoco.mjtObj.mjOBJ_CAMERA, g1.D435_CAMERA)
    assert model.body(model.cam_bodyid[d435]).name == "d435_link"
    pitch = 0.8307767239493009  # the URDF's d435_joint rpy
    np.testing.assert_allclose(-data.cam_xmat[d435].reshape(3, 3)[:, 2], [np.cos(pitch), 0, -np.sin(pitch)],
                               atol=1e-9)


def test_scene_objects_are_in_the_model_and_the_ball_rests_on_the_floor(model):
    for i, obj in enumerate(SCENE.objects):
        assert _id(model, mujoco.mjtObj.mjOBJ_BODY, f"obj{i}_{obj.kind}") >= 0
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, _id(model, mujoco.mjtObj.mjOBJ_KEY, g1.STAND_KEYFRAME))
    ball = _id(model, mujoco.mjtObj.mjOBJ_BODY, "obj0_ball")
    for _ in range(250):  # 0.5 s, the robot unpowered (it falls, away from the ball)
        mujoco.mj_step(model, data)
    np.testing.assert_allclose(data.xpos[ball], SCENE.objects[0].pos, atol=2e-3)


def test_head_camera_pitch_tilts_the_view_down():
    model = g1.build_g1_model(head_camera_pitch_deg=-30.0)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, _id(model, mujoco.mjtObj.mjOBJ_KEY, g1.STAND_KEYFRAME))
    mujoco.mj_forward(model, data)
    R = data.cam_xmat[_id(model, mujoco.mjtObj.mjOBJ_CAMERA, g1.HEAD_CAMERA)].reshape(3, 3)
    np.testing.assert_allclose(-R[:, 2], [np.cos(np.radians(30)), 0, -np.sin(np.radians(30))], atol=1e-9)
    np.testing.assert_allclose(R[:, 0], [0, -1, 0], atol=1e-9)  # image x is the robot's right
