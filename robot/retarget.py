"""SMPL joints -> Unitree G1 motion with placo's kinematics QP (issue 6).

Each frame, SMPL joint positions (world, z up, m; engine.skeleton order) become
targets for named G1 frames, and one warm-started placo `KinematicsSolver` moves the
robot (free base + 29 joints) toward them, a few QP iterations a frame. The QP is a
sum of named tasks whose weights all sit in `RetargetConfig`:

    task             G1 frame                    target (from SMPL joints)
    pelvis           pelvis                      pelvis, scaled; orientation from the hips and spine
    torso            torso_link (orientation)    collars and spine3 -> neck
    head             head_link (orientation)     neck -> head, torso's left axis
    left/right_knee  *_knee_link                 knee, through the scaled leg
    left/right_foot  *_ankle_roll_link           swing: ankle through the scaled leg, flat, the
                                                 foot's yaw; stance: pinned (below)
    left/right_elbow *_elbow_link                elbow, through the scaled arm
    left/right_wrist *_wrist_yaw_link            wrist, through the scaled arm
    left/right_hand  *_rubber_hand               SMPL hand joint, through the scaled hand
    com              (constraint)                the CoM above the support polygon of the pinned feet
    self_collision   elbow, wrist, hand points   pushed out of the torso and pelvis capsules
    posture          joints                      the `stand` keyframe, lightly (wrists, waist)
    regularization   dq                          small steps

plus joint limits and velocity limits (the URDF's) as hard constraints.

Scaling (`BodyScales`, computed from the SMPL rest skeleton and the G1 at its zero
pose): the pelvis position is scaled by the height ratio (`root`: the G1's standing
pelvis height over SMPL's), its height about the floor, so the floor stays at z = 0, and
its path over the floor about where the motion starts (`anchor_xy`), so the robot
starts where the person does; a walk of 3 m becomes one of 3 m x root.
The trunk is the robot's own: hips and shoulders sit at the G1's offsets, turned by
the pelvis and torso orientations read from SMPL. Limb bones (hip -> knee -> ankle,
shoulder -> elbow -> wrist -> hand) are SMPL's bone vectors scaled by the leg, arm and
hand length ratios, chained from those anchors.

Feet: a foot in contact (engine.motion.foot_contacts on the ankle or toe joint) is
pinned, a hard frame task, where it landed: its xy and yaw at touchdown, flat, the
sole at z = 0 (the ankle frame `sole_height_m` above the sole, from robot.g1.sole_box).
A swing foot follows its scaled target, flat, never lower than that height.

Interactions: `retarget_clip(..., interactions=[(frame, effector, xyz), ...])` blends an
effector's scaled target toward the object position with a raised cosine over
`interaction_window_s` around the frame, reaching it at the frame (a hand pulls its wrist
along, and its elbow half as far; a foot is not pinned while it reaches).

Offline (`retarget_clip`) is the online step (`reset` + `step`) run over a clip.

Self-collision: placo's `add_avoid_self_collisions_constraint` works on the URDF's
collision meshes (hpp-fcl distances, and the neutral pose already collides in 12
pairs), so instead each elbow/wrist/hand point carries a sphere and is kept out of
capsule stand-ins for the torso and pelvis by a soft, one-axis position task along the
separating direction, switched on only when the gap is under the margin.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from engine import motion as mo
from engine import rotations as rot
from engine import skeleton as sk
from engine.errors import EgoPriMoError
from robot import g1
from robot.robot_csv import RobotMotion

MAX_ABS_COORD_M = 10.0  # a joint farther than this from the origin is refused
BONE_LENGTH_RATIO_RANGE = (0.5, 2.0)  # a bone's length over its SMPL rest length must lie within
BONE_LENGTH_SLACK_M = 0.02  # ... give or take this much (short spine bones)
RESET_FOOT_WEIGHT = 1e3  # soft weight of the feet while `reset` converges, before they are pinned hard

L, R = "left", "right"
SIDES = (L, R)
J = sk.JOINT_INDEX

# Body stand-ins for self-collision avoidance: (frame, segment end a, end b (m, frame), radius m).
BODY_CAPSULES: tuple[tuple[str, tuple[float, float, float], tuple[float, float, float], float], ...] = (
    ("torso_link", (0.0, 0.0, 0.08), (0.0, 0.0, 0.26), 0.09),
    ("pelvis", (0.0, -0.06, -0.06), (0.0, 0.06, -0.06), 0.06),
)
# Arm points kept out of them: (frame, sphere radius m).
ARM_SPHERES: tuple[tuple[str, float], ...] = tuple(
    (f"{side}_{link}", 0.03) for side in SIDES for link in ("elbow_link", "wrist_yaw_link", "rubber_hand")
)

# The named tasks' G1 frames.
FRAMES: dict[str, str] = {
    "pelvis": "pelvis", "torso": "torso_link", "head": "head_link",
    **{f"{s}_knee": f"{s}_knee_link" for s in SIDES},
    **{f"{s}_foot": f"{s}_ankle_roll_link" for s in SIDES},
    **{f"{s}_elbow": f"{s}_elbow_link" for s in SIDES},
    **{f"{s}_wrist": f"{s}_wrist_yaw_link" for s in SIDES},
    **{f"{s}_hand": f"{s}_rubber_hand" for s in SIDES},
}
POSITION_KEYPOINTS = tuple(f"{s}_{p}" for p in ("knee", "elbow", "wrist", "hand") for s in SIDES)
INTERACTION_EFFECTORS = tuple(f"{s}_{p}" for p in ("hand", "foot") for s in SIDES)


class RetargetInputError(EgoPriMoError, ValueError):
    """SMPL joints given to the retargeter are unusable (NaN, absurd positions or bone
    lengths, wrong shape); `frame` is the first bad frame's index (None: not one frame's fault)."""

    def __init__(self, message: str, frame: int | None = None):
        self.frame = frame
        super().__init__(message)


class RetargetSolveError(EgoPriMoError, RuntimeError):
    """placo's QP failed at a frame (even without the CoM constraint)."""


