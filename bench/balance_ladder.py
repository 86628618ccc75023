"""Balance ladder of the whole-body QP controller (robot/control.py) on the simulated G1:
stand, 20 N pushes at the pelvis (front, side), the largest push survived in each
direction (20..100 N), a squat, upper-body motions retargeted from synthetic clips
(wave, raise both hands, clap, punch, squat, bend down) with the feet planted, a
left-foot kick in single support (robot.stepping.kick_swing_path: 25 cm ahead and 12 cm
high in a 1 s swing, 30 cm / 10 cm in 1.2 s, and the first again over 2 s), and
locomotion by stepping: walk 2 m forward then turn 90 degrees, and synthetic walks,
turns and side steps retargeted (footsteps, path error, end error).

Per row: mean joint tracking error (rad), mean keypoint error (cm), lowest pelvis height,
foot slip (cm), falls, QP failures, median QP solve time (ms), real-time factor.

    python bench/balance_ladder.py                      # prints a markdown table
    python bench/balance_ladder.py --stand-s 5 --clip-s 3 --out ladder.json   # quicker
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from robot.control import ControllerConfig, WholeBodyController, trunk_tilt_deg
from robot.reference import stand_motion, walk_motion
from robot.tracking import track
from robot.robot_csv import RobotMotion
from robot.sim import SimulatedG1
from robot.stepping import SwingPlan, kick_swing_path, run_swing

CLIP_MOTIONS = ("wave", "raise_both_hands", "clap", "punch", "squat", "bend_down")
LOCOMOTION_MOTIONS = ("walk_forward", "walk_backward", "turn_left", "turn_right", "side_step")
PUSH_START_S, PUSH_DURATION_S, PUSH_SETTLE_S = 1.0, 0.2, 2.0
PUSH_LADDER_N = tuple(range(20, 101, 10))
RECOVERED_TILT_DEG, RECOVERED_PELVIS_M = 10.0, 0.7  # after settling, a survived push stands like this


def push_run(sim: SimulatedG1, ctrl: WholeBodyController, force_n: float, axis: int):
    """Stand, push the pelvis with force_n along world axis for PUSH_DURATION_S, settle.
    Returns (TrackResult, survived)."""
    def push(sim_: SimulatedG1, t_s: float) -> None:
        force = np.zeros(3)
        if PUSH_START_S <= t_s < PUSH_START_S + PUSH_DURATION_S:
            force[axis] = force_n
        sim_.data.xfrc_applied[sim_._base_body, :3] = force

    result = track(sim, stand_motion(sim, PUSH_START_S + PUSH_DURATION_S + PUSH_SETTLE_S), ctrl, ramp_in_s=0.0,
                   on_tick=push)
    sim.data.xfrc_applied[:] = 0.0
    state = sim.observe()
    survived = (result.falls == 0 and trunk_tilt_deg(state.base_quat_wxyz) < RECOVERED_TILT_DEG
                and state.base_pos_m[2] > RECOVERED_PELVIS_M)
    return result, survived


def largest_push_n(sim: SimulatedG1, ctrl: WholeBodyController, axis: int) -> float:
    """The largest force of PUSH_LADDER_N survived, climbing until the first failure (0 if none)."""
    best = 0.0
    for force in PUSH_LADDER_N:
        _, survived = push_run(sim, ctrl, float(force), axis)
        if not survived:
            break
        best = float(force)
    return best


KICKS = ((0.25, 0.12, 1.0), (0.30, 0.10, 1.2), (0.25, 0.12, 2.0))  # (ahead m, high m, swing s) of the left foot


def kick_row(sim: SimulatedG1, ctrl: WholeBodyController, forward_m: float, height_m: float, swing_s: float) -> dict:
    """Stand, shift onto the right foot, kick with the left (a SwingPlan), land, shift back."""
    sim.reset()
    ctrl.reset(sim.observe())
    left, right = (ctrl.robot.get_T_world_frame(f) for f in ("left_foot", "right_foot"))
    plan = SwingPlan("left", right, left, kick_swing_path(right, left, swing_s, forward_m, height_m), 30.0)
    t0_s, wall0 = sim.time_s, time.perf_counter()
    result = run_swing(sim, ctrl, plan)
    return {"falls": result.falls, "kick reach (cm)": 100 * result.reach_m, "kick height (cm)": 100 * result.highest_m,
            "foot slip (cm)": 100 * result.stance_slip_m, "stance turn (deg)": result.stance_turn_deg,
            "QP failures": result.qp_failures, "real-time factor": (sim.time_s - t0_s) / (time.perf_counter() - wall0)}


def squat_motion(sim: SimulatedG1, depth_m: float = 0.15, down_s: float = 2.0, hold_s: float = 1.0) -> RobotMotion:
    """The stand pose with the pelvis lowered depth_m (cosine over down_s), held, raised again."""
    total_s = 2 * down_s + hold_s + 0.5
    motion = stand_motion(sim, total_s)
    t = np.arange(motion.n_frames) / motion.fps
    down = 0.5 * (1 - np.cos(np.pi * np.clip(t / down_s, 0, 1)))
    up = 0.5 * (1 - np.cos(np.pi * np.clip((t - down_s - hold_s) / down_s, 0, 1)))
    root = motion.root_pos.copy()
    root[:, 2] -= depth_m * (down - up)
    return RobotMotion(motion.fps, root, motion.root_quat_wxyz, motion.joint_pos, motion.contacts)


def clip_motion(skill: str, seed: int, clip_s: float | None) -> RobotMotion:
    """A synthetic clip of one skill, retargeted to the G1 (robot/retarget.py)."""
    from engine import skeleton as sk
    from engine.synth.world import synthesize_clip
    from robot.retarget import Retargeter

    clip = synthesize_clip(seed, 1, skills=(skill,), streams="text").clip
    joints = sk.joints_from_pose(clip.pose_aa.astype(np.float64), clip.trans.astype(np.float64))
    if clip_s is not None:
        joints = joints[:max(2, int(round(clip_s * clip.fps)) + 1)]
    return Retargeter(fps=clip.fps).retarget_clip(joints, clip.fps)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seed", type=int, default=0, help="synthetic world seed (default 0)")
    parser.add_argument("--stand-s", type=float, default=60.0, help="standing duration, s (default 60)")
    parser.add_argument("--clip-s", type=float, default=None,
                        help="cut the synthetic clips to this many seconds (default: whole clips, 8 s)")
    parser.add_argument("--skip-push-search", action="store_true", help="do not search the largest push")
    parser.add_argument("--motions", nargs="*", default=list(CLIP_MOTIONS), choices=CLIP_MOTIONS,
                        help="which synthetic motions to retarget and track")
    parser.add_argument("--locomotion", nargs="*", default=list(LOCOMOTION_MOTIONS), choices=LOCOMOTION_MOTIONS,
                        help="which synthetic locomotion clips to retarget and follow by stepping")
    parser.add_argument("--out", type=Path, help="also write the rows as JSON here")
    args = parser.parse_args()

    sim = SimulatedG1(realtime=False)
    ctrl = WholeBodyController(ControllerConfig())
    rows = []

    def add(name: str, result, **extra) -> None:
        rows.append({"scenario": name, **result.row(), **extra})
        print(f"done: {name}", flush=True)

    add(f"stand {args.stand_s:g} s", track(sim, stand_motion(sim, args.stand_s), ctrl, ramp_in_s=0.0))
    for axis, direction in ((0, "front"), (1, "side")):
        result, survived = push_run(sim, ctrl, 20.0, axis)
        add(f"push 20 N {direction}", result, survived=survived)
    if not args.skip_push_search:
        for axis, direction in ((0, "front"), (1, "side")):
            best = largest_push_n(sim, ctrl, axis)
            result, _ = push_run(sim, ctrl, max(best, 20.0), axis)
            add(f"largest push {direction}: {best:g} N", result)
    add("squat 0.15 m (CoM from the pelvis)", track(sim, squat_motion(sim), ctrl))
    for skill in args.motions:
        start = time.perf_counter()
        motion = clip_motion(skill, args.seed, args.clip_s)
        retarget_s = time.perf_counter() - start
        add(f"{skill} (retargeted)", track(sim, motion, ctrl), **{"retarget (s)": retarget_s})

    for forward_m, height_m, swing_s in KICKS:
        rows.append({"scenario": f"left-foot kick {100 * forward_m:g} cm ahead, {100 * height_m:g} cm high, "
                                 f"{swing_s:g} s (single support)", **kick_row(sim, ctrl, forward_m, height_m, swing_s)})
        print(f"done: kick {forward_m} m", flush=True)
    add("walk 2 m forward, turn 90 deg (stepping)", track(sim, walk_motion(sim, 2.0, 90.0), ctrl))
    for skill in args.locomotion:
        start = time.perf_counter()
        motion = clip_motion(skill, args.seed, args.clip_s)
        retarget_s = time.perf_counter() - start
        add(f"{skill} (retargeted, stepping)", track(sim, motion, ctrl), **{"retarget (s)": retarget_s})

    keys = list(dict.fromkeys(k for row in rows for k in row))
    print("| " + " | ".join(keys) + " |")
    print("|" + "---|" * len(keys))
    for row in rows:
        cells = [row.get(k, "") for k in keys]
        print("| " + " | ".join(f"{v:.3g}" if isinstance(v, float) else str(v) for v in cells) + " |")
    if args.out:
        args.out.write_text(json.dumps(rows, indent=1, default=float))
        print(f"rows: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
