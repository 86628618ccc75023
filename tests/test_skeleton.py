import numpy as np
import torch

from engine import rotations as rot
from engine import skeleton as sk


def test_tree_is_the_smpl_tree_with_humanml3d_body_first():
    assert len(sk.JOINT_NAMES) == len(sk.PARENTS) == sk.NUM_JOINTS == 24
    assert sk.PARENTS[:22] == (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)
    assert sk.PARENTS[22:] == (20, 21)
    assert all(p < j for j, p in enumerate(sk.PARENTS))
    assert [sk.JOINT_NAMES[i] for i in sk.MIRROR_INDEX[:3]] == ["pelvis", "right_hip", "left_hip"]


def test_rest_pose_gives_the_rest_joints():
    joints, global_rot = sk.forward_kinematics(np.broadcast_to(np.eye(3), (24, 3, 3)), np.zeros(3))
    np.testing.assert_allclose(joints, sk.REST_JOINTS_M, atol=1e-12)
    np.testing.assert_allclose(global_rot, np.broadcast_to(np.eye(3), (24, 3, 3)))


def test_translation_moves_everything():
    joints = sk.joints_from_pose(np.zeros((24, 3)), np.array([1.0, 2.0, 3.0]))
    np.testing.assert_allclose(joints, sk.REST_JOINTS_M + [1, 2, 3], atol=1e-12)


def test_a_90_degree_knee_turn_moves_its_children_where_it_should():
    pose = np.zeros((24, 3))
    knee, ankle, toe = sk.JOINT_INDEX["left_knee"], sk.JOINT_INDEX["left_ankle"], sk.JOINT_INDEX["left_foot"]
    pose[knee] = [np.pi / 2, 0, 0]  # 90 degrees about the body x axis: (x, y, z) -> (x, -z, y)
    joints = sk.joints_from_pose(pose, np.zeros(3))
    rest = sk.REST_JOINTS_M
    for child in (ankle, toe):
        offset = rest[child] - rest[knee]
        np.testing.assert_allclose(joints[child], rest[knee] + [offset[0], -offset[2], offset[1]], atol=1e-12)
    untouched = [j for j in range(24) if j not in (ankle, toe)]
    np.testing.assert_allclose(joints[untouched], rest[untouched], atol=1e-12)


def test_global_orientation_turns_the_body_about_the_pelvis():
    R = rot.axis_angle_to_matrix(np.array([0.0, 0.0, 0.7]))
    pose = np.zeros((24, 3))
    pose[0] = [0, 0, 0.7]
    joints = sk.joints_from_pose(pose, np.zeros(3))
    pelvis = sk.REST_JOINTS_M[0]
    np.testing.assert_allclose(joints, (sk.REST_JOINTS_M - pelvis) @ R.T + pelvis, atol=1e-12)


def test_upright_rest_pose_stands_on_the_floor_facing_x():
    pose, trans = sk.rest_pose_upright(1)
    joints = sk.joints_from_pose(pose, trans)[0]
    idx = sk.JOINT_INDEX
    assert abs(joints[idx["left_foot"], 2] - sk.SOLE_BELOW_TOE_M) < 1e-9
    assert joints[idx["head"], 2] > 1.4  # head up
    assert joints[idx["left_foot"], 0] > joints[idx["left_ankle"], 0]  # toes point +x
    assert joints[idx["left_wrist"], 1] > 0.5 > -0.5 > joints[idx["right_wrist"], 1]  # left is +y


def test_batched_torch_matches_numpy_and_is_differentiable():
    rng = np.random.default_rng(1)
    pose = rng.normal(0, 0.4, (2, 5, 24, 3))
    trans = rng.normal(0, 1, (2, 5, 3))
    expected = sk.joints_from_pose(pose, trans)
    assert expected.shape == (2, 5, 24, 3)
    pose_t = torch.tensor(pose, requires_grad=True)
    joints = sk.joints_from_pose(pose_t, torch.tensor(trans))
    np.testing.assert_allclose(joints.detach().numpy(), expected, atol=1e-12)
    joints.sum().backward()
    assert torch.isfinite(pose_t.grad).all() and pose_t.grad.abs().sum() > 0
    small = torch.tensor(pose[0, :1], requires_grad=True)
    assert torch.autograd.gradcheck(lambda p: sk.joints_from_pose(p, torch.zeros(1, 3, dtype=p.dtype)), (small,))


def test_body_joints_only():
    joints = sk.joints_from_pose(np.zeros((3, 22, 3)), np.zeros((3, 3)))
    np.testing.assert_allclose(joints[0], sk.REST_JOINTS_M[:22], atol=1e-12)


def test_bad_shapes_are_refused():
    import pytest

    with pytest.raises(ValueError, match=r"local_rotmats must be \(\.\.\., 22 or 24, 3, 3\), got \(5, 3, 3\)"):
        sk.forward_kinematics(np.zeros((5, 3, 3)), np.zeros(3))
    with pytest.raises(ValueError, match=r"trans must be \(2, 3\), got \(3,\)"):
        sk.forward_kinematics(np.zeros((2, 24, 3, 3)), np.zeros(3))


def test_mirror_pose_reflects_the_skeleton_and_swaps_sides():
    rng = np.random.default_rng(3)
    pose, trans = sk.rest_pose_upright(5)
    pose = pose + rng.normal(0, 0.3, pose.shape)
    trans = trans + rng.normal(0, 0.5, trans.shape)
    joints = sk.joints_from_pose(pose, trans)
    m_pose, m_trans = sk.mirror_pose(pose, trans)
    mirrored = sk.joints_from_pose(m_pose, m_trans)
    expected = joints[:, list(sk.MIRROR_INDEX)] * np.array([1.0, -1.0, 1.0])
    assert np.abs(mirrored - expected).max() < 0.025  # SMPL's rest skeleton is symmetric to 1 cm (bones add up)
    assert np.median(np.abs(mirrored - expected)) < 0.005
    back_pose, back_trans = sk.mirror_pose(m_pose, m_trans)
    assert np.allclose(sk.joints_from_pose(back_pose, back_trans), joints, atol=1e-6)  # twice is the identity