# ----------------------------------------------------------------------------- config


@dataclass(frozen=True)
class BodyScales:
    """Robot length over SMPL length, by body part (dimensionless)."""

    root: float  # standing pelvis height: scales the pelvis position about the world origin
    leg: float  # hip -> ankle height: thigh and shin bones
    arm: float  # shoulder -> elbow -> wrist length: upper arm and forearm bones
    hand: float  # wrist -> hand point: the hand bone


@dataclass(frozen=True)
class TaskWeights:
    """Soft-task weights: position (per m^2 of error), orientation (per rad^2)."""

    position: float = 0.0
    orientation: float = 0.0


@dataclass(frozen=True)
class RetargetConfig:
    """Every number of the retargeting QP. Left and right share their weights.

    scales: None computes them from the SMPL rest skeleton and the G1's zero pose
    (`Retargeter.config` holds the resolved values)."""

    scales: BodyScales | None = None
    # trunk
    pelvis: TaskWeights = TaskWeights(position=10.0, orientation=5.0)
    torso: TaskWeights = TaskWeights(orientation=2.0)
    head: TaskWeights = TaskWeights(orientation=0.5)
    # legs (a foot in stance is a hard task, pinned)
    knee: TaskWeights = TaskWeights(position=1.0)
    swing_foot: TaskWeights = TaskWeights(position=20.0, orientation=2.0)
    # arms
    elbow: TaskWeights = TaskWeights(position=2.0)
    wrist: TaskWeights = TaskWeights(position=10.0)
    hand: TaskWeights = TaskWeights(position=5.0)
    interaction: TaskWeights = TaskWeights(position=100.0)  # an effector's weight at its interaction frame
    interaction_window_s: float = 0.4  # the blend toward an object spans this, centred on the frame
    # balance: the CoM over the convex hull of the pinned soles, shrunk by the margin
    com_in_support: bool = True
    com_margin_m: float = 0.01
    # self-collision stand-ins (BODY_CAPSULES, ARM_SPHERES)
    self_collision_weight: float = 500.0  # beats an interaction (100) pulling a hand into the chest
    self_collision_margin_m: float = 0.01
    self_collision_extra_iterations: int = 6  # more QP iterations on a frame whose arm still intersects
    # limits and regularisation
    joint_limits: bool = True
    velocity_limits: bool = True
    posture_weight: float = 1e-3  # toward g1.STAND_JOINT_ANGLES_RAD, per rad^2
    regularization: float = 1e-4
    # solver
    iterations_per_frame: int = 3
    reset_iterations: int = 60

    def __post_init__(self):
        if self.iterations_per_frame < 1 or self.reset_iterations < 1:
            raise ValueError(f"RetargetConfig: iterations_per_frame ({self.iterations_per_frame}) and "
                             f"reset_iterations ({self.reset_iterations}) must be >= 1")
        if self.interaction_window_s <= 0:
            raise ValueError(f"RetargetConfig: interaction_window_s must be > 0, got {self.interaction_window_s}")


@dataclass(frozen=True)
class RobotFrame:
    """One retargeted frame: pelvis pose (world, m, wxyz), joint angles (29,) in
    JOINT_NAMES order (rad), (left, right) foot pinned."""

    root_pos: np.ndarray  # (3,)
    root_quat_wxyz: np.ndarray  # (4,)
    joint_pos: np.ndarray  # (29,)
    contacts: tuple[bool, bool]


# ----------------------------------------------------------------------------- input checks


_PARENTS = np.array(sk.PARENTS)
_REST_BONE_M = np.linalg.norm(sk.REST_OFFSETS_M[1:], axis=-1)  # (23,) bone j (child j+1) rest length


