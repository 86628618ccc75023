"""Where an SMPL body touches a scene object, as retargeting interactions.

A clip (synthetic, generated or imported) stores its scene objects but not which
body part touches which object when; `contact_interactions` finds it from the
joints: an effector touches an object when one of its SMPL joints comes within
CONTACT_DISTANCE_M of the object's surface, and the moment of contact is the
closest approach of each such episode. The retargeter then makes the robot's
effector reach, at that frame, the world point where the human's was
(`Retargeter.retarget_clip(..., interactions=...)`), so scaling the body does not
make a kick miss the ball or a hand miss the table.

Hands may touch any object; feet only balls (a foot that stands next to a box is
standing, not kicking, and must stay pinned).

    interactions = contact_interactions(joints, clip.scene, fps)   # [(frame, "right_foot", xyz), ...]
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from engine import rotations as rot
from engine import skeleton as sk
from engine.data.clip import SceneObject

CONTACT_DISTANCE_M = 0.08  # joint centre to object surface: joints sit inside the body, ~3-5 cm under the skin
# retargeting effector -> (SMPL joints that can touch, the SMPL joint whose position the robot's effector takes)
EFFECTOR_JOINTS: dict[str, tuple[tuple[str, ...], str]] = {
    "left_hand": (("left_wrist", "left_hand"), "left_hand"),
    "right_hand": (("right_wrist", "right_hand"), "right_hand"),
    "left_foot": (("left_ankle", "left_foot"), "left_ankle"),
    "right_foot": (("right_ankle", "right_foot"), "right_ankle"),
}
FOOT_OBJECT_KINDS = ("ball",)
EPISODE_GAP_S = 0.5  # touches of one object by one effector closer in time than this are one contact


def surface_distance_m(points: np.ndarray, obj: SceneObject) -> np.ndarray:
    """(..., 3) world points -> (...) distance to the object's surface (0 inside).
    A ball is a sphere of diameter size[0]; every other object its oriented box."""
    points = np.asarray(points, np.float64)
    centre = np.asarray(obj.pos, np.float64)
    if obj.kind == "ball":
        return np.maximum(np.linalg.norm(points - centre, axis=-1) - 0.5 * float(obj.size[0]), 0.0)
    R = rot.quat_wxyz_to_matrix(np.asarray(obj.quat_wxyz, np.float64))  # world <- object
    local = (points - centre) @ R  # (..., 3) in the object's frame
    outside = np.maximum(np.abs(local) - 0.5 * np.asarray(obj.size, np.float64), 0.0)
    return np.linalg.norm(outside, axis=-1)


def _episodes(touching: np.ndarray, max_gap: int) -> list[tuple[int, int]]:
    """[start, stop) runs of True in a (T,) bool array, runs less than max_gap frames apart merged."""
    edges = np.diff(np.concatenate([[0], touching.astype(np.int8), [0]]))
    runs = list(zip(np.nonzero(edges == 1)[0].tolist(), np.nonzero(edges == -1)[0].tolist()))
    merged: list[tuple[int, int]] = []
    for start, stop in runs:
        if merged and start - merged[-1][1] < max_gap:
            merged[-1] = (merged[-1][0], stop)
        else:
            merged.append((start, stop))
    return merged


def contact_interactions(joints: np.ndarray, objects: Sequence[SceneObject], fps: float = 30.0,
                         contact_distance_m: float = CONTACT_DISTANCE_M) -> list[tuple[int, str, np.ndarray]]:
    """(T, 24, 3) SMPL joints (world, z up, m) and the scene's objects -> interactions
    [(frame, effector, xyz (3,) world m)] sorted by frame: one per contact episode of an
    effector with an object (touches under EPISODE_GAP_S apart are one), at its closest approach, xyz the effector's SMPL joint there."""
    joints = np.asarray(joints, np.float64)
    out = []
    for effector, (touching_joints, placed_joint) in EFFECTOR_JOINTS.items():
        idx = [sk.JOINT_INDEX[name] for name in touching_joints]
        for obj in objects:
            if effector.endswith("_foot") and obj.kind not in FOOT_OBJECT_KINDS:
                continue
            distance = surface_distance_m(joints[:, idx], obj).min(axis=1)  # (T,)
            for start, stop in _episodes(distance < contact_distance_m, max(1, round(EPISODE_GAP_S * fps))):
                frame = start + int(np.argmin(distance[start:stop]))
                out.append((frame, effector, joints[frame, sk.JOINT_INDEX[placed_joint]].copy()))
    return sorted(out, key=lambda x: (x[0], x[1]))
