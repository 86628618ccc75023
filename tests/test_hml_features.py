"""engine.hml_features against closed forms: still, translating and turning bodies, invariances."""


import numpy as np
import pytest

from conftest import walking_motion
from engine import hml_features as hf
from engine import rotations as rot
from engine import skeleton as sk

S = hf.HML_SLICES


def walking_joints(n_frames=90, fps=30.0) -> np.ndarray:
    pose, trans = walking_motion(n_frames, fps)
    return sk.joints_from_pose(pose.astype(np.float64), trans.astype(np.float64))  # (T, 24, 3)


def standing_joints(n_frames=60, speed_mps=0.0, fps=30.0) -> np.ndarray:
    """The neutral body standing upright facing world +x, moved along +x at `speed_mps`."""
    pose, trans = sk.rest_pose_upright(n_frames)
    trans[:, 0] += speed_mps * np.arange(n_frames) / fps
    return sk.joints_from_pose(pose, trans)


def turning_joints(n_frames, rate_rad_s, fps=20.0) -> np.ndarray:
    """The neutral body turning in place about the vertical, counter-clockwise seen from above (a left turn)."""
    pose, trans = sk.rest_pose_upright(n_frames)
    R = rot.rotation_about_z(rate_rad_s * np.arange(n_frames) / fps) @ sk.R_WORLD_BODY_UPRIGHT
    pose[:, 0] = rot.matrix_to_axis_angle(R)
    return sk.joints_from_pose(pose, trans)


def test_shape_and_frame_count():
    j = walking_joints(90)
    f = hf.hml263_from_joints(j, fps=30.0)
    n_20fps = int(np.floor(89 * 20 / 30)) + 1  # 60 frames at 20 fps
    assert f.shape == (n_20fps - 1, hf.HML_DIM) == (59, 263)
    assert np.isfinite(f).all()
    assert sum(s.stop - s.start for s in S.values()) == hf.HML_DIM
    assert hf.hml263_from_joints(j[::3, :22], fps=10.0).shape == (58, 263)  # 22 joints are enough: 30 at 10 fps -> 59
    assert hf.hml263_from_joints(j[:21], fps=20.0).shape == (20, 263)  # already at 20 fps: T - 1 rows


def test_features_ignore_a_turn_about_the_vertical_and_a_move_over_the_floor():
    j = walking_joints(90)
    R = rot.rotation_about_z(np.array(2.1))  # (3, 3)
    moved = np.einsum("ik,tjk->tji", R, j) + np.array([3.0, -7.5, 0.0])
    np.testing.assert_allclose(hf.hml263_from_joints(moved), hf.hml263_from_joints(j), atol=1e-5)


def test_a_standing_body_is_still_and_in_contact():
    f = hf.hml263_from_joints(standing_joints())
    for part in ("root_angular_velocity", "root_linear_velocity", "joint_velocities"):
        np.testing.assert_allclose(f[:, S[part]], 0.0, atol=1e-12)
    assert (f[:, S["foot_contacts"]] == 1.0).all()
    # root height above the lowest joint (a toe, HumanML3D's floor)
    expected_height = sk.REST_JOINTS_M[0, 1] - sk.REST_JOINTS_M[:22, 1].min()
    np.testing.assert_allclose(f[:, S["root_height"]], expected_height, atol=1e-9)
    # bone rotations of the rest pose: the identity, up to the heading frame's 0.27 degree turn (the SMPL
    # neutral rest skeleton is not quite left-right symmetric, so its hips/shoulders across vector is not along x)
    identity_6d = np.tile([1.0, 0, 0, 0, 1.0, 0], 21)
    np.testing.assert_allclose(f[:, S["joint_rot6d"]], np.broadcast_to(identity_6d, (len(f), 126)), atol=6e-3)
    # facing +z: the left hip lies along +x of the heading frame, at the rest offset (up to that 0.27 degrees)
    left_hip = f[0, S["joint_positions"]].reshape(21, 3)[0, [0, 2]]
    rest_offset = (sk.REST_JOINTS_M[1] - sk.REST_JOINTS_M[0])[[0, 2]]
    assert np.linalg.norm(left_hip) == pytest.approx(np.linalg.norm(rest_offset), rel=1e-9)
    np.testing.assert_allclose(left_hip, rest_offset, atol=5e-4)