def check_joints(joints: np.ndarray, first_frame: int = 0) -> np.ndarray:
    """(T, 24, 3) float64 copy of `joints`, or RetargetInputError naming the first bad
    frame (`first_frame` + its index): NaN/inf, a joint beyond MAX_ABS_COORD_M, or a
    bone outside BONE_LENGTH_RATIO_RANGE of its rest length (+- BONE_LENGTH_SLACK_M)."""
    joints = np.asarray(joints, np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (sk.NUM_JOINTS, 3) or len(joints) == 0:
        raise RetargetInputError(f"retargeting needs SMPL joints (T, {sk.NUM_JOINTS}, 3) with T >= 1, got "
                                 f"{joints.shape}: use engine.skeleton.joints_from_pose(pose_aa, trans)")
    finite = np.isfinite(joints).all(axis=-1)  # (T, 24)
    if not finite.all():
        t, j = np.argwhere(~finite)[0]
        raise RetargetInputError(f"frame {first_frame + t}: joint {sk.JOINT_NAMES[j]!r} is {joints[t, j]} "
                                 f"(NaN or infinite)", first_frame + int(t))
    far = np.abs(joints).max(axis=-1) > MAX_ABS_COORD_M
    if far.any():
        t, j = np.argwhere(far)[0]
        raise RetargetInputError(f"frame {first_frame + t}: joint {sk.JOINT_NAMES[j]!r} at "
                                 f"{np.round(joints[t, j], 3).tolist()} m is beyond {MAX_ABS_COORD_M} m of the "
                                 f"origin: the joints must be meters, world frame", first_frame + int(t))
    bones = np.linalg.norm(joints[:, 1:] - joints[:, _PARENTS[1:]], axis=-1)  # (T, 23)
    lo, hi = BONE_LENGTH_RATIO_RANGE
    bad = (bones < lo * _REST_BONE_M - BONE_LENGTH_SLACK_M) | (bones > hi * _REST_BONE_M + BONE_LENGTH_SLACK_M)
    if bad.any():
        t, b = np.argwhere(bad)[0]
        child = b + 1
        raise RetargetInputError(
            f"frame {first_frame + t}: bone {sk.JOINT_NAMES[_PARENTS[child]]} -> {sk.JOINT_NAMES[child]} is "
            f"{bones[t, b]:.3f} m, outside {lo}-{hi} x its SMPL rest length {_REST_BONE_M[b]:.3f} m: not an "
            f"SMPL skeleton", first_frame + int(t))
    return joints


# ----------------------------------------------------------------------------- geometry


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(math.sqrt(float(v @ v)), 1e-9)  # not np.linalg.norm: this runs ~50 times a frame


def _cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for two (3,) vectors (np.cross's generality costs ~10 us a call)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _frame_from_left_up(left: np.ndarray, up: np.ndarray) -> np.ndarray:
    """R_world_frame with y along `left`, z along `up` made orthogonal to it, x = y x z."""
    y = _unit(left)
    z = _unit(up - float(up @ y) * y)
    return np.column_stack((_cross3(y, z), y, z))


def _yaw_matrix(yaw_rad: float) -> np.ndarray:
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def yaw_of(R: np.ndarray) -> float:
    return float(np.arctan2(R[1, 0], R[0, 0]))


def _human_frames(joints: np.ndarray) -> dict[str, np.ndarray]:
    """R_world_part of the SMPL pelvis, torso and head, and the feet's yaw (rad), from
    (24, 3) joints (not yet relative to the rest pose)."""
    pelvis = _frame_from_left_up(joints[J["left_hip"]] - joints[J["right_hip"]], joints[J["spine1"]] - joints[0])
    torso = _frame_from_left_up(joints[J["left_collar"]] - joints[J["right_collar"]],
                                joints[J["neck"]] - joints[J["spine3"]])
    head = _frame_from_left_up(torso[:, 1], joints[J["head"]] - joints[J["neck"]])
    frames = {"pelvis": pelvis, "torso": torso, "head": head}
    for side in SIDES:
        d = joints[J[f"{side}_foot"]] - joints[J[f"{side}_ankle"]]
        frames[f"{side}_foot_yaw"] = float(np.arctan2(d[1], d[0]))
    return frames


@lru_cache(maxsize=1)
def _human_rest_frames() -> dict[str, np.ndarray]:
    pose_aa, trans = sk.rest_pose_upright(1)
    return _human_frames(sk.joints_from_pose(pose_aa, trans)[0])


@dataclass(frozen=True)
class G1Geometry:
    """What the targets need of the G1 at its zero pose (pelvis at the origin, identity):
    hip and torso-origin offsets in the pelvis frame, shoulder offsets in the torso
    frame (m), and the ankle frame's height above the lowest point of its sole (m)."""

    hip_in_pelvis: dict[str, np.ndarray]
    torso_in_pelvis: np.ndarray
    shoulder_in_torso: dict[str, np.ndarray]
    sole_height_m: float
    sole_centre_m: tuple[float, float, float]  # sole box in the ankle frame
    sole_half_m: tuple[float, float, float]


def _g1_geometry_and_scales(robot) -> tuple[G1Geometry, BodyScales]:
    """Read the G1's zero pose off a placo RobotWrapper (its state is left at zero)."""
    q = np.zeros_like(robot.state.q)
    q[6] = 1.0  # free base at the origin, identity (quaternion xyzw)
    robot.state.q = q
    robot.update_kinematics()
    pos = {f: robot.get_T_world_frame(f)[:3, 3].copy() for f in robot.frame_names()}
    centre, half = g1.sole_box(g1.g1_mesh_dir() / f"{g1.FOOT_BODIES[0]}.STL")
    sole_height = -(centre[2] - half[2])
    geometry = G1Geometry(
        hip_in_pelvis={s: pos[f"{s}_hip_roll_link"] for s in SIDES},
        torso_in_pelvis=pos["torso_link"],
        shoulder_in_torso={s: pos[f"{s}_shoulder_roll_link"] - pos["torso_link"] for s in SIDES},
        sole_height_m=float(sole_height), sole_centre_m=centre, sole_half_m=half)

    rest = sk.REST_JOINTS_M  # SMPL body frame, y up
    pelvis_height_g1 = -(pos["left_ankle_roll_link"][2] - sole_height)  # pelvis above the floor
    leg_g1 = np.mean([pos[f"{s}_hip_roll_link"][2] - pos[f"{s}_ankle_roll_link"][2] for s in SIDES])
    leg_smpl = np.mean([rest[J[f"{s}_hip"], 1] - rest[J[f"{s}_ankle"], 1] for s in SIDES])

    def length(points, names):
        return np.mean([sum(np.linalg.norm(points(s, b) - points(s, a)) for a, b in itertools.pairwise(names))
                        for s in SIDES])

    arm_g1 = length(lambda s, n: pos[f"{s}_{n}"], ("shoulder_roll_link", "elbow_link", "wrist_yaw_link"))
    arm_smpl = length(lambda s, n: rest[J[f"{s}_{n}"]], ("shoulder", "elbow", "wrist"))
    hand_g1 = length(lambda s, n: pos[f"{s}_{n}"], ("wrist_yaw_link", "rubber_hand"))
    hand_smpl = length(lambda s, n: rest[J[f"{s}_{n}"]], ("wrist", "hand"))
    scales = BodyScales(root=float(pelvis_height_g1 / sk.STANDING_PELVIS_HEIGHT_M), leg=float(leg_g1 / leg_smpl),
                        arm=float(arm_g1 / arm_smpl), hand=float(hand_g1 / hand_smpl))
    return geometry, scales


@dataclass(frozen=True)
class Targets:
    """One frame's scaled targets: positions (m, world) and orientations R_world_frame."""

    positions: dict[str, np.ndarray]
    rotations: dict[str, np.ndarray]


def scaled_targets(joints: np.ndarray, scales: BodyScales, geometry: G1Geometry,
                   anchor_xy: np.ndarray | None = None) -> Targets:
    """(24, 3) SMPL joints (world, z up, m) -> targets of the named G1 frames (module doc).
    anchor_xy: the floor point (m) the pelvis path is scaled about (the retargeter uses
    where the motion started); None: the world origin."""
    rest = _human_rest_frames()
    now = _human_frames(joints)
    # Rotations relative to the upright rest pose: the G1's zero-pose frames are identity.
    rotations = {part: now[part] @ rest[part].T for part in ("pelvis", "torso", "head")}
    for side in SIDES:
        rotations[f"{side}_foot"] = _yaw_matrix(now[f"{side}_foot_yaw"] - rest[f"{side}_foot_yaw"])
    p_pelvis = scales.root * joints[0]
    if anchor_xy is not None:  # scaled about the anchor: it stays put
        p_pelvis[:2] += (1.0 - scales.root) * np.asarray(anchor_xy, np.float64)
    positions = {"pelvis": p_pelvis}
    R_pelvis, R_torso = rotations["pelvis"], rotations["torso"]
    p_torso = p_pelvis + R_pelvis @ geometry.torso_in_pelvis
    for side in SIDES:
        hip = p_pelvis + R_pelvis @ geometry.hip_in_pelvis[side]
        knee = hip + scales.leg * (joints[J[f"{side}_knee"]] - joints[J[f"{side}_hip"]])
        ankle = knee + scales.leg * (joints[J[f"{side}_ankle"]] - joints[J[f"{side}_knee"]])
        # The sole's height above the floor, scaled, sets the ankle's: soles on the floor stay there.
        sole_above_floor = joints[J[f"{side}_ankle"], 2] - sk.STANDING_HEIGHT_M[f"{side}_ankle"]
        ankle[2] = geometry.sole_height_m + max(0.0, scales.leg * sole_above_floor)
        shoulder = p_torso + R_torso @ geometry.shoulder_in_torso[side]
        elbow = shoulder + scales.arm * (joints[J[f"{side}_elbow"]] - joints[J[f"{side}_shoulder"]])
        wrist = elbow + scales.arm * (joints[J[f"{side}_wrist"]] - joints[J[f"{side}_elbow"]])
        hand = wrist + scales.hand * (joints[J[f"{side}_hand"]] - joints[J[f"{side}_wrist"]])
        positions.update({f"{side}_knee": knee, f"{side}_foot": ankle, f"{side}_elbow": elbow,
                          f"{side}_wrist": wrist, f"{side}_hand": hand})
    return Targets(positions, rotations)


def _closest_on_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    s = np.clip(np.dot(p - a, ab) / max(float(np.dot(ab, ab)), 1e-12), 0.0, 1.0)
    return a + s * ab


def _turns_left(o, a, b) -> bool:
    """o -> a -> b turns counter-clockwise (points as (x, y) tuples; plain floats: this runs every control tick)."""
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]) > 0


