"""HumanML3D-style 263-d motion features from world joint positions (numpy only).

The text-motion evaluator (TMR-style, issue 5) reads motions as HumanML3D's
`new_joint_vecs`: 263 numbers per frame at 20 fps, y up. This module computes them
from the project's joints: (T, J>=22, 3) world positions, meters, z up, at `fps`, the
first 22 joints in HumanML3D order (`engine.skeleton`).

Layout of one row (`HML_SLICES`), everything in the root's *heading frame* (the world
turned about the vertical so the body faces +z; y up, the body's left along +x):

    [0]        root angular velocity about y: half the per-frame change of the heading
               angle, radians per 1/20 s frame (HumanML3D's arcsin of a quaternion's y)
    [1:3]      root (pelvis) planar velocity (x, z), m per 1/20 s frame, in the heading
               frame of the frame it arrives at
    [3]        root height above the floor, m
    [4:67]     joints 1..21: x, z relative to the root, y = height above the floor, m
    [67:193]   joints 1..21: continuous 6D of each bone's rotation (first two columns
               of the matrix), see below
    [193:259]  joints 0..21: velocities, m per 1/20 s frame, in the heading frame of
               the frame they leave
    [259:263]  foot contacts, 0/1: L ankle, L toe, R ankle, R toe (HumanML3D's order:
               left foot's two joints, then the right foot's)

Row t describes frame t and the step t -> t+1; a clip of T' frames at 20 fps has
T' - 1 rows. Velocities are per *frame at 20 fps*, not per second: 1 m/s is 0.05.

The pipeline is HumanML3D's `process_file` (motion_representation): z-up -> y-up
with the map HumanML3D applies to AMASS, (x, y, z) -> (-x, z, y); floor: the lowest
joint of the whole clip at height 0; xz centred on the first frame's root; the clip
turned to face +z by the first frame's across vector (right hip - left hip) + (right
shoulder - left shoulder); per-frame heading from the same across vector, its forward
(up x across) smoothed by a Gaussian of sigma 20 frames (edge values repeated); foot
contact when a foot joint's squared displacement over a 20 fps frame is below 0.002
m^2 (i.e. slower than ~0.89 m/s).

What differs from HumanML3D's own feature code, on purpose:
- Resampling: positions are linearly interpolated from `fps` to 20 fps (frames at
  0, 1/20, ... s up to the clip's last frame); HumanML3D keeps every k-th AMASS frame.
- No skeleton retargeting: HumanML3D's `uniform_skeleton` first rescales every clip
  to one subject's bone lengths (via IK/FK); joints are used as they come here.
- Bone rotations (the 126 numbers): HumanML3D solves IK over its kinematic chains
  from axis-aligned raw offsets and stores each bone's rotation *local* to the
  previous bone of the chain. Here, as the documented stand-in, each joint j = 1..21
  holds the shortest-arc rotation taking its rest bone direction (SMPL neutral,
  `skeleton.REST_OFFSETS_M[j]`, whose frame - y up, facing +z - is the heading frame's)
  onto its current bone direction (joint j minus its parent) in the heading frame:
  a heading-frame (not parent-local) rotation, with no twist about the bone.
- Per-frame heading: HumanML3D's `inverse_kinematics_np` unpacks its face joints in
  a different order from `process_file` and so adds the hip vector with the opposite
  sign (left - right hips + right - left shoulders); it also forces the first frame's
  heading to the identity. Here every frame uses the first frame's consistent across
  vector and its own smoothed heading, first frame included.
- Heading change: computed from angles wrapped to (-pi, pi], so a turn across the
  back (+-pi) does not glitch, and a forward vector of zero length (across vector
  vertical) gives heading 0 rather than NaN.
- Foot contacts: HumanML3D's height test is commented out in its code; so it is
  here (velocity only).
"""

from __future__ import annotations

import numpy as np

from engine import skeleton as sk

HML_DIM = 263
HML_FPS = 20.0  # HumanML3D's frame rate; velocities are per 1/20 s frame
HML_JOINTS = sk.NUM_BODY_JOINTS  # 22
HML_SLICES: dict[str, slice] = {
    "root_angular_velocity": slice(0, 1),
    "root_linear_velocity": slice(1, 3),
    "root_height": slice(3, 4),
    "joint_positions": slice(4, 67),
    "joint_rot6d": slice(67, 193),
    "joint_velocities": slice(193, 259),
    "foot_contacts": slice(259, 263),
}

FACE_JOINTS = (2, 1, 17, 16)  # right hip, left hip, right shoulder, left shoulder
FOOT_CONTACT_JOINTS = (7, 10, 8, 11)  # L ankle, L toe, R ankle, R toe (HumanML3D fid_l then fid_r)
FOOT_VELOCITY_THRESHOLD = 0.002  # m^2 per (1/20 s)^2: squared displacement per frame below it = contact
HEADING_SMOOTH_SIGMA_FRAMES = 20.0  # HumanML3D's gaussian_filter1d(forward, 20) at 20 fps (1 s)
R_YUP_ZUP = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])  # p_yup = R_YUP_ZUP @ p_zup

