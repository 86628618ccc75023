import math

import numpy as np
import pytest
import torch

from conftest import head_camera_poses, walking_motion
from engine import motion as m
from engine import rotations as rot
from engine import skeleton as sk
from engine.errors import StatsFormatError


def test_layout_covers_205_floats_in_order():
    parts = [m.LAYOUT.root_pos, m.LAYOUT.root_rot6d, m.LAYOUT.local_rot6d, m.LAYOUT.joint_pos, m.LAYOUT.contacts]
    assert [p.stop - p.start for p in parts] == [3, 6, 126, 66, 4]
    assert all(a.stop == b.start for a, b in zip(parts, parts[1:]))
    assert parts[-1].stop == m.FEATURE_DIM == 205


@pytest.mark.parametrize("with_head", [False, True])
def test_features_round_trip_to_joints(with_head):
    pose, trans = walking_motion(120, seed=3)
    pose[:, 1:22] += np.random.default_rng(3).normal(0, 0.4, (120, 21, 3)).astype(np.float32)
    head = head_camera_poses(pose, trans) if with_head else None
    mf = m.motion_to_features(pose, trans, 30.0, head)
    assert mf.features.shape == (120, 205) and mf.features.dtype == np.float32
    pose2, trans2 = m.features_to_motion(mf.features, mf.T_world_canon)
    assert pose2.shape == (120, 24, 3) and trans2.shape == (120, 3)
    joints = sk.joints_from_pose(pose.astype(np.float64), trans.astype(np.float64))[:, :22]
    joints2 = sk.joints_from_pose(pose2.astype(np.float64), trans2.astype(np.float64))[:, :22]
    assert np.abs(joints2 - joints).max() < 1e-5
    # the positions carried in the features agree with FK of the carried rotations
    assert np.abs(m.joints_from_features(mf.features) - m.joints_from_feature_rotations(mf.features)).max() < 1e-5
    world = m.transform_points(mf.T_world_canon, m.joints_from_features(mf.features).astype(np.float64))
    assert np.abs(world - joints).max() < 1e-5


def test_canonical_frame_is_the_first_head_pose_on_the_floor():
    pose, trans = walking_motion(30, yaw_rad=1.1, start_xy=(3.0, -2.0))
    head = head_camera_poses(pose, trans, pitch_rad=-0.6)
    mf = m.motion_to_features(pose, trans, 30.0, head)
    np.testing.assert_allclose(mf.head_pose_canon[0, :2], [0, 0], atol=1e-5)  # head above the origin
    np.testing.assert_allclose(mf.head_pose_canon[0, 2], head[0, 2], atol=1e-5)  # height kept
    forward = rot.quat_wxyz_to_matrix(mf.head_pose_canon[0, 3:].astype(np.float64))[:, 2]
    assert abs(np.arctan2(forward[1], forward[0])) < 1e-5  # looks along +x
    assert np.arctan2(mf.T_world_canon[1, 0], mf.T_world_canon[0, 0]) == pytest.approx(1.1, abs=0.1)


def test_features_do_not_depend_on_where_the_person_stands_or_faces():
    pose, trans = walking_motion(60, seed=2)
    head = head_camera_poses(pose, trans)
    base = m.motion_to_features(pose, trans, 30.0, head).features
    T = np.eye(4)
    T[:3, :3] = rot.rotation_about_z(np.array(2.0))
    T[:3, 3] = [4.0, -7.0, 0.0]
    R = T[:3, :3]
    moved_pose = pose.astype(np.float64).copy()
    moved_pose[:, 0] = rot.matrix_to_axis_angle(R @ rot.axis_angle_to_matrix(moved_pose[:, 0]))
    pelvis = trans + sk.REST_JOINTS_M[0]
    moved_trans = m.transform_points(T, pelvis) - sk.REST_JOINTS_M[0]
    moved_head = m.transform_pose7(T, head.astype(np.float64))
    moved = m.motion_to_features(moved_pose, moved_trans, 30.0, moved_head).features
    np.testing.assert_allclose(moved, base, atol=2e-5)


def test_heading_of_a_camera_looking_straight_down_uses_its_up_axis():
    # camera looking down (z_cam = -z_world), its image top (-y_cam) pointing world +y
    R_world_cam = np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]])
    head = np.concatenate([[1.0, 2.0, 1.5], rot.matrix_to_quat_wxyz(R_world_cam)])
    T = m.canonical_frame(head)
    np.testing.assert_allclose(T[:3, 0], [0, 1, 0], atol=1e-9)
    np.testing.assert_allclose(T[:3, 3], [1, 2, 0], atol=1e-12)
    with pytest.raises(ValueError, match="needs a head pose"):
        m.canonical_frame()


def test_foot_contacts():
    pose, trans = sk.rest_pose_upright(10)
    joints = sk.joints_from_pose(pose, trans)
    assert m.foot_contacts(joints, 30.0).tolist() == [[1.0] * 4] * 10
    lifted = joints.copy()
    lifted[:, sk.JOINT_INDEX["left_ankle"], 2] += 0.3
    assert m.foot_contacts(lifted, 30.0)[:, 0].sum() == 0
    sliding = joints.copy()
    sliding[:, sk.JOINT_INDEX["right_foot"], 0] += np.arange(10) * 0.05  # 1.5 m/s
    assert m.foot_contacts(sliding, 30.0)[:, 3].sum() == 0
    assert m.foot_contacts(joints[:1], 30.0).shape == (1, 4)


