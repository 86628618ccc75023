import numpy as np
import pytest
import torch

from engine import rotations as rot


def random_axis_angle(n, rng, max_angle=np.pi):
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    return axis * rng.uniform(0, max_angle, size=(n, 1))


@pytest.fixture
def rng():
    return np.random.default_rng(0)


def test_known_values():
    R = rot.axis_angle_to_matrix(np.array([0.0, 0.0, np.pi / 2]))
    np.testing.assert_allclose(R, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    q = rot.axis_angle_to_quat_wxyz(np.array([0.0, 0.0, np.pi / 2]))
    np.testing.assert_allclose(q, [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)], atol=1e-12)
    np.testing.assert_allclose(rot.rotation_about_z(np.array(np.pi / 2)), R, atol=1e-12)


@pytest.mark.parametrize("max_angle", [1e-6, 0.5, np.pi - 1e-3])
def test_round_trips(rng, max_angle):
    aa = random_axis_angle(500, rng, max_angle)
    R = rot.axis_angle_to_matrix(aa)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(rot.matrix_to_axis_angle(R), aa, atol=1e-9)
    np.testing.assert_allclose(rot.quat_wxyz_to_matrix(rot.matrix_to_quat_wxyz(R)), R, atol=1e-12)
    np.testing.assert_allclose(rot.quat_wxyz_to_axis_angle(rot.axis_angle_to_quat_wxyz(aa)), aa, atol=1e-9)
    np.testing.assert_allclose(rot.rot6d_to_matrix(rot.matrix_to_rot6d(R)), R, atol=1e-12)
    np.testing.assert_allclose(rot.rot6d_to_axis_angle(rot.axis_angle_to_rot6d(aa)), aa, atol=1e-9)


def test_matrix_to_quat_is_stable_for_every_branch(rng):
    # angles near pi exercise the x/y/z branches of Shepperd's method
    for axis in np.eye(3):
        R = rot.axis_angle_to_matrix(axis * (np.pi - 1e-9))
        q = rot.matrix_to_quat_wxyz(R)
        np.testing.assert_allclose(rot.quat_wxyz_to_matrix(q), R, atol=1e-12)
        assert q[0] >= 0


def test_rot6d_of_any_six_numbers_is_a_rotation(rng):
    R = rot.rot6d_to_matrix(rng.normal(size=(100, 6)))
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)


def test_quaternion_product_matches_matrix_product(rng):
    a, b = random_axis_angle(50, rng), random_axis_angle(50, rng)
    qa, qb = rot.axis_angle_to_quat_wxyz(a), rot.axis_angle_to_quat_wxyz(b)
    np.testing.assert_allclose(
        rot.quat_wxyz_to_matrix(rot.quat_wxyz_multiply(qa, qb)),
        rot.axis_angle_to_matrix(a) @ rot.axis_angle_to_matrix(b),
        atol=1e-12,
    )


def test_slerp_endpoints_and_midpoint():
    q0 = rot.axis_angle_to_quat_wxyz(np.zeros(3))
    q1 = rot.axis_angle_to_quat_wxyz(np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(rot.quat_wxyz_slerp(q0, q1, np.array(0.0)), q0, atol=1e-12)
    np.testing.assert_allclose(rot.quat_wxyz_slerp(q0, q1, np.array(1.0)), q1, atol=1e-12)
    mid = rot.quat_wxyz_slerp(q0, q1, np.array(0.5))
    np.testing.assert_allclose(rot.quat_wxyz_to_axis_angle(mid), [0, 0, 0.5], atol=1e-12)
    # the short way round: -q1 is the same rotation
    np.testing.assert_allclose(rot.quat_wxyz_to_axis_angle(rot.quat_wxyz_slerp(q0, -q1, np.array(0.5))), [0, 0, 0.5], atol=1e-12)


def test_numpy_dtype_is_kept_and_torch_is_torch(rng):
    aa = random_axis_angle(4, rng).astype(np.float32)
    assert rot.axis_angle_to_matrix(aa).dtype == np.float32
    out = rot.axis_angle_to_matrix(torch.as_tensor(aa))
    assert isinstance(out, torch.Tensor) and out.dtype == torch.float32


def test_one_quaternion_takes_the_same_path_as_a_batch(rng):
    # the controller converts one quaternion a tick through a Python-float path
    quats = rng.normal(size=(20, 4)) * 3.0  # not normalised
    batched = rot.quat_wxyz_to_matrix(quats)
    for q, R in zip(quats, batched):
        np.testing.assert_allclose(rot.quat_wxyz_to_matrix(q), R, atol=1e-12)
    assert rot.quat_wxyz_to_matrix(quats[0].astype(np.float32)).dtype == np.float32
    assert rot.quat_wxyz_to_matrix(np.array([1, 0, 0, 0])).dtype == np.float64
    with np.errstate(invalid="ignore"):
        assert np.isnan(rot.quat_wxyz_to_matrix(np.zeros(4))).all()
        assert np.isnan(rot.quat_wxyz_to_matrix(np.array([np.nan, 0.0, 0.0, 1.0]))).any()


def test_gradients_are_finite_at_zero_and_match_finite_differences(rng):
    zero = torch.zeros(2, 3, dtype=torch.float64, requires_grad=True)
    rot.matrix_to_rot6d(rot.axis_angle_to_matrix(zero)).sum().backward()
    assert torch.isfinite(zero.grad).all()
    aa = torch.as_tensor(random_axis_angle(3, rng, 2.0), dtype=torch.float64).requires_grad_()
    assert torch.autograd.gradcheck(lambda x: rot.matrix_to_rot6d(rot.axis_angle_to_matrix(x)), (aa,))
    d6 = torch.as_tensor(rng.normal(size=(3, 6)), dtype=torch.float64).requires_grad_()
    assert torch.autograd.gradcheck(rot.rot6d_to_matrix, (d6,))