_PARENTS = np.array(sk.PARENTS[1:HML_JOINTS])  # parents of joints 1..21
_REST_BONE_DIRS = sk.REST_OFFSETS_M[1:HML_JOINTS] / np.linalg.norm(
    sk.REST_OFFSETS_M[1:HML_JOINTS], axis=-1, keepdims=True
)  # (21, 3) unit, SMPL body frame (y up, facing +z)


def hml263_from_joints(joints_zup: np.ndarray, fps: float = 30.0) -> np.ndarray:
    """(T, J>=22, 3) world joints (m, z up) at `fps` -> (T' - 1, 263) HumanML3D-style features.

    T' is the number of frames once resampled to 20 fps: floor((T - 1) * 20 / fps) + 1
    (30 fps: about 2/3 T). See the module doc for the layout, units (per 1/20 s frame)
    and what differs from HumanML3D's code. The features do not change when the motion
    is turned about the vertical or moved over the floor. float64.
    Raises ValueError for a wrong shape, non-finite values, a bad fps, or a clip shorter
    than two frames at 20 fps (0.05 s).
    """
    joints = np.asarray(joints_zup, np.float64)
    if joints.ndim != 3 or joints.shape[1] < HML_JOINTS or joints.shape[2] != 3 or joints.shape[0] < 2:
        raise ValueError(
            f"hml263_from_joints: joints_zup must be (T>=2, J>=22, 3) world positions in meters, "
            f"got shape {joints.shape}"
        )
    if not np.isfinite(fps) or fps <= 0:
        raise ValueError(f"hml263_from_joints: fps must be a positive number of frames per second, got {fps}")
    bad = ~np.isfinite(joints[:, :HML_JOINTS])
    if bad.any():
        t, j, _ = np.argwhere(bad)[0]
        raise ValueError(
            f"hml263_from_joints: joints_zup has {int(bad.sum())} non-finite values (NaN or inf), "
            f"the first at frame {t}, joint {j}"
        )

    p = np.einsum("ik,tjk->tji", R_YUP_ZUP, joints[:, :HML_JOINTS])  # (T, 22, 3) y up
    p = resample_positions(p, fps, HML_FPS)  # (T', 22, 3)
    if p.shape[0] < 2:
        raise ValueError(
            f"hml263_from_joints: the clip is too short: {joints.shape[0]} frames at {fps} fps "
            f"({(joints.shape[0] - 1) / fps:.3f} s) give {p.shape[0]} frame at 20 fps; at least 2 are needed (0.05 s)"
        )

    # floor, xz origin, facing +z at the first frame
    p[..., 1] -= p[..., 1].min()
    p -= p[0, 0] * np.array([1.0, 0.0, 1.0])
    p = np.einsum("ik,tjk->tji", _rotation_about_y(-_heading_angle(p[:1]))[0], p)

    # per-frame heading: R_heading_t turns frame t's (smoothed) forward onto +z
    forward = _forward(p)  # (T', 3)
    forward = _gaussian_smooth(forward, HEADING_SMOOTH_SIGMA_FRAMES)
    phi = np.arctan2(forward[:, 0], forward[:, 2])  # (T',) heading angle, 0 facing +z
    R_heading = _rotation_about_y(-phi)  # (T', 3, 3)

    root_ang_vel = -_wrap(np.diff(phi)) / 2.0  # (T'-1,) HumanML3D: arcsin(y of r_rot[t+1] r_rot[t]^-1)
    root_vel = np.einsum("tik,tk->ti", R_heading[1:], p[1:, 0] - p[:-1, 0])[:, [0, 2]]  # (T'-1, 2)

    local = p.copy()
    local[..., [0, 2]] -= p[:, :1, [0, 2]]
    local = np.einsum("tik,tjk->tji", R_heading, local)  # (T', 22, 3)
    root_height = local[:, 0, 1]  # (T',)
    ric = local[:, 1:].reshape(len(p), -1)  # (T', 63)

    bones = np.einsum("tik,tjk->tji", R_heading, p[:, 1:] - p[:, _PARENTS])  # (T', 21, 3)
    R_bone = shortest_arc_rotation(np.broadcast_to(_REST_BONE_DIRS, bones.shape), bones)  # (T', 21, 3, 3)
    rot6d = np.concatenate([R_bone[..., :, 0], R_bone[..., :, 1]], axis=-1).reshape(len(p), -1)  # (T', 126)

    step = p[1:] - p[:-1]  # (T'-1, 22, 3)
    local_vel = np.einsum("tik,tjk->tji", R_heading[:-1], step).reshape(len(step), -1)  # (T'-1, 66)
    feet = step[:, FOOT_CONTACT_JOINTS]  # (T'-1, 4, 3)
    contacts = ((feet**2).sum(axis=-1) < FOOT_VELOCITY_THRESHOLD).astype(np.float64)  # (T'-1, 4)

    features = np.concatenate(
        [root_ang_vel[:, None], root_vel, root_height[:-1, None], ric[:-1], rot6d[:-1], local_vel, contacts],
        axis=-1,
    )  # (T'-1, 263)
    assert features.shape[1] == HML_DIM
    return features