def convex_hull_ccw(points: np.ndarray) -> np.ndarray:
    """(N, 2) -> (M, 2) convex hull, counter-clockwise (Andrew's monotone chain)."""
    pts = sorted(map(tuple, np.round(points, 12).tolist()))

    def half(seq):
        out = []
        for p in seq:
            while len(out) >= 2 and not _turns_left(out[-2], out[-1], p):
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(reversed(pts))
    return np.array(lower[:-1] + upper[:-1])


# ----------------------------------------------------------------------------- the retargeter


def load_g1_placo():
    """A placo RobotWrapper of the G1 URDF (kinematics and inertias: no meshes)."""
    import placo

    urdf = g1.g1_urdf_path()
    robot = placo.RobotWrapper(str(urdf.parent), placo.Flags.ignore_collisions, g1.g1_urdf_for_placo(urdf))
    names = tuple(robot.joint_names())
    if names != g1.JOINT_NAMES:
        raise g1.G1AssetsNotFoundError(f"{urdf}: placo reads joints {names}, expected JOINT_NAMES")
    return robot


class Retargeter:
    """SMPL joints -> G1 frames with one warm-started placo KinematicsSolver.

        rt = Retargeter(RetargetConfig())
        motion = rt.retarget_clip(joints, fps=30.0)              # offline
        rt.reset(joints[0]); frame = rt.step(joints[1], (True, True))  # online
    """

    def __init__(self, config: RetargetConfig = RetargetConfig(), fps: float = 30.0):
        import placo

        self._placo = placo
        self.robot = load_g1_placo()
        self.geometry, scales = _g1_geometry_and_scales(self.robot)
        self.config = config if config.scales is not None else dataclasses.replace(config, scales=scales)
        self._q_joint_index = np.array([self.robot.get_joint_offset(n) for n in g1.JOINT_NAMES])
        self._limits = np.array([self.robot.get_joint_limits(n) for n in g1.JOINT_NAMES])  # (29, 2)
        self._build_solver()
        self.set_fps(fps)
        self._pins: dict[str, np.ndarray | None] = {s: None for s in SIDES}  # T_world_ankle while in stance
        self._started = False
        self.anchor_xy = np.zeros(2)  # set by reset: the first pelvis xy, m

    # -- the QP, built once from named tasks
    def _build_solver(self) -> None:
        placo, c = self._placo, self.config
        solver = placo.KinematicsSolver(self.robot)
        solver.mask_fbase(False)
        solver.enable_joint_limits(c.joint_limits)
        solver.enable_velocity_limits(c.velocity_limits)
        eye = np.eye(4)
        self.tasks: dict[str, object] = {}
        self.tasks["pelvis"] = solver.add_frame_task(FRAMES["pelvis"], eye)
        self.tasks["pelvis"].configure("pelvis", "soft", c.pelvis.position, c.pelvis.orientation)
        for name in ("torso", "head"):
            self.tasks[name] = solver.add_orientation_task(FRAMES[name], np.eye(3))
            self.tasks[name].configure(name, "soft", getattr(c, name).orientation)
        for name in POSITION_KEYPOINTS:
            self.tasks[name] = solver.add_position_task(FRAMES[name], np.zeros(3))
            self.tasks[name].configure(name, "soft", self._keypoint_weights(name).position)
        for side in SIDES:
            self.tasks[f"{side}_foot"] = solver.add_frame_task(FRAMES[f"{side}_foot"], eye)
        # The CoM constraint is in the QP only while a foot is pinned (placo frees a
        # removed constraint: it is made anew each time; a zero-weight soft one is not inert).
        self.com = None
        self.collision_tasks = []
        for point_frame, point_radius in ARM_SPHERES:
            for body in BODY_CAPSULES:
                task = solver.add_position_task(point_frame, np.zeros(3))
                task.mask.set_axises("x", "custom")
                task.configure(f"self_collision:{point_frame}:{body[0]}", "soft", 0.0)
                self.collision_tasks.append((task, point_frame, point_radius, body))
        point_frames = tuple(dict.fromkeys(t[1] for t in self.collision_tasks))
        body_frames = tuple(dict.fromkeys(t[3][0] for t in self.collision_tasks))
        self._collision_geometry = {  # the pairs as arrays, for _update_self_collision
            "point_frames": point_frames, "body_frames": body_frames,
            "point_of_pair": np.array([point_frames.index(t[1]) for t in self.collision_tasks]),
            "body_of_pair": np.array([body_frames.index(t[3][0]) for t in self.collision_tasks]),
            "a": np.array([t[3][1] for t in self.collision_tasks], np.float64),
            "b": np.array([t[3][2] for t in self.collision_tasks], np.float64),
            "radii": np.array([t[2] + t[3][3] for t in self.collision_tasks], np.float64),
        }
        self._collision_active = np.zeros(len(self.collision_tasks), bool)
        self.posture = solver.add_joints_task()
        self.posture.set_joints({n: g1.STAND_JOINT_ANGLES_RAD.get(n, 0.0) for n in g1.JOINT_NAMES})
        self.posture.configure("posture", "soft", c.posture_weight)
        solver.add_regularization_task(c.regularization)
        self.solver = solver

    def _keypoint_weights(self, name: str) -> TaskWeights:
        return getattr(self.config, name.split("_", 1)[1])

    def set_fps(self, fps: float) -> None:
        """The frame rate `step` is called at (velocity limits act over 1/fps per frame)."""
        if not (np.isfinite(fps) and fps > 0):
            raise RetargetInputError(f"fps must be a positive number, got {fps}")
        self.fps = float(fps)
        self.solver.dt = 1.0 / (self.fps * self.config.iterations_per_frame)

    # -- state
    def _q(self) -> np.ndarray:
        return self.robot.state.q

    def _T(self, frame: str) -> np.ndarray:
        return self.robot.get_T_world_frame(frame)

    def current_frame(self) -> RobotFrame:
        q = self._q()
        return RobotFrame(root_pos=q[0:3].copy(), root_quat_wxyz=q[[6, 3, 4, 5]].copy(),
                          joint_pos=q[self._q_joint_index].copy(),
                          contacts=tuple(self._pins[s] is not None for s in SIDES))

    def _pin_at(self, xy: np.ndarray, yaw: float) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = _yaw_matrix(yaw)
        T[:2, 3] = xy
        T[2, 3] = self.geometry.sole_height_m
        return T

    # -- one frame's tasks
    def _set_targets(self, joints_t: np.ndarray, contacts: Sequence[bool],
                     effector_targets: Mapping[str, tuple[np.ndarray, float]], pin_to_targets: bool) -> None:
        c = self.config
        targets = scaled_targets(joints_t, c.scales, self.geometry, self.anchor_xy)
        positions = dict(targets.positions)
        weights = {name: self._keypoint_weights(name).position for name in POSITION_KEYPOINTS}
        weights.update({f"{s}_foot": c.swing_foot.position for s in SIDES})
        for effector, (xyz, blend) in effector_targets.items():
            if effector not in INTERACTION_EFFECTORS:
                raise RetargetInputError(f"interaction effector {effector!r} is not one of {INTERACTION_EFFECTORS}")
            offset = blend * (np.asarray(xyz, np.float64) - positions[effector])
            positions[effector] = positions[effector] + offset
            if effector.endswith("_hand"):  # the wrist comes along, the elbow half way
                side = effector.removesuffix("_hand")
                positions[f"{side}_wrist"] = positions[f"{side}_wrist"] + offset
                positions[f"{side}_elbow"] = positions[f"{side}_elbow"] + 0.5 * offset
            weights[effector] += blend * (c.interaction.position - weights[effector])

        T = np.eye(4)
        T[:3, :3], T[:3, 3] = targets.rotations["pelvis"], positions["pelvis"]
        self.tasks["pelvis"].T_world_frame = T
        for name in ("torso", "head"):
            self.tasks[name].R_world_frame = targets.rotations[name]
        for name in POSITION_KEYPOINTS:
            self.tasks[name].target_world = positions[name]
            self.tasks[name].configure(name, "soft", weights[name])

        for side, in_contact in zip(SIDES, contacts):
            name = f"{side}_foot"
            task = self.tasks[name]
            in_contact = bool(in_contact) and name not in effector_targets
            if not in_contact:
                self._pins[side] = None
                T = np.eye(4)
                T[:3, :3] = targets.rotations[name]
                T[:3, 3] = positions[name]
                T[2, 3] = max(T[2, 3], self.geometry.sole_height_m)  # never below the floor
                task.T_world_frame = T
                task.configure(name, "soft", weights[name], c.swing_foot.orientation)
                continue
            if self._pins[side] is None:  # touchdown: pin where the foot is (flat, on the floor)
                if pin_to_targets:
                    self._pins[side] = self._pin_at(positions[name][:2], yaw_of(targets.rotations[name]))
                else:
                    T_now = self._T(FRAMES[name])
                    self._pins[side] = self._pin_at(T_now[:2, 3], yaw_of(T_now[:3, :3]))
            task.T_world_frame = self._pins[side]
            task.configure(name, "hard", 1.0, 1.0)
        self._update_com_polygon()

    def _update_com_polygon(self) -> None:
        pins = [T for T in self._pins.values() if T is not None]
        if not (self.config.com_in_support and pins):
            self._set_com_in_qp(False)
            return
        centre, half = np.array(self.geometry.sole_centre_m), np.array(self.geometry.sole_half_m)
        corners = np.array([[sx, sy] for sx in (-1, 1) for sy in (-1, 1)]) * half[:2] + centre[:2]  # (4, 2)
        points = np.concatenate([corners @ T[:2, :2].T + T[:2, 3] for T in pins])
        polygon = [p for p in convex_hull_ccw(points)]
        if self.com is None:
            self.com = self.solver.add_com_polygon_constraint(polygon, self.config.com_margin_m)
            self.com.configure("com", "hard", 1.0)
        else:
            self.com.polygon = polygon

    def _set_com_in_qp(self, active: bool) -> None:
        """Only switches off (the constraint is made by _update_com_polygon)."""
        if not active and self.com is not None:
            self.solver.remove_constraint(self.com)
            self.com = None

    def _update_self_collision(self) -> float:
        """Aim each arm point within the margin of a body capsule out of it; returns the
        smallest gap (m, negative: intersecting). All pairs at once (numpy); only the pairs
        that switch on or stay on touch their placo task."""
        c = self.config
        g = self._collision_geometry
        points = np.array([self._T(frame)[:3, 3] for frame in g["point_frames"]])[g["point_of_pair"]]  # (P, 3)
        T_bodies = np.array([self._T(frame) for frame in g["body_frames"]])[g["body_of_pair"]]  # (P, 4, 4)
        R, o = T_bodies[:, :3, :3], T_bodies[:, :3, 3]
        a_w = np.einsum("pij,pj->pi", R, g["a"]) + o
        b_w = np.einsum("pij,pj->pi", R, g["b"]) + o
        ab = b_w - a_w
        s = np.clip(np.einsum("pi,pi->p", points - a_w, ab) / np.maximum(np.einsum("pi,pi->p", ab, ab), 1e-12), 0, 1)
        closest = a_w + s[:, None] * ab
        away = points - closest
        distance = np.linalg.norm(away, axis=1)  # (P,)
        gaps = distance - g["radii"]
        active = distance < g["radii"] + c.self_collision_margin_m
        for k in np.nonzero(active | self._collision_active)[0]:
            task = self.collision_tasks[k][0]
            if not active[k]:
                task.configure(task.name, "soft", 0.0)
                continue
            n = away[k] / distance[k] if distance[k] > 1e-6 else R[k][:, 0]
            task.mask.R_custom_world = _frame_from_left_up(_cross3(n, np.array([0.0, 0.0, 1.0])) if abs(n[2]) < 0.99
                                                           else np.array([0.0, 1.0, 0.0]), n)[:, [2, 0, 1]].T
            task.target_world = closest[k] + n * (g["radii"][k] + c.self_collision_margin_m)
            task.configure(task.name, "soft", c.self_collision_weight)
        self._collision_active = active
        return float(gaps.min())

    def _solve(self, iterations: int, frame_index: int | None) -> None:
        """`iterations` QP iterations, and up to config.self_collision_extra_iterations more
        while an arm point is inside a body capsule (a hand pulled fast into the chest)."""
        for i in range(iterations + self.config.self_collision_extra_iterations):
            gap = self._update_self_collision()
            if i >= iterations and gap >= 0.0:
                break
            try:
                self.solver.solve(True)
            except Exception as error:  # placo raises a QPError (RuntimeError) when infeasible
                if self.com is None:
                    raise RetargetSolveError(f"frame {frame_index}: placo's QP failed ({error})") from error
                self._set_com_in_qp(False)  # the CoM constraint is what usually conflicts
                try:
                    self.solver.solve(True)
                except Exception as error2:
                    raise RetargetSolveError(f"frame {frame_index}: placo's QP failed even without the CoM "
                                             f"constraint ({error2})") from error2
            self.robot.update_kinematics()

    # -- the online API
    def reset(self, joints_0: np.ndarray, contacts: Sequence[bool] = (True, True)) -> RobotFrame:
        """Start a motion at (24, 3) SMPL joints: the G1 in its stand pose at the scaled
        pelvis pose (the path is scaled about this first pelvis position, `anchor_xy`, so the
        robot starts where the person does and stays near the objects they use), then solved to convergence (no velocity limits); feet in contact
        are pinned at their scaled targets."""
        joints_0 = check_joints(np.asarray(joints_0)[None])[0]
        self.anchor_xy = joints_0[0, :2].copy()  # the robot starts where the person does
        targets = scaled_targets(joints_0, self.config.scales, self.geometry, self.anchor_xy)
        q = np.zeros_like(self.robot.state.q)
        q[:3] = targets.positions["pelvis"]
        q[3:7] = rot.matrix_to_quat_wxyz(targets.rotations["pelvis"])[[1, 2, 3, 0]]  # xyzw
        for name, angle in g1.STAND_JOINT_ANGLES_RAD.items():
            q[self.robot.get_joint_offset(name)] = angle
        self.robot.state.q = q
        self.robot.state.qd = np.zeros_like(self.robot.state.qd)
        self.robot.update_kinematics()
        self._pins = {s: None for s in SIDES}
        self.solver.enable_velocity_limits(False)
        self._set_targets(joints_0, contacts, {}, pin_to_targets=True)
        # From the stand pose, hard foot equalities can fight the joint limits: converge
        # with stiff soft feet and no CoM constraint first, then make them hard.
        for side in SIDES:
            if self._pins[side] is not None:
                self.tasks[f"{side}_foot"].configure(f"{side}_foot", "soft", RESET_FOOT_WEIGHT, RESET_FOOT_WEIGHT)
        self._set_com_in_qp(False)
        try:
            self._solve(self.config.reset_iterations, 0)
            self._set_targets(joints_0, contacts, {}, pin_to_targets=True)
            self._solve(self.config.iterations_per_frame, 0)
        finally:
            self.solver.enable_velocity_limits(self.config.velocity_limits)
        self._started = True
        return self.current_frame()

    def step(self, joints_t: np.ndarray, contacts: Sequence[bool],
             effector_targets: Mapping[str, tuple[np.ndarray, float]] | None = None,
             frame_index: int | None = None) -> RobotFrame:
        """One frame: (24, 3) SMPL joints, (left, right) foot contacts, and optionally
        {effector: (xyz, blend 0..1)} interaction targets -> the G1's pose, warm-started
        from the previous frame's (`iterations_per_frame` QP iterations)."""
        if not self._started:
            raise RetargetInputError("Retargeter.step before reset: call reset(first joints) first")
        joints_t = check_joints(np.asarray(joints_t)[None], 0 if frame_index is None else frame_index)[0]
        self._set_targets(joints_t, contacts, effector_targets or {}, pin_to_targets=False)
        self._solve(self.config.iterations_per_frame, frame_index)
        return self.current_frame()

    # -- the offline API
    def retarget_clip(self, joints: np.ndarray, fps: float,
                      interactions: Sequence[tuple[int, str, Sequence[float]]] = (),
                      contacts: np.ndarray | None = None, progress: bool = False) -> RobotMotion:
        """(T, 24, 3) SMPL joints at `fps` -> RobotMotion, by reset + step over the clip.

        interactions: (frame, effector in INTERACTION_EFFECTORS, xyz m world): the effector
        reaches xyz at that frame, blended in and out over `interaction_window_s`.
        contacts: (T, 2) (left, right) foot contacts; default from the SMPL feet
        (engine.motion.foot_contacts: the ankle or the toe joint)."""
        joints = check_joints(joints)
        n = len(joints)
        self.set_fps(fps)
        if contacts is None:
            c4 = mo.foot_contacts(joints, fps) > 0.5  # (T, 4) L ankle, R ankle, L toe, R toe
            contacts = np.stack([c4[:, 0] | c4[:, 2], c4[:, 1] | c4[:, 3]], axis=1)
        contacts = np.asarray(contacts, bool)
        if contacts.shape != (n, 2):
            raise RetargetInputError(f"contacts must be ({n}, 2) (left, right), got {contacts.shape}")
        blends = self.interaction_blends(n, interactions)
        frames = [self.reset(joints[0], contacts[0])]
        steps = range(1, n)
        if progress:
            from tqdm import tqdm

            steps = tqdm(steps, desc="retarget", unit="frame")
        for t in steps:
            frames.append(self.step(joints[t], contacts[t], blends[t], frame_index=t))
        return RobotMotion(fps=float(fps), root_pos=np.stack([f.root_pos for f in frames]),
                           root_quat_wxyz=np.stack([f.root_quat_wxyz for f in frames]),
                           joint_pos=np.stack([f.joint_pos for f in frames]),
                           contacts=np.array([f.contacts for f in frames], bool))

    def interaction_blends(self, n_frames: int, interactions) -> list[dict[str, tuple[np.ndarray, float]]]:
        """Per frame {effector: (xyz, blend)}: a raised cosine, 1 at the interaction's frame,
        0 beyond half of `interaction_window_s` from it (the nearest interaction wins)."""
        half = max(1.0, 0.5 * self.config.interaction_window_s * self.fps)  # frames
        blends: list[dict[str, tuple[np.ndarray, float]]] = [{} for _ in range(n_frames)]
        for frame, effector, xyz in interactions:
            xyz = np.asarray(xyz, np.float64)
            if effector not in INTERACTION_EFFECTORS:
                raise RetargetInputError(f"interaction at frame {frame}: effector {effector!r} is not one of "
                                         f"{INTERACTION_EFFECTORS}", frame)
            if not (0 <= frame < n_frames) or xyz.shape != (3,) or not np.isfinite(xyz).all():
                raise RetargetInputError(f"interaction at frame {frame} ({effector}): needs 0 <= frame < "
                                         f"{n_frames} and a finite xyz (3,), got {xyz}", frame)
            for t in range(max(0, int(np.ceil(frame - half))), min(n_frames, int(frame + half) + 1)):
                w = 0.5 * (1.0 + np.cos(np.pi * min(1.0, abs(t - frame) / half)))
                if w > blends[t].get(effector, (None, 0.0))[1]:
                    blends[t][effector] = (xyz, float(w))
        return blends
