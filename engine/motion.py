"""The model's motion representation, `egoprimo-motion-v1`, and its normalisation.

Per frame, float32, 205 numbers, all in the window's canonical frame:

    [  0:  3]  root (pelvis) position, m
    [  3:  9]  global orientation, 6D
    [  9:135]  local rotations of body joints 1..21, 6D each
    [135:201]  positions of the 22 body joints, m
    [201:205]  foot contacts (left ankle, right ankle, left toe, right toe), 0 or 1

The canonical frame of a window is the floor projection of its first frame's
head pose (the egocentric camera when the clip has one, else the SMPL head
joint), x along its heading, z up. The root is never used: at inference it is
unknown. `T_world_canon` (4x4) maps canonical coordinates to the world.

Rotations are continuous 6D (engine.rotations). Conversions are exact up to
float32 rounding: features -> (pose_aa, trans) -> joints reproduces the joints.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from engine import rotations as rot
from engine import skeleton as sk
from engine.errors import StatsFormatError

MOTION_FORMAT = "egoprimo-motion-v1"
FEATURE_DIM = 205
N_BODY = sk.NUM_BODY_JOINTS


class LAYOUT:
    """Where each part of the 205-float feature vector lives."""

    root_pos = slice(0, 3)
    root_rot6d = slice(3, 9)
    local_rot6d = slice(9, 135)
    joint_pos = slice(135, 201)
    contacts = slice(201, 205)

CONTACT_JOINTS: tuple[str, ...] = ("left_ankle", "right_ankle", "left_foot", "right_foot")
CONTACT_HEIGHT_MARGIN_M = 0.05  # a foot joint this far above its standing height still touches
CONTACT_SPEED_MPS = 0.4  # ... if it moves slower than this
HEAD_CUE_DIM = 18  # canonical head position (3) + 6D (6), and their frame-to-frame deltas (9)


# ----------------------------------------------------------------------------- frames


def horizontal_heading(forward_w: np.ndarray, up_w: np.ndarray) -> np.ndarray:
    """Unit heading (2,) on the floor of a frame whose forward and up axes (world) are given.

    When the forward axis points (almost) straight down or up, the up axis, tipped
    forward, gives the heading instead.
    """
    heading = forward_w[:2] if np.linalg.norm(forward_w[:2]) >= 0.2 else up_w[:2]
    norm = np.linalg.norm(heading)
    return heading / norm if norm > 1e-9 else np.array([1.0, 0.0])


FloorPose = tuple[float, float, float]  # (x m, y m, heading rad about z) on the floor


def body_root(pose_aa: np.ndarray, trans: np.ndarray) -> FloorPose:
    """Where one SMPL frame (pose_aa (24, 3) rad, trans (3,) m) stands on the floor: its
    pelvis's xy and the way its pelvis faces."""
    R = np.asarray(rot.axis_angle_to_matrix(np.asarray(pose_aa[0], np.float64)), np.float64)
    heading = horizontal_heading(forward_w=R[:, 2], up_w=R[:, 1])  # SMPL body: z forward, y up
    pelvis = np.asarray(trans, np.float64) + sk.REST_JOINTS_M[0]
    return float(pelvis[0]), float(pelvis[1]), float(math.atan2(heading[1], heading[0]))


def moved_to_root(pose_aa: np.ndarray, trans: np.ndarray, root: FloorPose) -> tuple[np.ndarray, np.ndarray]:
    """The SMPL frame moved on the floor and turned about its pelvis so that its body_root
    is `root`: its height and its posture are kept. Returns (pose_aa (24, 3), trans (3,)), copies."""
    x, y, yaw = body_root(pose_aa, trans)
    pose = np.array(pose_aa, copy=True)
    R = np.asarray(rot.axis_angle_to_matrix(np.asarray(pose[0], np.float64)), np.float64)
    pose[0] = np.asarray(rot.matrix_to_axis_angle(rot.rotation_about_z(root[2] - yaw) @ R), np.float64)
    moved = np.array(trans, copy=True)
    moved[:2] += np.array([root[0] - x, root[1] - y], moved.dtype)
    return pose, moved


def floor_relative(a: FloorPose, b: FloorPose) -> FloorPose:
    """b seen from a (a^-1 b on the floor; the heading change wrapped to [-pi, pi))."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return c * dx + s * dy, -s * dx + c * dy, (b[2] - a[2] + math.pi) % (2 * math.pi) - math.pi


def floor_compose(a: FloorPose, d: FloorPose) -> FloorPose:
    """d, given in a's frame, in a's parent frame (a d on the floor)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return a[0] + c * d[0] - s * d[1], a[1] + s * d[0] + c * d[1], a[2] + d[2]