def resample_positions(positions: np.ndarray, fps: float, target_fps: float = HML_FPS) -> np.ndarray:
    """(T, ...) samples at `fps` -> (T', ...) at `target_fps` by linear interpolation in time.

    The new frames lie at 0, 1/target_fps, ... s, up to the last input frame's time
    (T - 1) / fps: T' = floor((T - 1) * target_fps / fps) + 1 (small float error forgiven).
    """
    positions = np.asarray(positions, np.float64)
    n = positions.shape[0]
    n_out = int(np.floor((n - 1) * target_fps / fps + 1e-9)) + 1
    src = np.arange(n_out) * (fps / target_fps)  # (T',) fractional source frame
    i0 = np.minimum(np.floor(src + 1e-9).astype(int), max(n - 2, 0))
    w = np.clip(src - i0, 0.0, 1.0).reshape(-1, *([1] * (positions.ndim - 1)))
    i1 = np.minimum(i0 + 1, n - 1)
    return (1.0 - w) * positions[i0] + w * positions[i1]


def shortest_arc_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., 3), (..., 3) directions (any length > 0) -> (..., 3, 3) the rotation of least
    angle taking a's direction onto b's (about the axis a x b). Opposite directions: a
    half turn about an axis perpendicular to a. A zero-length b gives the identity."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b_norm = np.linalg.norm(b, axis=-1, keepdims=True)
    b = np.where(b_norm > 1e-12, b / np.maximum(b_norm, 1e-12), a)
    v = np.cross(a, b)  # (..., 3) sin(angle) * axis
    c = (a * b).sum(axis=-1)  # (...,) cos(angle)
    K = _skew(v)  # (..., 3, 3)
    opposite = 1.0 + c < 1e-9
    scale = np.where(opposite, 0.0, 1.0 / np.where(opposite, 1.0, 1.0 + c))[..., None, None]
    R = np.eye(3) + K + scale * (K @ K)  # Rodrigues with (1 - cos) / sin^2 = 1 / (1 + cos)
    if opposite.any():
        a_op = a[opposite]  # (N, 3)
        helper = np.eye(3)[np.argmin(np.abs(a_op), axis=-1)]  # the axis least aligned with a
        n = np.cross(a_op, helper)
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
        R[opposite] = 2.0 * n[:, :, None] * n[:, None, :] - np.eye(3)  # half turn about n
    return R


def _across(p: np.ndarray) -> np.ndarray:
    """(T, 22, 3) y-up joints -> (T, 3) unit across vector (pointing to the body's right)."""
    r_hip, l_hip, r_shoulder, l_shoulder = FACE_JOINTS
    across = (p[:, r_hip] - p[:, l_hip]) + (p[:, r_shoulder] - p[:, l_shoulder])
    return across / np.maximum(np.linalg.norm(across, axis=-1, keepdims=True), 1e-12)


def _forward(p: np.ndarray) -> np.ndarray:
    """(T, 22, 3) y-up joints -> (T, 3) forward = up x across (horizontal, not normalised)."""
    across = _across(p)
    return np.stack([across[:, 2], np.zeros(len(p)), -across[:, 0]], axis=-1)  # (0, 1, 0) x across


def _heading_angle(p: np.ndarray) -> np.ndarray:
    """(T, 22, 3) y-up joints -> (T,) angle of the forward vector about y, 0 when facing +z."""
    forward = _forward(p)
    return np.arctan2(forward[:, 0], forward[:, 2])


def _rotation_about_y(angle: np.ndarray) -> np.ndarray:
    """(T,) radians -> (T, 3, 3) rotations about +y (z turns towards +x for a positive angle)."""
    c, s = np.cos(angle), np.sin(angle)
    zero, one = np.zeros_like(c), np.ones_like(c)
    return np.stack([c, zero, s, zero, one, zero, -s, zero, c], axis=-1).reshape(*np.shape(angle), 3, 3)


def _gaussian_smooth(x: np.ndarray, sigma: float) -> np.ndarray:
    """(T, C) -> (T, C) Gaussian filter along time, edge values repeated beyond the ends
    (scipy.ndimage.gaussian_filter1d with mode='nearest', truncate=4)."""
    radius = int(4.0 * sigma + 0.5)
    k = np.arange(-radius, radius + 1)
    weights = np.exp(-0.5 * (k / sigma) ** 2)
    weights /= weights.sum()
    padded = np.pad(x, ((radius, radius), (0, 0)), mode="edge")  # (T + 2r, C)
    windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * radius + 1, axis=0)  # (T, C, 2r+1)
    return windows @ weights


def _wrap(angle: np.ndarray) -> np.ndarray:
    """Radians wrapped to (-pi, pi]."""
    return np.pi - np.mod(np.pi - angle, 2.0 * np.pi)


def _skew(v: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) the matrix [v]x with [v]x u = v x u."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    zero = np.zeros_like(x)
    return np.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=-1).reshape(*v.shape[:-1], 3, 3)
