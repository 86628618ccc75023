"""`robot track`'s loop: a whole retargeted motion, known in advance, run closed-loop on
the simulated G1 (robot.sim) under the whole-body QP (robot.control), followed by the one
reference follower (robot.follower: ramp-in, stepping, free swings), with what the run
measured (`TrackResult`: tracking errors, foot slip, falls, QP failures, footsteps, path
and end errors).

    result = track(SimulatedG1(realtime=False), motion)      # a RobotMotion (robot.robot_csv)
    print(result.row())
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from engine import rotations as rot
from robot.control import KEYPOINT_FRAMES, FallEvent, WholeBodyController
from robot.follower import FollowConfig, ReferenceFollower
from robot.reference import RobotReference
from robot.retarget import SIDES, yaw_of
from robot.robot_csv import RobotMotion
from robot.sim import SimulatedG1
from robot.stepping import StepConfig

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrackResult:
    """What `track` measured. Per control tick: joint_error_rad (mean |q - q_ref| over the
    29 joints), keypoint_error_m (mean distance of KEYPOINT_FRAMES to the reference's,
    the reference moved onto the robot's start pose), pelvis_height_m. Summary: foot slip
    (largest horizontal drift of a supporting sole from where it touched down, m), falls,
    QP failures (first solves), relaxed solves, PD fallbacks, solve time median (ms),
    real-time factor (simulated s per wall s). When the reference walks: footsteps taken
    by the plan, path_error_m (largest distance of the robot's pelvis from the reference
    pelvis's path on the floor; the robot keeps its own pace, so time is not compared) and
    end_error_m / end_yaw_error_deg (the robot's final pelvis against the reference's)."""

    time_s: np.ndarray  # (N,)
    joint_error_rad: np.ndarray  # (N,)
    keypoint_error_m: np.ndarray  # (N,)
    pelvis_height_m: np.ndarray  # (N,)
    foot_slip_m: float
    falls: int
    fall_events: tuple[FallEvent, ...]
    qp_failures: int
    relaxed_solves: int
    pd_fallbacks: int
    solve_time_median_ms: float
    real_time_factor: float
    footsteps: int = 0
    swings: int = 0  # free swings (kicks, lifts) done in single support
    path_error_m: float = float("nan")
    end_error_m: float = float("nan")
    end_yaw_error_deg: float = float("nan")

    def row(self) -> dict[str, float | int]:
        """The summary as a table row."""
        row = {"joint err (rad)": float(np.mean(self.joint_error_rad)),
               "keypoint err (cm)": 100 * float(np.mean(self.keypoint_error_m)),
               "min pelvis z (m)": float(np.min(self.pelvis_height_m)),
               "foot slip (cm)": 100 * self.foot_slip_m, "falls": self.falls, "QP failures": self.qp_failures,
               "solve median (ms)": self.solve_time_median_ms, "real-time factor": self.real_time_factor}
        if self.footsteps or self.swings:
            row.update({"footsteps": self.footsteps, "swings": self.swings, "path err (cm)": 100 * self.path_error_m,
                        "end err (cm)": 100 * self.end_error_m, "end yaw err (deg)": self.end_yaw_error_deg})
        return row


def track(sim: SimulatedG1, motion: RobotMotion, controller: WholeBodyController | None = None,
          ramp_in_s: float = 0.5, follow_contacts: bool = False, com_xy_from_reference: bool = False,
          on_tick: Callable[[SimulatedG1, float], None] | None = None, progress: bool = False,
          stepping: bool | None = None, step_config=None, settle_s: float = 1.5,
          arm_share_while_stepping: float = 0.0, max_falls: int | None = None) -> TrackResult:
    """Run the closed loop (sim.step(physics_steps_per_tick) per tick, 250 Hz by default)
    over a retargeted `motion`, from the `stand` keyframe.

    A reference that walks, turns or side-steps (`stepping` None: decided from the
    reference's soles; True / False to force it) is followed by stepping
    (robot.stepping): footsteps toward where the reference's feet land, a walk pattern,
    swing feet and the capture point tracked by the QP; the legs and the waist hold the
    stand pose (the trunk turns with the walk) and the arms move `arm_share_while_stepping`
    of the way from the stand pose to the reference's (default 0: the human arm swing,
    at the human's faster pace, tipped the robot over within 20 s of walking even at 0.3);
    the run lasts until the walk is done
    plus `settle_s`. Otherwise the feet stay planted (`follow_contacts` False: both
    contacts on); the joints follow the reference through the posture task, the torso its
    orientation, and the reference CoM's height offset from its first frame drives the CoM
    height (and, with `com_xy_from_reference`, its xy offset too, clamped inside the
    soles; off by default: the retargeted squat's CoM sits back 6 cm and that tipped the
    robot over backwards), the CoM xy otherwise stays where it stood. The reference is
    blended in from the standing pose over `ramp_in_s`. A fall is counted and recovered by
    resetting the simulation (the reference, and the walk, start again from there); with
    `max_falls` the run stops at that many falls instead (1: at the first).
    on_tick(sim, t_s) runs before each tick (pushes, say)."""
    if max_falls is not None and max_falls < 1:
        raise ValueError(f"track: max_falls must be at least 1 (or None: reset and go on), got {max_falls}")
    controller = controller or WholeBodyController()
    dt = controller.config.control_dt_s
    sim.reset()
    state = sim.observe()
    controller.reset(state)
    R0 = controller.robot.get_T_world_frame("pelvis")[:3, :3].copy()
    ref = RobotReference(motion, R0, np.asarray(state.base_pos_m, float))
    follower = ReferenceFollower(controller, FollowConfig(
        ramp_in_s=ramp_in_s, follow_contacts=follow_contacts, com_xy_from_reference=com_xy_from_reference,
        stepping=stepping, step_config=step_config or StepConfig(), arm_share_while_stepping=arm_share_while_stepping))
    q_stand = np.asarray(state.joint_pos_rad, float)
    follower.start(ref, 0.0, q_stand)
    footwork = follower.footwork
    stats0 = (controller.stats.qp_failures, controller.stats.relaxed_solves, controller.stats.pd_fallbacks,
              len(controller.stats.solve_times_s))
    times, joint_err, key_err, pelvis_z, pelvis_xy, events = [], [], [], [], [], []
    slip = 0.0
    max_s = math.inf if footwork is None else 10 * ref.duration_s + 60.0  # a walk at the robot's pace
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(desc="track", unit="tick")
    wall0 = time.perf_counter()
    t_start_s = 0.0  # reference time of the last (re)start
    done_at_s = None  # when the footwork finished
    k = -1
    while True:
        k += 1
        t_s = k * dt
        if t_s > max_s + 1e-9 or (footwork is None and k >= int(round(ref.duration_s / dt)) + 1):
            break
        if done_at_s is not None and t_s >= max(done_at_s + settle_s, t_start_s + ref.duration_s):
            break
        if bar is not None:
            bar.update()
        if on_tick is not None:
            on_tick(sim, t_s)
        state = sim.observe()
        t_ref = t_s - t_start_s
        tau = follower.tick(state, t_s)
        if footwork is not None and done_at_s is None and footwork.done:
            done_at_s = t_s
        q_ref = ref.lerp(ref.joint_pos, t_ref)
        # measurements of the state the controller just loaded
        times.append(t_s)
        joint_err.append(float(np.mean(np.abs(np.asarray(state.joint_pos_rad) - q_ref))))
        robot_kp = np.array([controller.robot.get_T_world_frame(f)[:3, 3] for f in KEYPOINT_FRAMES])
        key_err.append(float(np.mean(np.linalg.norm(robot_kp - ref.lerp(ref.keypoints, t_ref), axis=-1))))
        pelvis_z.append(float(state.base_pos_m[2]))
        pelvis_xy.append(np.asarray(state.base_pos_m[:2], float).copy())
        if controller.fall is None:
            soles = controller.sole_positions_m()
            for side in SIDES:
                if controller.tasks.contacts[side].active and bool(state.foot_contact[SIDES.index(side)]):
                    slip = max(slip, float(np.linalg.norm((soles[side] - controller._planted[side][:3, 3])[:2])))
        if controller.fall is not None:
            events.append(controller.fall)
            if max_falls is not None and len(events) >= max_falls:
                log.warning("track: %s; stopping (%d falls)", controller.last_message, len(events))
                break
            log.warning("track: %s; resetting the simulation", controller.last_message)
            sim.reset()
            state = sim.observe()
            controller.reset(state)
            t_start_s = t_s
            done_at_s = None
            follower.restart(t_s, q_stand)
            continue
        sim.act(tau)
        sim.step(controller.config.physics_steps_per_tick)
    if bar is not None:
        bar.close()
    n_ticks = len(times)
    wall = time.perf_counter() - wall0
    solve_times = controller.stats.solve_times_s[stats0[3]:]
    walk = {}
    if footwork is not None:
        path = ref.pelvis[:, :2]
        xy = np.array(pelvis_xy)
        gaps = np.linalg.norm(xy[:, None] - path[None], axis=-1).min(axis=1)  # (N,) nearest point of the path
        state = sim.observe()
        R_end = np.asarray(rot.quat_wxyz_to_matrix(np.asarray(state.base_quat_wxyz, float)))
        R_ref_end = np.asarray(rot.quat_wxyz_to_matrix(np.asarray(motion.root_quat_wxyz[-1], float)))
        yaw_ref_end = yaw_of(R_ref_end) + (yaw_of(R0) - yaw_of(np.asarray(rot.quat_wxyz_to_matrix(
            np.asarray(motion.root_quat_wxyz[0], float)))))
        yaw_err = (yaw_of(R_end) - yaw_ref_end + math.pi) % (2 * math.pi) - math.pi
        walk = dict(footsteps=footwork.footsteps, swings=footwork.swings_done, path_error_m=float(gaps.max()),
                    end_error_m=float(np.linalg.norm(xy[-1] - path[-1])), end_yaw_error_deg=math.degrees(abs(yaw_err)))
    return TrackResult(
        time_s=np.array(times), joint_error_rad=np.array(joint_err), keypoint_error_m=np.array(key_err),
        pelvis_height_m=np.array(pelvis_z), foot_slip_m=slip, falls=len(events), fall_events=tuple(events),
        qp_failures=controller.stats.qp_failures - stats0[0], relaxed_solves=controller.stats.relaxed_solves - stats0[1],
        pd_fallbacks=controller.stats.pd_fallbacks - stats0[2],
        solve_time_median_ms=1e3 * float(np.median(solve_times)) if solve_times else float("nan"),
        real_time_factor=(n_ticks * dt) / wall if wall > 0 else float("nan"), **walk)
