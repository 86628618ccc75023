"""Rotation conversions: axis-angle, matrix, quaternion (w, x, y, z), continuous 6D.

Every function takes a torch tensor (batched, differentiable, any device) or a
numpy array (computed in float64, returned in the input's float dtype). Leading
dimensions are batch dimensions: `(..., 3)` axis-angle, `(..., 3, 3)` matrix,
`(..., 4)` quaternion wxyz, `(..., 6)` 6D.

Conventions
- Matrices act on column vectors: `v_world = R_world_body @ v_body`.
- Quaternions are Hamilton, stored wxyz (MuJoCo's order); `matrix_to_quat_wxyz`
  returns the one with w >= 0.
- 6D is the first two columns of the matrix, `(R[:, 0], R[:, 1])` (Zhou et al.
  2019); `rot6d_to_matrix` turns any 6 numbers back into a rotation by
  Gram-Schmidt.
"""

from __future__ import annotations

import functools
import math
from typing import Callable, TypeVar

import numpy as np
import torch

Array = TypeVar("Array", np.ndarray, torch.Tensor)

_SMALL_ANGLE_SQ = 1e-8  # below this squared angle (rad^2) use Taylor series


def _numpy_or_torch(fn: Callable[..., torch.Tensor]) -> Callable:
    """Let a torch implementation accept numpy arrays (and return numpy)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        if any(isinstance(a, torch.Tensor) for a in args):
            return fn(*args, **kwargs)
        arrays = [np.asarray(a) for a in args]
        out_dtype = next(
            (a.dtype for a in arrays if np.issubdtype(a.dtype, np.floating)), np.float64
        )
        result = fn(*(as_float64_tensor(a) for a in arrays), **kwargs)
        return result.numpy().astype(out_dtype, copy=False)

    return wrapper


def as_float64_tensor(array: np.ndarray) -> torch.Tensor:
    array = np.asarray(array, np.float64)
    return torch.from_numpy(array if array.flags.writeable else array.copy())


def _safe_norm_sq_split(v: torch.Tensor):
    """(|v|^2, safe |v|, small mask) with finite gradients at v = 0."""
    norm_sq = (v * v).sum(-1)
    small = norm_sq < _SMALL_ANGLE_SQ
    norm = torch.sqrt(torch.where(small, torch.ones_like(norm_sq), norm_sq))
    return norm_sq, norm, small


@_numpy_or_torch
def axis_angle_to_quat_wxyz(axis_angle: torch.Tensor) -> torch.Tensor:
    """(..., 3) rotation vector (rad) -> (..., 4) unit quaternion wxyz."""
    theta_sq, theta, small = _safe_norm_sq_split(axis_angle)
    sinc_half = torch.where(small, 0.5 - theta_sq / 48.0, torch.sin(theta / 2) / theta)
    cos_half = torch.where(small, 1.0 - theta_sq / 8.0, torch.cos(theta / 2))
    return torch.cat([cos_half[..., None], axis_angle * sinc_half[..., None]], dim=-1)


@_numpy_or_torch
def quat_wxyz_to_axis_angle(quat_wxyz: torch.Tensor) -> torch.Tensor:
    """(..., 4) quaternion wxyz (any norm) -> (..., 3) rotation vector, angle in [0, pi]."""
    q = quat_wxyz / torch.linalg.norm(quat_wxyz, dim=-1, keepdim=True)
    q = torch.where(q[..., :1] < 0, -q, q)
    w, v = q[..., 0], q[..., 1:]
    n_sq, n, small = _safe_norm_sq_split(v)
    angle = 2.0 * torch.atan2(n, w)
    scale = torch.where(small, 2.0 / w.clamp_min(1e-12) * (1.0 + n_sq / 6.0), angle / n)
    return v * scale[..., None]


def quat_wxyz_to_matrix(quat_wxyz: Array) -> Array:
    """(..., 4) quaternion wxyz (normalised here) -> (..., 3, 3) rotation matrix.

    Written for numpy and torch alike (no conversion): the controller calls it every tick."""
    xp = torch if isinstance(quat_wxyz, torch.Tensor) else np
    out_dtype = None
    if xp is np and np.shape(quat_wxyz) == (4,):  # one quaternion (the controller's tick): in Python floats
        q = np.asarray(quat_wxyz)
        matrix = _one_quat_wxyz_to_matrix(*map(float, q))
        if matrix is not None:
            return np.array(matrix, q.dtype if np.issubdtype(q.dtype, np.floating) else np.float64)
    if xp is np:  # computed in float64, returned in the input's float dtype (float64 for ints), as the others
        quat_wxyz = np.asarray(quat_wxyz)
        out_dtype = quat_wxyz.dtype if np.issubdtype(quat_wxyz.dtype, np.floating) else np.float64
        quat_wxyz = quat_wxyz.astype(np.float64, copy=False)
    q = quat_wxyz / xp.sqrt((quat_wxyz * quat_wxyz).sum(-1))[..., None]
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ]
    matrix = xp.stack(rows, -1).reshape(tuple(q.shape[:-1]) + (3, 3))
    return matrix if out_dtype is None else matrix.astype(out_dtype, copy=False)


def _one_quat_wxyz_to_matrix(w: float, x: float, y: float, z: float) -> list[list[float]] | None:
    """quat_wxyz_to_matrix of one quaternion as nested lists (None for a zero or non-finite
    one: the array path gives its NaNs)."""
    norm_sq = w * w + x * x + y * y + z * z
    if not (0.0 < norm_sq < math.inf):
        return None
    s = 2.0 / norm_sq  # normalising q and the 2 of the formula in one
    return [[1 - s * (y * y + z * z), s * (x * y - w * z), s * (x * z + w * y)],
            [s * (x * y + w * z), 1 - s * (x * x + z * z), s * (y * z - w * x)],
            [s * (x * z - w * y), s * (y * z + w * x), 1 - s * (x * x + y * y)]]


@_numpy_or_torch
def matrix_to_quat_wxyz(matrix: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrix -> (..., 4) unit quaternion wxyz with w >= 0.

    Shepperd's method: of the four algebraically equal formulas, use the one
    with the largest (best conditioned) denominator.
    """
    m = matrix
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    # 2|w|, 2|x|, 2|y|, 2|z|
    q_abs = torch.sqrt(
        torch.stack(
            [1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22],
            dim=-1,
        ).clamp_min(1e-12)
    )
    candidates = torch.stack(
        [
            torch.stack([q_abs[..., 0] ** 2, m21 - m12, m02 - m20, m10 - m01], dim=-1),
            torch.stack([m21 - m12, q_abs[..., 1] ** 2, m10 + m01, m02 + m20], dim=-1),
            torch.stack([m02 - m20, m10 + m01, q_abs[..., 2] ** 2, m12 + m21], dim=-1),
            torch.stack([m10 - m01, m02 + m20, m12 + m21, q_abs[..., 3] ** 2], dim=-1),
        ],
        dim=-2,
    ) / (2.0 * q_abs[..., :, None])  # (..., 4 candidates, 4)
    best = q_abs.argmax(dim=-1)  # (...)
    index = best[..., None, None].expand(best.shape + (1, 4))
    q = torch.gather(candidates, -2, index).squeeze(-2)
    q = q / torch.linalg.norm(q, dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


@_numpy_or_torch
def axis_angle_to_matrix(axis_angle: torch.Tensor) -> torch.Tensor:
    """(..., 3) rotation vector (rad) -> (..., 3, 3) rotation matrix."""
    return quat_wxyz_to_matrix(axis_angle_to_quat_wxyz(axis_angle))


@_numpy_or_torch
def matrix_to_axis_angle(matrix: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrix -> (..., 3) rotation vector, angle in [0, pi]."""
    return quat_wxyz_to_axis_angle(matrix_to_quat_wxyz(matrix))


@_numpy_or_torch
def matrix_to_rot6d(matrix: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrix -> (..., 6): first column, then second column."""
    return torch.cat([matrix[..., :, 0], matrix[..., :, 1]], dim=-1)


@_numpy_or_torch
def rot6d_to_matrix(rot6d: torch.Tensor) -> torch.Tensor:
    """(..., 6) -> (..., 3, 3) rotation matrix by Gram-Schmidt on the two columns."""
    a1, a2 = rot6d[..., :3], rot6d[..., 3:]
    b1 = torch.nn.functional.normalize(a1, dim=-1, eps=1e-12)
    b2 = torch.nn.functional.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1, eps=1e-12)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)  # columns


