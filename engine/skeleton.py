"""The SMPL 24-joint skeleton: names, parents, neutral rest offsets, forward kinematics.

No SMPL model file is needed: the rest joint positions below are the SMPL
neutral body's (mean shape, betas = 0), written down once here.

Frames
- The rest offsets live in SMPL's *body* frame: y up, the body facing +z, its
  left along +x. Keeping SMPL's frame means `pose_aa` means exactly what it
  means to SMPL and AMASS (a clip's axis-angles can be fed to an SMPL model).
- The world is z-up, meters, x forward (DESIGN.md). A body standing upright
  facing world +x has global orientation `R_WORLD_BODY_UPRIGHT` (body z -> world
  x, body x -> world y, body y -> world z). AMASS data is already in such a world.
- SMPL's translation quirk is kept: the pelvis sits at `trans + REST_JOINTS_M[0]`
  (the rest pelvis offset is added without rotation), as in the SMPL model, so a
  clip's `trans` is SMPL's `transl`.
"""

from __future__ import annotations

import numpy as np
import torch

from engine import rotations as rot

JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee",
    "spine2", "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot",
    "neck", "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_hand", "right_hand",
)  # the 22 HumanML3D body joints first, then SMPL's two hand joints
PARENTS: tuple[int, ...] = (
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21,
)
NUM_JOINTS = 24
NUM_BODY_JOINTS = 22  # modelled joints; the two hand joints are carried, not modelled
JOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(JOINT_NAMES)}

# Left <-> right joint swap, for mirroring motions.
MIRROR_INDEX: tuple[int, ...] = tuple(
    JOINT_INDEX[n.replace("left_", "@").replace("right_", "left_").replace("@", "right_")]
    for n in JOINT_NAMES
)

# SMPL neutral rest joint positions, meters, SMPL body frame (y up, facing +z).
REST_JOINTS_M = np.array(
    [
        [-0.0018, -0.2233, 0.0282],   # pelvis
        [0.0677, -0.3147, 0.0214],    # left_hip
        [-0.0695, -0.3139, 0.0239],   # right_hip
        [-0.0043, -0.1144, 0.0015],   # spine1
        [0.1020, -0.6899, 0.0169],    # left_knee
        [-0.1078, -0.6964, 0.0150],   # right_knee
        [0.0012, 0.0208, 0.0026],     # spine2
        [0.0884, -1.0879, -0.0268],   # left_ankle
        [-0.0920, -1.0948, -0.0273],  # right_ankle
        [0.0026, 0.0737, 0.0280],     # spine3
        [0.1148, -1.1437, 0.0925],    # left_foot (toes)
        [-0.1174, -1.1430, 0.0961],   # right_foot (toes)
        [-0.0002, 0.2876, -0.0148],   # neck
        [0.0815, 0.1955, -0.0060],    # left_collar
        [-0.0791, 0.1926, -0.0106],   # right_collar
        [0.0050, 0.3526, 0.0365],     # head
        [0.1724, 0.2260, -0.0149],    # left_shoulder
        [-0.1752, 0.2251, -0.0197],   # right_shoulder
        [0.4320, 0.2132, -0.0424],    # left_elbow
        [-0.4289, 0.2118, -0.0411],   # right_elbow
        [0.6813, 0.2222, -0.0435],    # left_wrist
        [-0.6842, 0.2196, -0.0467],   # right_wrist
        [0.7653, 0.2140, -0.0585],    # left_hand
        [-0.7688, 0.2134, -0.0570],   # right_hand
    ],
    dtype=np.float64,
)

# Offset of each joint from its parent in the rest pose (the root's: its rest position).
REST_OFFSETS_M = REST_JOINTS_M - np.where(
    np.array(PARENTS)[:, None] >= 0, REST_JOINTS_M[np.maximum(PARENTS, 0)], 0.0
)

# Global orientation of an upright body facing world +x in the z-up world.
R_WORLD_BODY_UPRIGHT = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])

# Height of the foot joints above the floor when the neutral body stands upright
# (the sole is ~3.6 cm below the toe joint: an estimate of the SMPL neutral mesh).
SOLE_BELOW_TOE_M = 0.036
STANDING_HEIGHT_M: dict[str, float] = {
    "left_ankle": float(REST_JOINTS_M[7, 1] - REST_JOINTS_M[10, 1]) + SOLE_BELOW_TOE_M,
    "right_ankle": float(REST_JOINTS_M[8, 1] - REST_JOINTS_M[11, 1]) + SOLE_BELOW_TOE_M,
    "left_foot": SOLE_BELOW_TOE_M,
    "right_foot": SOLE_BELOW_TOE_M,
}
# Pelvis height above the floor when standing upright (neutral body), meters.
STANDING_PELVIS_HEIGHT_M = float(REST_JOINTS_M[0, 1] - REST_JOINTS_M[10, 1]) + SOLE_BELOW_TOE_M