def test_torch_path_is_differentiable():
    pose, trans = walking_motion(20)
    mf = m.motion_to_features(pose, trans, 30.0)
    f = torch.tensor(mf.features, requires_grad=True)
    pose_t, trans_t = m.features_to_motion(f, mf.T_world_canon)
    joints = m.joints_from_feature_rotations(f)
    (pose_t.sum() + trans_t.sum() + joints.sum()).backward()
    assert torch.isfinite(f.grad).all() and f.grad.abs().sum() > 0
    np.testing.assert_allclose(pose_t.detach().numpy(), m.features_to_motion(mf.features, mf.T_world_canon)[0], atol=1e-5)


def test_head_cue():
    pose, trans = walking_motion(15)
    mf = m.motion_to_features(pose, trans, 30.0, head_camera_poses(pose, trans))
    cue = m.head_cue(mf.head_pose_canon)
    assert cue.shape == (15, m.HEAD_CUE_DIM)
    np.testing.assert_allclose(cue[0, 9:], 0)
    np.testing.assert_allclose(cue[1:, 9:12], np.diff(cue[:, :3], axis=0), atol=1e-6)


def test_normalizer_statistics_round_trip_and_file(tmp_path):
    rng = np.random.default_rng(0)
    arrays = [rng.normal(3, 2, (50, 205)), rng.normal(3, 2, (70, 205))]
    arrays[0][:, 7] = 1.0  # a constant dimension
    norm = m.Normalizer.from_features(arrays)
    stacked = np.concatenate(arrays)
    np.testing.assert_allclose(norm.mean, stacked.mean(0), rtol=1e-5)
    np.testing.assert_allclose(norm.std[:7], stacked.std(0, ddof=1)[:7], rtol=1e-4)
    x = stacked[:5].astype(np.float32)
    np.testing.assert_allclose(norm.denormalize(norm.normalize(x)), x, rtol=1e-5, atol=1e-5)
    xt = torch.as_tensor(x)
    np.testing.assert_allclose(norm.normalize(xt).numpy(), norm.normalize(x), rtol=1e-6)
    loaded = m.Normalizer.load(norm.save(tmp_path / "stats.safetensors"))
    np.testing.assert_array_equal(loaded.mean, norm.mean)
    np.testing.assert_array_equal(loaded.std, norm.std)
    assert loaded.count == 120 and loaded.layout == m.MOTION_FORMAT
    with pytest.raises(ValueError, match="at least 2 frames"):
        m.Normalizer.from_features([np.zeros((1, 205))])


def test_normalizer_file_errors(tmp_path):
    from safetensors.numpy import save_file

    with pytest.raises(StatsFormatError, match=r"missing\.safetensors: field '<file>': no such file"):
        m.Normalizer.load(tmp_path / "missing.safetensors")
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"not a safetensors file")
    with pytest.raises(StatsFormatError, match="field '<file>': not a readable safetensors file"):
        m.Normalizer.load(junk)
    other = tmp_path / "other.safetensors"
    save_file({"mean": np.zeros(3, np.float32), "std": np.ones(3, np.float32)}, str(other), metadata={"format": "egoprimo-stats-v9"})
    with pytest.raises(StatsFormatError, match="field 'format': 'egoprimo-stats-v9' is not a statistics format"):
        m.Normalizer.load(other)
    nomean = tmp_path / "nomean.safetensors"
    save_file({"std": np.ones(3, np.float32)}, str(nomean), metadata={"format": m.STATS_FORMAT})
    with pytest.raises(StatsFormatError, match="field 'mean': missing or not a 1-D array"):
        m.Normalizer.load(nomean)
    mismatch = tmp_path / "mismatch.safetensors"
    save_file({"mean": np.zeros(3, np.float32), "std": np.ones(4, np.float32)}, str(mismatch), metadata={"format": m.STATS_FORMAT})
    with pytest.raises(StatsFormatError, match=r"field 'std': shape \(4,\) differs from mean's \(3,\)"):
        m.Normalizer.load(mismatch)
    zero = tmp_path / "zero.safetensors"
    save_file({"mean": np.zeros(3, np.float32), "std": np.zeros(3, np.float32)}, str(zero), metadata={"format": m.STATS_FORMAT})
    with pytest.raises(StatsFormatError, match="field 'std': statistics must be finite with std > 0"):
        m.Normalizer.load(zero)


def test_a_frame_moved_to_a_root_stands_there_with_its_posture():
    from engine import skeleton as sk
    from engine.motion import body_root, floor_compose, floor_relative, moved_to_root

    rng = np.random.default_rng(3)
    pose, trans = sk.rest_pose_upright(1)
    pose, trans = pose[0] + rng.normal(0, 0.2, (24, 3)), trans[0] + np.array([1.0, -2.0, 0.0])
    root = (0.4, 0.7, 2.5)
    moved_pose, moved_trans = moved_to_root(pose, trans, root)
    np.testing.assert_allclose(body_root(moved_pose, moved_trans), root, atol=1e-9)
    before = sk.joints_from_pose(pose[None], trans[None])[0]
    after = sk.joints_from_pose(moved_pose[None], moved_trans[None])[0]
    np.testing.assert_allclose(after[:, 2], before[:, 2], atol=1e-9)  # heights kept
    np.testing.assert_allclose(np.linalg.norm(after - after[0], axis=1), np.linalg.norm(before - before[0], axis=1),
                               atol=1e-9)  # the posture is the same body's, turned
    a, b = (1.0, 2.0, 0.5), (-0.5, 0.3, -2.9)
    np.testing.assert_allclose(floor_compose(a, floor_relative(a, b))[:2], b[:2], atol=1e-12)
    assert math.isclose(math.remainder(floor_compose(a, floor_relative(a, b))[2] - b[2], 2 * math.pi), 0.0,
                        abs_tol=1e-12)