@_numpy_or_torch
def axis_angle_to_rot6d(axis_angle: torch.Tensor) -> torch.Tensor:
    """(..., 3) rotation vector -> (..., 6)."""
    return matrix_to_rot6d(axis_angle_to_matrix(axis_angle))


@_numpy_or_torch
def rot6d_to_axis_angle(rot6d: torch.Tensor) -> torch.Tensor:
    """(..., 6) -> (..., 3) rotation vector."""
    return matrix_to_axis_angle(rot6d_to_matrix(rot6d))


@_numpy_or_torch
def quat_wxyz_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product a * b of (..., 4) wxyz quaternions (rotate by b, then by a)."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


@_numpy_or_torch
def quat_wxyz_slerp(q0: torch.Tensor, q1: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Spherical interpolation between unit quaternions (..., 4) at t (...) in [0, 1].

    Takes the short way round (flips q1 when the dot product is negative).
    """
    q0 = q0 / torch.linalg.norm(q0, dim=-1, keepdim=True)
    q1 = q1 / torch.linalg.norm(q1, dim=-1, keepdim=True)
    dot = (q0 * q1).sum(-1)
    q1 = torch.where(dot[..., None] < 0, -q1, q1)
    dot = dot.abs().clamp(max=1.0)
    t = t[..., None]
    omega = torch.acos(dot)[..., None]
    near = omega < 1e-6
    sin_omega = torch.sin(torch.where(near, torch.ones_like(omega), omega))
    w0 = torch.where(near, 1 - t, torch.sin((1 - t) * omega) / sin_omega)
    w1 = torch.where(near, t, torch.sin(t * omega) / sin_omega)
    q = w0 * q0 + w1 * q1
    return q / torch.linalg.norm(q, dim=-1, keepdim=True)


def rotation_about_z(yaw_rad: Array) -> Array:
    """(...,) yaw angle (rad) -> (..., 3, 3) rotation about the world z (up) axis."""
    xp = torch if isinstance(yaw_rad, torch.Tensor) else np
    c, s = xp.cos(yaw_rad), xp.sin(yaw_rad)
    zero, one = xp.zeros_like(c), xp.ones_like(c)
    rows = [c, -s, zero, s, c, zero, zero, zero, one]
    stacked = xp.stack(rows, -1) if xp is torch else np.stack(rows, axis=-1)
    return stacked.reshape(tuple(c.shape) + (3, 3))
