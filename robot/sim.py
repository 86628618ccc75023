"""The G1 in simulation behind a small `Robot` interface (observe / act / reset).

`Robot` is what a controller talks to; `SimulatedG1` implements it with MuJoCo
(robot.g1.build_g1_model) so a real G1 could later stand behind the same interface.
Torques are N m in JOINT_NAMES order; state is world frame, z up, quaternions wxyz.

    robot = SimulatedG1(scene, realtime=False)
    robot.reset()                                   # the `stand` keyframe
    for _ in range(1000):                           # 2 s
        robot.act(robot.pd_torques(robot.stand_joint_pos_rad))
        robot.step()                                # one 2 ms physics step
    frame = robot.render_head_camera(128, 128)      # (128, 128, 3) uint8
    poses = robot.object_poses()                    # {"obj3_ball": (7,) position m + quat wxyz, ...}
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from engine import rotations as rot
from engine.errors import EgoPriMoError
from engine.scene import Scene, import_mujoco
from robot import g1

N_JOINTS = len(g1.JOINT_NAMES)
MAX_PACING_LAG_S = 0.25  # further behind the wall clock than this, real-time pacing stops catching up


class TorqueCommandError(EgoPriMoError, ValueError):
    """A torque command was refused (wrong shape or a non-finite value); the motors keep
    the previous command."""


def cull_meshes_outside_view(scene, cam_pos_m: np.ndarray, R_world_cam: np.ndarray, fovy_deg: float,
                             aspect: float) -> int:
    """Drop from a MuJoCo scene (mjvScene, after update_scene) the mesh geoms whose bounding
    sphere lies wholly outside the camera's view, so they cost no rasterising; the pixels
    are the same. The G1's 290k mesh triangles are most of a head-camera render on the
    CPU (llvmpipe) though the camera sees few of them. R_world_cam: MuJoCo's camera axes
    (x right, y up, looking along -z); aspect: width / height. Returns how many were dropped."""
    mj = import_mujoco()
    tan_y = np.tan(np.deg2rad(fovy_deg) / 2)
    half_tans = (tan_y * aspect, tan_y)  # x, y
    cos_half = [1.0 / np.sqrt(1.0 + t * t) for t in half_tans]
    dropped = 0
    for geom in scene.geoms[: scene.ngeom]:
        if geom.type != mj.mjtGeom.mjGEOM_MESH:
            continue
        x, y, z_back = R_world_cam.T @ (np.asarray(geom.pos) - cam_pos_m)
        depth, radius = -z_back, geom.modelrbound
        # outside a side plane: (|x| - depth tan(h)) cos(h) > radius; behind the camera: depth < -radius
        if depth < -radius or any((abs(v) - depth * t) * c > radius for v, t, c in zip((x, y), half_tans, cos_half)):
            geom.type = mj.mjtGeom.mjGEOM_NONE
            dropped += 1
    return dropped


@dataclass(frozen=True)
class RobotState:
    """What the robot reports. World frame; arrays in JOINT_NAMES order.

    base_*: the pelvis (position m, quat wxyz, linear velocity m/s and angular
    velocity rad/s, both in the world frame). foot_contact: (left, right) soles touch
    something."""

    time_s: float
    base_pos_m: np.ndarray  # (3,)
    base_quat_wxyz: np.ndarray  # (4,)
    base_lin_vel_m_s: np.ndarray  # (3,)
    base_ang_vel_rad_s: np.ndarray  # (3,)
    joint_pos_rad: np.ndarray  # (29,)
    joint_vel_rad_s: np.ndarray  # (29,)
    foot_contact: tuple[bool, bool]


@runtime_checkable
class Robot(Protocol):
    """A G1, simulated or real: report the state, take joint torques, go to the start pose."""

    def observe(self) -> RobotState:
        """The current state."""
        ...

    def act(self, torques_nm: np.ndarray) -> None:
        """Command (29,) joint torques (N m, JOINT_NAMES order), clipped to the effort limits."""
        ...

    def reset(self) -> None:
        """Go to the standing pose."""
        ...


@dataclass(frozen=True)
class PDGains:
    """Joint PD gains by body part (Unitree's MuJoCo deploy config, REFERENCES.md):
    kp N m/rad, kd N m s/rad. Legs: hip pitch, roll, yaw, knee, ankle pitch, roll (each
    leg); waist: yaw, roll, pitch; arms: shoulder pitch, roll, yaw, elbow, wrist roll,
    pitch, yaw (each arm)."""

    leg_kp: tuple[float, ...] = (100.0, 100.0, 100.0, 150.0, 40.0, 40.0)
    leg_kd: tuple[float, ...] = (2.0, 2.0, 2.0, 4.0, 2.0, 2.0)
    waist_kp: tuple[float, ...] = (150.0, 150.0, 150.0)
    waist_kd: tuple[float, ...] = (3.0, 3.0, 3.0)
    arm_kp: tuple[float, ...] = (100.0, 100.0, 50.0, 50.0, 20.0, 20.0, 20.0)
    arm_kd: tuple[float, ...] = (2.0, 2.0, 2.0, 2.0, 1.0, 1.0, 1.0)

    def __post_init__(self):
        for part, n in (("leg", 6), ("waist", 3), ("arm", 7)):
            for gain in ("kp", "kd"):
                values = getattr(self, f"{part}_{gain}")
                if len(values) != n or not all(np.isfinite(v) and v >= 0 for v in values):
                    raise ValueError(f"PDGains.{part}_{gain} must be {n} non-negative numbers, got {values!r}")

    def kp(self) -> np.ndarray:
        """(29,) kp in JOINT_NAMES order."""
        return np.array([*self.leg_kp, *self.leg_kp, *self.waist_kp, *self.arm_kp, *self.arm_kp])

    def kd(self) -> np.ndarray:
        """(29,) kd in JOINT_NAMES order."""
        return np.array([*self.leg_kd, *self.leg_kd, *self.waist_kd, *self.arm_kd, *self.arm_kd])


class SimulatedG1(Robot):
    """The G1 in MuJoCo: 2 ms steps, torque motors, the head camera, the scene's objects.

    scene: the world (engine.scene.Scene, e.g. robot.world.resolve_scene("default");
    default an empty room; balls and boxes are free bodies unless the scene says). realtime: `step`
    sleeps so simulated time keeps pace with the wall clock (`real_time_factor`
    says how well). gains: the PD gains `pd_torques` uses by default. Holds GL
    contexts once it has rendered: `close()` it, or use it as a context manager."""

    def __init__(self, scene: Scene | None = None, realtime: bool = True, gains: PDGains | None = None,
                 offscreen_size: tuple[int, int] = (640, 480)):
        self._mujoco = mj = import_mujoco()
        self.scene = scene or Scene()
        self.realtime = bool(realtime)
        self.gains = gains or PDGains()
        self.model = g1.build_g1_model(self.scene, offscreen_size=offscreen_size)
        self.data = mj.MjData(self.model)
        self._key = mj.mj_name2id(self.model, mj.mjtObj.mjOBJ_KEY, g1.STAND_KEYFRAME)
        self._qpos_idx = g1.joint_qpos_indices(self.model)
        self._dof_idx = g1.joint_dof_indices(self.model)
        self._ctrl_idx = g1.actuator_indices(self.model)
        self._foot_geoms = g1.foot_geom_ids(self.model)
        base = mj.mj_name2id(self.model, mj.mjtObj.mjOBJ_JOINT, g1.BASE_JOINT)
        self._base_qpos = int(self.model.jnt_qposadr[base])
        self._base_dof = int(self.model.jnt_dofadr[base])
        self._base_body = mj.mj_name2id(self.model, mj.mjtObj.mjOBJ_BODY, g1.BASE_BODY)
        self._head_camera = mj.mj_name2id(self.model, mj.mjtObj.mjOBJ_CAMERA, g1.HEAD_CAMERA)
        self.object_names, self._object_bodies, self._object_qpos = g1.scene_object_indices(self.model, self.scene)
        self._free_objects = np.flatnonzero(self._object_qpos >= 0)
        self.torque_limits_nm = self.model.actuator_ctrlrange[self._ctrl_idx, 1].copy()  # (29,)
        self.stand_joint_pos_rad = self.model.key_qpos[self._key, self._qpos_idx].copy()  # (29,)
        self._renderers: dict[tuple[int, int], object] = {}
        self.reset()

    # -- the Robot interface

    def reset(self) -> None:
        """The `stand` keyframe: pose, zero velocities, zero torques, time 0; the scene's
        objects back where the scene puts them, at rest."""
        self._mujoco.mj_resetDataKeyframe(self.model, self.data, self._key)
        self._mujoco.mj_forward(self.model, self.data)
        self._restart_clock()

    def observe(self) -> RobotState:
        d = self.data
        R_world_base = d.xmat[self._base_body].reshape(3, 3)
        base_qvel = d.qvel[self._base_dof:self._base_dof + 6]  # free joint: world linear, body-frame angular
        return RobotState(
            time_s=float(d.time),
            base_pos_m=d.qpos[self._base_qpos:self._base_qpos + 3].copy(),
            base_quat_wxyz=d.qpos[self._base_qpos + 3:self._base_qpos + 7].copy(),
            base_lin_vel_m_s=base_qvel[:3].copy(),
            base_ang_vel_rad_s=R_world_base @ base_qvel[3:],
            joint_pos_rad=d.qpos[self._qpos_idx].copy(),
            joint_vel_rad_s=d.qvel[self._dof_idx].copy(),
            foot_contact=self.foot_contacts(),
        )

    def act(self, torques_nm: np.ndarray) -> None:
        """Command (29,) joint torques (N m, JOINT_NAMES order), clipped to +-the URDF's
        effort limits. A wrong shape or a non-finite value raises TorqueCommandError
        and leaves the previous command in place."""
        tau = np.asarray(torques_nm, dtype=float)
        if tau.shape != (N_JOINTS,):
            raise TorqueCommandError(f"act() takes ({N_JOINTS},) torques in N m (robot.g1.JOINT_NAMES order), "
                                     f"got shape {tau.shape}; the motors keep the previous command")
        bad = np.flatnonzero(~np.isfinite(tau))
        if bad.size:
            names = ", ".join(f"{g1.JOINT_NAMES[i]} (index {i}) = {tau[i]}" for i in bad)
            raise TorqueCommandError(f"act() refused non-finite torques: {names}; the motors keep the "
                                     "previous command")
        self.data.ctrl[self._ctrl_idx] = np.clip(tau, -self.torque_limits_nm, self.torque_limits_nm)

    # -- simulation

    @property
    def timestep_s(self) -> float:
        return float(self.model.opt.timestep)

    @property
    def time_s(self) -> float:
        return float(self.data.time)

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall-clock second since the last reset (nan before any step)."""
        wall = time.perf_counter() - self._wall_start
        sim = self.data.time - self._sim_start
        return float(sim / wall) if sim > 0 and wall > 0 else float("nan")

    def step(self, n: int = 1) -> None:
        """Advance n physics steps (2 ms each) with the current torques; with `realtime`,
        then sleep until the wall clock catches up (when more than MAX_PACING_LAG_S
        behind, pacing gives up the lost time instead of running fast)."""
        for _ in range(int(n)):
            self._mujoco.mj_step(self.model, self.data)
        if self.realtime:
            ahead_s = (self.data.time - self._pace_sim) - (time.perf_counter() - self._pace_wall)
            if ahead_s > 0:
                time.sleep(ahead_s)
            elif ahead_s < -MAX_PACING_LAG_S:
                self._pace_wall, self._pace_sim = time.perf_counter(), float(self.data.time)

    def object_poses(self) -> dict[str, np.ndarray]:
        """Every scene object's pose now: name (`obj{i}_{kind}`, engine.scene.object_body_name)
        -> (7,) position m + quat wxyz, world frame. Free bodies from their joints (exact after
        any step), static ones where they stand. ~10 us for a few objects."""
        d = self.data
        poses = np.concatenate([d.xpos[self._object_bodies], d.xquat[self._object_bodies]], axis=1)  # (n, 7)
        for k in self._free_objects:
            adr = self._object_qpos[k]
            poses[k] = d.qpos[adr:adr + 7]
        return dict(zip(self.object_names, poses))

    def pd_torques(self, q_target_rad: np.ndarray, kp: np.ndarray | None = None,
                   kd: np.ndarray | None = None) -> np.ndarray:
        """(29,) torques (N m) kp (q_target - q) - kd qdot, not clipped (act clips).
        kp, kd: (29,) or scalars; default `self.gains`."""
        kp = self.gains.kp() if kp is None else np.asarray(kp, float)
        kd = self.gains.kd() if kd is None else np.asarray(kd, float)
        q, qd = self.data.qpos[self._qpos_idx], self.data.qvel[self._dof_idx]
        return kp * (np.asarray(q_target_rad, float) - q) - kd * qd

    def foot_contacts(self) -> tuple[bool, bool]:
        """(left, right): does the foot box touch anything."""
        geoms = self.data.contact.geom[:self.data.ncon]  # (ncon, 2)
        return tuple(bool(np.any(geoms == g)) for g in self._foot_geoms)

    # -- cameras

    def head_camera_pose(self) -> np.ndarray:
        """(7,) the head camera in the world: position m + quat_wxyz with OpenCV axes
        (x right, y down, z forward), the convention of engine.data.clip head poses."""
        R_world_mjcam = self.data.cam_xmat[self._head_camera].reshape(3, 3)
        R_world_cvcam = R_world_mjcam @ np.diag([1.0, -1.0, -1.0])
        return np.concatenate([self.data.cam_xpos[self._head_camera], rot.matrix_to_quat_wxyz(R_world_cvcam)])

    def render_camera(self, camera: str, width: int, height: int) -> np.ndarray:
        """(height, width, 3) uint8 RGB from a named camera (g1.HEAD_CAMERA, g1.D435_CAMERA)."""
        mj = self._mujoco
        camera_id = mj.mj_name2id(self.model, mj.mjtObj.mjOBJ_CAMERA, camera)
        if camera_id < 0:
            raise KeyError(f"no camera {camera!r}; the G1 has {g1.HEAD_CAMERA!r} and {g1.D435_CAMERA!r}")
        renderer = self._renderer(int(width), int(height))
        renderer.update_scene(self.data, camera=camera_id)
        cull_meshes_outside_view(renderer.scene, self.data.cam_xpos[camera_id],
                                 self.data.cam_xmat[camera_id].reshape(3, 3),
                                 float(self.model.cam_fovy[camera_id]), int(width) / int(height))
        return renderer.render()

    def render_head_camera(self, width: int = 128, height: int = 128) -> np.ndarray:
        """(height, width, 3) uint8 RGB of the egocentric head camera (the synthetic
        world's intrinsics: fovy g1.HEAD_CAMERA_FOVY_DEG, principal point at the centre)."""
        return self.render_camera(g1.HEAD_CAMERA, width, height)

    def close(self) -> None:
        """Free the GL contexts."""
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()

    def __enter__(self) -> SimulatedG1:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- internals

    def _restart_clock(self) -> None:
        self._wall_start = self._pace_wall = time.perf_counter()
        self._sim_start = self._pace_sim = float(self.data.time)

    def _renderer(self, width: int, height: int):
        buffer = (self.model.vis.global_.offwidth, self.model.vis.global_.offheight)
        if not (0 < width <= buffer[0] and 0 < height <= buffer[1]):
            raise ValueError(f"a {width}x{height} render does not fit this model's offscreen buffer "
                             f"{buffer[0]}x{buffer[1]}; create SimulatedG1 with a larger offscreen_size")
        key = (width, height)
        if key not in self._renderers:
            self._renderers[key] = self._mujoco.Renderer(self.model, height=height, width=width)
        return self._renderers[key]