def forward_kinematics(
    local_rotmats: np.ndarray | torch.Tensor,
    trans: np.ndarray | torch.Tensor,
    rest_joints: np.ndarray | torch.Tensor | None = None,
):
    """Joint positions and global rotations from local rotations.

    local_rotmats: (..., J, 3, 3), J = 24 (or 22: the body joints only),
        joint 0 holds the global orientation (R_world_pelvis).
    trans: (..., 3) SMPL translation, meters.
    rest_joints: (J, 3) rest joint positions in the body frame; default the
        neutral SMPL body.
    Returns (joints (..., J, 3) meters world, global_rotmats (..., J, 3, 3)),
    numpy arrays for numpy input (float64 math), tensors for tensor input
    (differentiable, the input's dtype and device).
    """
    is_numpy = not isinstance(local_rotmats, torch.Tensor)
    if is_numpy:
        out_dtype = np.asarray(local_rotmats).dtype
        local_rotmats = rot.as_float64_tensor(local_rotmats)
        trans = rot.as_float64_tensor(trans)
    n_joints = local_rotmats.shape[-3]
    if n_joints not in (NUM_BODY_JOINTS, NUM_JOINTS) or local_rotmats.shape[-2:] != (3, 3):
        raise ValueError(
            f"forward_kinematics: local_rotmats must be (..., 22 or 24, 3, 3), got {tuple(local_rotmats.shape)}"
        )
    if tuple(trans.shape) != tuple(local_rotmats.shape[:-3]) + (3,):
        raise ValueError(
            f"forward_kinematics: trans must be {tuple(local_rotmats.shape[:-3]) + (3,)}, got {tuple(trans.shape)}"
        )
    rest = REST_JOINTS_M if rest_joints is None else rest_joints
    rest = torch.as_tensor(rest, dtype=local_rotmats.dtype, device=local_rotmats.device)[:n_joints]
    parents = PARENTS[:n_joints]
    offsets = torch.stack([rest[j] - rest[parents[j]] if j else rest[0] for j in range(n_joints)])

    global_rot = [local_rotmats[..., 0, :, :]]
    positions = [trans + offsets[0]]
    for j in range(1, n_joints):
        parent_rot = global_rot[parents[j]]
        global_rot.append(parent_rot @ local_rotmats[..., j, :, :])
        positions.append(positions[parents[j]] + (parent_rot @ offsets[j, :, None])[..., 0])
    joints = torch.stack(positions, dim=-2)  # (..., J, 3)
    global_rotmats = torch.stack(global_rot, dim=-3)  # (..., J, 3, 3)
    if is_numpy:
        dtype = out_dtype if np.issubdtype(out_dtype, np.floating) else np.float64
        return joints.numpy().astype(dtype), global_rotmats.numpy().astype(dtype)
    return joints, global_rotmats


def joints_from_pose(
    pose_aa: np.ndarray | torch.Tensor, trans: np.ndarray | torch.Tensor
) -> np.ndarray | torch.Tensor:
    """(..., 24 or 22, 3) SMPL axis-angle + (..., 3) trans -> (..., J, 3) joint positions, meters."""
    joints, _ = forward_kinematics(rot.axis_angle_to_matrix(pose_aa), trans)
    return joints


def rest_pose_upright(n_frames: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(pose_aa (T, 24, 3), trans (T, 3)) of the neutral body standing upright, facing
    world +x, soles on the floor (z = 0), pelvis above the origin."""
    pose_aa = np.zeros((n_frames, NUM_JOINTS, 3))
    pose_aa[:, 0] = rot.matrix_to_axis_angle(R_WORLD_BODY_UPRIGHT)
    pelvis = np.array([0.0, 0.0, STANDING_PELVIS_HEIGHT_M])
    trans = np.repeat((pelvis - REST_JOINTS_M[0])[None], n_frames, axis=0)
    return pose_aa, trans


def mirror_pose(pose_aa: np.ndarray, trans: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The motion reflected left <-> right across the world's vertical x-z plane (y -> -y):
    (T, 24, 3) axis-angle and (T, 3) translation -> the same, mirrored (a right turn becomes
    a left turn, the right hand's wave the left hand's). Joints are swapped by MIRROR_INDEX;
    a local rotation R becomes M_b R M_b (M_b: the body frame's x -> -x), the pelvis's
    M_w R M_b. Forward kinematics of the result is the reflected skeleton, up to SMPL's rest
    skeleton's asymmetries (up to 1 cm a joint, adding up along a limb)."""
    pose_aa = np.asarray(pose_aa, np.float64)
    trans = np.asarray(trans, np.float64)
    R = rot.axis_angle_to_matrix(pose_aa)[:, list(MIRROR_INDEX)]  # (T, 24, 3, 3), joints swapped
    M_body = np.diag([-1.0, 1.0, 1.0])  # SMPL body frame: x left, y up, z forward
    M_world = np.diag([1.0, -1.0, 1.0])  # world: z up
    mirrored = M_body @ R @ M_body
    mirrored[:, 0] = M_world @ R[:, 0] @ M_body
    pelvis = trans + REST_JOINTS_M[0]
    new_trans = pelvis * np.array([1.0, -1.0, 1.0]) - REST_JOINTS_M[0]
    return rot.matrix_to_axis_angle(mirrored), new_trans