def canonical_frame(
    head_pose: np.ndarray | None = None,
    head_joint_pos: np.ndarray | None = None,
    head_joint_rot: np.ndarray | None = None,
) -> np.ndarray:
    """T_world_canon (4, 4): the floor projection of a head pose, x along its heading.

    head_pose: (7,) camera position (m) + quat wxyz, OpenCV axes (z forward, y down).
    Without it: the SMPL head joint's position (3,) and global rotation (3, 3)
    (SMPL body frame: +z forward, +y up).
    """
    if head_pose is not None:
        position = np.asarray(head_pose[:3], np.float64)
        R = rot.quat_wxyz_to_matrix(np.asarray(head_pose[3:], np.float64))
        heading = horizontal_heading(forward_w=R[:, 2], up_w=-R[:, 1])  # OpenCV: z forward, y down
    elif head_joint_pos is not None and head_joint_rot is not None:
        position = np.asarray(head_joint_pos, np.float64)
        R = np.asarray(head_joint_rot, np.float64)
        heading = horizontal_heading(forward_w=R[:, 2], up_w=R[:, 1])  # SMPL body: z forward, y up
    else:
        raise ValueError("canonical_frame needs a head pose, or the SMPL head joint's position and rotation")
    T = np.eye(4)
    T[:3, :3] = rot.rotation_about_z(np.arctan2(heading[1], heading[0]))
    T[:2, 3] = position[:2]
    return T