def test_a_body_moving_forward_at_1_m_per_s():
    f = hf.hml263_from_joints(standing_joints(speed_mps=1.0))
    # per frame at 20 fps: 1 m/s is 0.05 along the heading frame's forward (+z)
    # (the heading frame is turned 0.27 degrees off +x by the rest skeleton's asymmetry: sideways 0.05 * 0.0047)
    root_vel = f[:, S["root_linear_velocity"]]
    np.testing.assert_allclose(np.linalg.norm(root_vel, axis=-1), 0.05, rtol=1e-9)
    np.testing.assert_allclose(root_vel, np.broadcast_to([0.0, 0.05], root_vel.shape), atol=3e-4)
    vel = f[:, S["joint_velocities"]].reshape(-1, 22, 3)  # every joint moves with the root
    np.testing.assert_allclose(vel[..., [0, 2]], np.broadcast_to(root_vel[:, None], vel[..., [0, 2]].shape), atol=1e-12)
    np.testing.assert_allclose(vel[..., 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(f[:, S["root_angular_velocity"]], 0.0, atol=1e-12)
    assert (f[:, S["foot_contacts"]] == 0.0).all()  # 0.05^2 = 0.0025 > 0.002
    slow = hf.hml263_from_joints(standing_joints(speed_mps=0.8))  # 0.04^2 = 0.0016 < 0.002: still "in contact"
    assert (slow[:, S["foot_contacts"]] == 1.0).all()


def test_turning_left_gives_minus_half_the_turn_per_frame():
    rate = 0.5  # rad/s, counter-clockwise about world z (up)
    f = hf.hml263_from_joints(turning_joints(241, rate), fps=20.0)
    # away from the ends the 1 s Gaussian on the forward vector keeps a constant turn's angle
    interior = f[100:140, S["root_angular_velocity"]]
    np.testing.assert_allclose(interior, -rate / 20 / 2, rtol=1e-6)


def recover_from_ric(f: np.ndarray) -> np.ndarray:
    """HumanML3D's `recover_from_ric`, in numpy: (N, 263) -> (N, 22, 3) y-up joints, from the
    integrated root rotation (cos a, 0, sin a, 0) and velocity and the heading-frame positions."""
    angle = 2 * np.concatenate([[0.0], np.cumsum(f[:-1, 0])])  # (N,) the quaternion's rotation about y
    c, s = np.cos(-angle), np.sin(-angle)
    R_inv = np.stack([c, 0 * c, s, 0 * c, 1 + 0 * c, 0 * c, -s, 0 * c, c], -1).reshape(-1, 3, 3)  # qinv(root_rot)
    step = np.zeros((len(f), 3))
    step[1:, [0, 2]] = f[:-1, 1:3]
    root = np.cumsum(np.einsum("tik,tk->ti", R_inv, step), axis=0)
    root[:, 1] = f[:, 3]
    ric = np.einsum("tik,tjk->tji", R_inv, f[:, S["joint_positions"]].reshape(-1, 21, 3))
    ric[..., [0, 2]] += root[:, None, [0, 2]]
    return np.concatenate([root[:, None], ric], axis=1)


def test_humanml3d_recovery_gives_back_the_motion():
    n, rate, speed = 121, 0.6, 1.2  # walking a circle at 20 fps: the signs of every root term matter
    pose, trans = sk.rest_pose_upright(n)
    yaw = rate * np.arange(n) / 20.0
    pose[:, 0] = rot.matrix_to_axis_angle(rot.rotation_about_z(yaw) @ sk.R_WORLD_BODY_UPRIGHT)
    pose[:, 1:22] = np.random.default_rng(0).normal(0, 0.1, (n, 21, 3))
    trans[:, 0] += np.cumsum(speed / 20 * np.cos(yaw))
    trans[:, 1] += np.cumsum(speed / 20 * np.sin(yaw))
    j = sk.joints_from_pose(pose, trans)[:, :22]  # (n, 22, 3) z up
    rec = recover_from_ric(hf.hml263_from_joints(j, fps=20.0))  # (n-1, 22, 3) y up
    # HumanML3D's y-up map is (x, y, z) -> (-x, z, y): floor height and a turn about the vertical remain
    want = np.stack([-j[:-1, :, 0], j[:-1, :, 2] - j[..., 2].min(), j[:-1, :, 1]], axis=-1)
    np.testing.assert_allclose(rec[..., 1], want[..., 1], atol=1e-9)
    a = (rec[..., [0, 2]] - rec[:1, :1, [0, 2]]).reshape(-1, 2)
    b = (want[..., [0, 2]] - want[:1, :1, [0, 2]]).reshape(-1, 2)
    U, _, Vt = np.linalg.svd(b.T @ a)
    R = U @ Vt  # best rotation taking a onto b
    assert np.linalg.det(R) > 0  # a turn, not a mirror
    np.testing.assert_allclose(a @ R.T, b, atol=1e-9)


def test_bad_input_says_what_is_wrong():
    j = walking_joints(30)
    with pytest.raises(ValueError, match=r"joints_zup must be \(T>=2, J>=22, 3\).*got shape \(30, 12, 3\)"):
        hf.hml263_from_joints(j[:, :12])
    with pytest.raises(ValueError, match=r"got shape \(30, 72\)"):
        hf.hml263_from_joints(j.reshape(30, -1))
    with pytest.raises(ValueError, match=r"got shape \(1, 24, 3\)"):
        hf.hml263_from_joints(j[:1])
    bad = j.copy()
    bad[4, 7, 2] = np.nan
    with pytest.raises(ValueError, match="1 non-finite values.*frame 4, joint 7"):
        hf.hml263_from_joints(bad)
    with pytest.raises(ValueError, match="too short: 2 frames at 30.0 fps"):
        hf.hml263_from_joints(j[:2])  # 1/30 s: a single frame at 20 fps
    with pytest.raises(ValueError, match="fps must be a positive"):
        hf.hml263_from_joints(j, fps=0.0)


def test_resampling_interpolates_linearly():
    x = np.arange(31, dtype=np.float64)[:, None] * np.array([1.0, -2.0])  # a ramp at 30 fps, (31, 2)
    y = hf.resample_positions(x, 30.0, 20.0)  # 1 s -> 21 frames
    assert y.shape == (21, 2)
    np.testing.assert_allclose(y[:, 0], np.arange(21) * 1.5)


def test_shortest_arc_rotation():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(500, 3)), rng.normal(size=(500, 3))
    b[:5] = -3.0 * a[:5]  # opposite directions: a half turn
    R = hf.shortest_arc_rotation(a, b)
    unit = lambda v: v / np.linalg.norm(v, axis=-1, keepdims=True)  # noqa: E731
    np.testing.assert_allclose(np.einsum("nij,nj->ni", R, unit(a)), unit(b), atol=1e-9)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)
    axis = np.cross(a[5:], b[5:])  # the rotation axis is a x b: left unchanged
    np.testing.assert_allclose(np.einsum("nij,nj->ni", R[5:], unit(axis)), unit(axis), atol=1e-9)