def transform_points(T_a_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """(4, 4) T_a_b applied to (..., 3) points in frame b -> points in frame a."""
    return points_b @ T_a_b[:3, :3].T + T_a_b[:3, 3]


def invert_transform(T_a_b: np.ndarray) -> np.ndarray:
    """T_b_a from T_a_b (rigid, 4x4)."""
    T = np.eye(4)
    T[:3, :3] = T_a_b[:3, :3].T
    T[:3, 3] = -T_a_b[:3, :3].T @ T_a_b[:3, 3]
    return T


def transform_pose7(T_a_b: np.ndarray, pose7_b: np.ndarray) -> np.ndarray:
    """(..., 7) poses (position + quat wxyz) in frame b -> in frame a."""
    q_ab = rot.matrix_to_quat_wxyz(T_a_b[:3, :3])
    pos = transform_points(T_a_b, pose7_b[..., :3])
    quat = rot.quat_wxyz_multiply(np.broadcast_to(q_ab, pose7_b[..., 3:].shape), pose7_b[..., 3:].astype(np.float64))
    return np.concatenate([pos, quat], axis=-1)


# ----------------------------------------------------------------------------- contacts


def foot_contacts(joints: np.ndarray, fps: float) -> np.ndarray:
    """(T, J>=12, 3) world joints (floor at z = 0) -> (T, 4) contacts of CONTACT_JOINTS.

    A foot joint is in contact when it is within CONTACT_HEIGHT_MARGIN_M of its
    standing height and moves slower than CONTACT_SPEED_MPS (forward difference).
    """
    idx = [sk.JOINT_INDEX[n] for n in CONTACT_JOINTS]
    feet = joints[:, idx]  # (T, 4, 3)
    standing = np.array([sk.STANDING_HEIGHT_M[n] for n in CONTACT_JOINTS])
    if len(feet) > 1:
        speed = np.linalg.norm(np.diff(feet, axis=0), axis=-1) * fps  # (T-1, 4) m/s
        speed = np.concatenate([speed, speed[-1:]], axis=0)
    else:
        speed = np.zeros(feet.shape[:2])
    low = feet[..., 2] - standing < CONTACT_HEIGHT_MARGIN_M
    return (low & (speed < CONTACT_SPEED_MPS)).astype(np.float32)


# ----------------------------------------------------------------------------- features


@dataclass(frozen=True)
class MotionFeatures:
    features: np.ndarray  # (T, 205) float32, canonical frame
    T_world_canon: np.ndarray  # (4, 4) float64
    head_pose_canon: np.ndarray | None  # (T, 7) float32 head pose in the canonical frame, if given


def motion_to_features(
    pose_aa: np.ndarray, trans: np.ndarray, fps: float, head_pose: np.ndarray | None = None
) -> MotionFeatures:
    """SMPL motion in the world -> egoprimo-motion-v1 features in its canonical frame.

    pose_aa: (T, 24 or 22, 3) axis-angle; trans: (T, 3) m; fps: Hz;
    head_pose: (T, 7) egocentric camera poses (world), or None (use the SMPL head).
    """
    pose_aa = np.asarray(pose_aa, np.float64)[:, :N_BODY]
    trans = np.asarray(trans, np.float64)
    n = pose_aa.shape[0]
    local = rot.axis_angle_to_matrix(pose_aa)  # (T, 22, 3, 3)
    joints, global_rot = sk.forward_kinematics(local, trans)  # (T, 22, 3), (T, 22, 3, 3)
    head = sk.JOINT_INDEX["head"]
    T_world_canon = canonical_frame(
        head_pose[0] if head_pose is not None else None, joints[0, head], global_rot[0, head]
    )
    T_canon_world = invert_transform(T_world_canon)
    R_cw = T_canon_world[:3, :3]
    joints_c = transform_points(T_canon_world, joints)  # (T, 22, 3)
    root_rot_c = R_cw @ global_rot[:, 0]  # (T, 3, 3)
    features = np.concatenate(
        [
            joints_c[:, 0],
            rot.matrix_to_rot6d(root_rot_c),
            rot.matrix_to_rot6d(local[:, 1:]).reshape(n, -1),  # (T, 126)
            joints_c.reshape(n, -1),  # (T, 66)
            foot_contacts(joints, fps),
        ],
        axis=-1,
    ).astype(np.float32)
    head_c = None
    if head_pose is not None:
        head_c = transform_pose7(T_canon_world, np.asarray(head_pose, np.float64)).astype(np.float32)
    return MotionFeatures(features, T_world_canon, head_c)


def features_to_motion(features, T_world_canon: np.ndarray | None = None):
    """(T, 205) features (canonical frame) -> (pose_aa (T, 24, 3), trans (T, 3)) in the world.

    The two hand joints come back at rest (zero). Numpy in -> numpy out; a torch
    tensor in -> differentiable tensors out (the world transform applied in torch).
    """
    T_wc = np.eye(4) if T_world_canon is None else np.asarray(T_world_canon, np.float64)
    is_torch = isinstance(features, torch.Tensor)
    f = features if is_torch else rot.as_float64_tensor(features)
    R_wc = torch.as_tensor(T_wc[:3, :3], dtype=f.dtype, device=f.device)
    o_w = torch.as_tensor(T_wc[:3, 3], dtype=f.dtype, device=f.device)
    rest_pelvis = torch.as_tensor(sk.REST_JOINTS_M[0], dtype=f.dtype, device=f.device)
    root_rot_w = R_wc @ rot.rot6d_to_matrix(f[..., LAYOUT.root_rot6d])  # (T, 3, 3)
    local = rot.rot6d_to_matrix(f[..., LAYOUT.local_rot6d].reshape(f.shape[:-1] + (N_BODY - 1, 6)))
    pelvis_w = f[..., LAYOUT.root_pos] @ R_wc.T + o_w
    pose_aa = torch.cat(
        [
            rot.matrix_to_axis_angle(root_rot_w)[..., None, :],
            rot.matrix_to_axis_angle(local),
            torch.zeros(f.shape[:-1] + (2, 3), dtype=f.dtype, device=f.device),
        ],
        dim=-2,
    )  # (T, 24, 3)
    trans = pelvis_w - rest_pelvis
    if is_torch:
        return pose_aa, trans
    return pose_aa.numpy().astype(np.float32), trans.numpy().astype(np.float32)


def joints_from_features(features) -> np.ndarray | torch.Tensor:
    """(..., T, 205) -> (..., T, 22, 3) the joint positions carried in the features (canonical)."""
    return features[..., LAYOUT.joint_pos].reshape(features.shape[:-1] + (N_BODY, 3))


def joints_from_feature_rotations(features) -> np.ndarray | torch.Tensor:
    """(..., T, 205) -> (..., T, 22, 3) joints by forward kinematics of the rotations and
    the root position (canonical frame; differentiable for tensors)."""
    is_torch = isinstance(features, torch.Tensor)
    f = features if is_torch else rot.as_float64_tensor(features)
    local = rot.rot6d_to_matrix(f[..., LAYOUT.local_rot6d].reshape(f.shape[:-1] + (N_BODY - 1, 6)))
    root = rot.rot6d_to_matrix(f[..., LAYOUT.root_rot6d])[..., None, :, :]
    rest_pelvis = torch.as_tensor(sk.REST_JOINTS_M[0], dtype=f.dtype, device=f.device)
    joints, _ = sk.forward_kinematics(torch.cat([root, local], dim=-3), f[..., LAYOUT.root_pos] - rest_pelvis)
    return joints if is_torch else joints.numpy()


def head_cue(head_pose_canon: np.ndarray) -> np.ndarray:
    """(T, 7) canonical head poses -> (T, 18) auxiliary pose cue: position, 6D
    orientation, and their change from the previous frame (zero at frame 0)."""
    pos = head_pose_canon[:, :3].astype(np.float64)
    r6 = rot.matrix_to_rot6d(rot.quat_wxyz_to_matrix(head_pose_canon[:, 3:].astype(np.float64)))
    cue = np.concatenate([pos, r6], axis=-1)  # (T, 9)
    delta = np.concatenate([np.zeros_like(cue[:1]), np.diff(cue, axis=0)], axis=0)
    return np.concatenate([cue, delta], axis=-1).astype(np.float32)


# ----------------------------------------------------------------------------- normalisation

STATS_FORMAT = "egoprimo-stats-v1"


@dataclass(frozen=True)
class Normalizer:
    """Per-feature mean/std normalisation, statistics computed from a dataset.

    Dimensions whose std is below `min_std` (e.g. nearly constant joints) are
    divided by `min_std` instead, so noise is not blown up.
    """

    mean: np.ndarray  # (D,) float32
    std: np.ndarray  # (D,) float32, already floored at min_std
    count: int  # frames the statistics were computed from
    layout: str = MOTION_FORMAT

    @classmethod
    def from_features(cls, feature_arrays, min_std: float = 1e-2, layout: str = MOTION_FORMAT) -> "Normalizer":
        """Statistics of an iterable of (T_i, D) arrays (streamed, float64 sums)."""
        total, total_sq, count = None, None, 0
        for x in feature_arrays:
            x = np.asarray(x, np.float64).reshape(-1, np.shape(x)[-1])
            total = x.sum(0) if total is None else total + x.sum(0)
            total_sq = (x * x).sum(0) if total_sq is None else total_sq + (x * x).sum(0)
            count += x.shape[0]
        if count < 2:
            raise ValueError(f"normalisation statistics need at least 2 frames, got {count}")
        mean = total / count
        var = np.maximum(total_sq / count - mean * mean, 0.0) * count / (count - 1)
        std = np.maximum(np.sqrt(var), min_std)
        return cls(mean.astype(np.float32), std.astype(np.float32), count, layout)

    def normalize(self, x):
        mean, std = self._like(x)
        return (x - mean) / std

    def denormalize(self, x):
        mean, std = self._like(x)
        return x * std + mean

    def _like(self, x):
        if isinstance(x, torch.Tensor):
            return (torch.as_tensor(self.mean, dtype=x.dtype, device=x.device),
                    torch.as_tensor(self.std, dtype=x.dtype, device=x.device))
        return self.mean, self.std

    def save(self, path: str | Path) -> Path:
        """Write safetensors with the format and layout in its metadata."""
        from safetensors.numpy import save_file

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        save_file(
            {"mean": self.mean, "std": self.std},
            str(path),
            metadata={"format": STATS_FORMAT, "layout": self.layout, "count": str(self.count)},
        )
        return path

    @classmethod
    def load(cls, path: str | Path) -> "Normalizer":
        from safetensors import SafetensorError, safe_open

        path = Path(path)
        if not path.is_file():
            raise StatsFormatError(path, "<file>", "no such file")
        try:
            with safe_open(str(path), framework="numpy") as f:
                meta = f.metadata() or {}
                tensors = {k: f.get_tensor(k) for k in f.keys()}
        except (SafetensorError, OSError, ValueError) as exc:
            raise StatsFormatError(path, "<file>", f"not a readable safetensors file ({exc})") from None
        if meta.get("format") != STATS_FORMAT:
            raise StatsFormatError(path, "format", f"'{meta.get('format')}' is not a statistics format this version reads ({STATS_FORMAT})")
        for key in ("mean", "std"):
            if key not in tensors or tensors[key].ndim != 1:
                raise StatsFormatError(path, key, "missing or not a 1-D array")
        mean, std = tensors["mean"], tensors["std"]
        if mean.shape != std.shape:
            raise StatsFormatError(path, "std", f"shape {std.shape} differs from mean's {mean.shape}")
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(std)) and np.all(std > 0)):
            raise StatsFormatError(path, "std", "statistics must be finite with std > 0")
        return cls(mean.astype(np.float32), std.astype(np.float32), int(meta.get("count", 0)), meta.get("layout", MOTION_FORMAT))
