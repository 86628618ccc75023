"""Does the live robot go where the prompt says? "walk forward", "turn left", "turn right"
in the app's own live session (app.live_session: the shipped model in this process, the
head camera, the live tracker with stepping; lockstep: each re-plan is waited for, no wall
clock) in the empty room. For each prompt, held for --prompt-s: the reference's travel and
yaw change over that time (what the active plans moved, step by step: with --robot-past each
forecast starts from the robot's executed path), and the robot's pelvis travel and yaw change by then and
--after-s later (it walks at its own pace), with the walks it stepped and its falls. Yaw
changes are unwrapped (the model's "turn left" can turn past 180 degrees).

    python bench/live_walk.py                     # ~3 min on 2 cores
    python bench/live_walk.py --prompts "walk forward" --prompt-s 6 --after-s 10
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
from pathlib import Path

import numpy as np


def _yaw_deg(R: np.ndarray) -> float:
    return math.degrees(math.atan2(R[1, 0], R[0, 0]))


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def run_prompt(prompt: str, prompt_s: float, after_s: float, seed: int, forecast_from_robot: bool = False) -> dict:
    """One fresh live session (the app's own, lockstep, the empty room): 2 s standing, `prompt`
    for prompt_s, "stand still" for after_s."""
    import torch

    torch.set_num_threads(1)
    from app.live_session import LiveSession, SessionConfig
    from engine import rotations as rot
    from engine.checkpoint import load_checkpoint, shipped_checkpoint_dir
    from engine.model_process import InProcessModel, faster_precision
    from engine.scene import Scene
    from engine.streaming import StreamConfig
    from robot.live import feet_heading_rad

    checkpoint = load_checkpoint(shipped_checkpoint_dir())
    session = LiveSession(InProcessModel(checkpoint, bf16=faster_precision(checkpoint).bf16),
                          SessionConfig(lockstep=True, realtime=False, stream=StreamConfig(seed=seed), scene=Scene(),
                                        forecast_from_robot=forecast_from_robot))
    session.start(threaded=False)
    sim, tracker = session.sim, session.tracker
    start_s, end_s, dt = 2.0, 2.0 + prompt_s, 1.0 / 30.0

    def robot_pose() -> tuple[np.ndarray, float]:
        state = sim.observe()
        return (np.asarray(state.base_pos_m[:2], float).copy(),
                _yaw_deg(np.asarray(rot.quat_wxyz_to_matrix(state.base_quat_wxyz))))

    # the reference's own travel: each step of the plan that is active (a forecast from the robot's executed path
    # puts each new plan where the robot is, so the pelvis as followed is not the reference's travel)
    reference_moved, reference_turned = np.zeros(2), 0.0
    robot_turned, marks = 0.0, {}
    t = 0.0
    try:
        while t < end_s + after_s:
            t += dt
            _, yaw_before = robot_pose()
            session.step_until(t)
            if "start" not in marks and t >= start_s:
                marks["start"] = (robot_pose()[0], robot_turned)
                session.handle(prompt)
            elif "end" not in marks and t >= end_s:
                marks["end"] = (robot_pose()[0], robot_turned, reference_moved.copy(), reference_turned)
                session.handle("stand still")
            position, yaw = robot_pose()
            robot_turned += _wrap_deg(yaw - yaw_before)
            if "start" in marks and "end" not in marks:
                plan = session.engine.plan
                now, before = plan.joints_at(session.clock_s), plan.joints_at(session.clock_s - dt)
                reference_moved += (now[0] - before[0])[:2]
                reference_turned += _wrap_deg(math.degrees(feet_heading_rad(now) - feet_heading_rad(before)))
        marks["after"] = (robot_pose()[0], robot_turned)
    finally:
        session.close()
    (rob0, turned0), (rob1, turned1, ref_moved, ref_turned, ), (rob2, turned2) = (
        marks["start"], marks["end"], marks["after"])
    return {"prompt": prompt, "seed": seed, "forecast_from_robot": forecast_from_robot,
            "reference_travel_m": round(float(np.linalg.norm(ref_moved)), 3),
            "reference_yaw_deg": round(ref_turned, 1),
            "robot_travel_m": round(float(np.linalg.norm(rob1 - rob0)), 3),
            "robot_travel_after_m": round(float(np.linalg.norm(rob2 - rob0)), 3),
            "robot_yaw_deg": round(turned1 - turned0, 1), "robot_yaw_after_deg": round(turned2 - turned0, 1),
            "walks": tracker.walks, "chained_walks": tracker.chained_walks, "falls": tracker.falls}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--prompts", nargs="+", default=["walk forward", "turn left", "turn right"])
    parser.add_argument("--prompt-s", type=float, default=6.0, help="each prompt held this long (simulated s)")
    parser.add_argument("--after-s", type=float, default=10.0, help="then 'stand still' this long")
    parser.add_argument("--seed", type=int, default=0, help="the engine's sampling seed")
    parser.add_argument("--out", type=Path, help="write the rows as JSON here")
    parser.add_argument("--robot-past", action="store_true",
                        help="the engine forecasts from the robot's executed path (SessionConfig.forecast_from_robot), "
                             "not from the plans it gave")
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    logging.disable(logging.WARNING)
    rows = []
    for prompt in args.prompts:
        rows.append(run_prompt(prompt, args.prompt_s, args.after_s, args.seed, args.robot_past))
        print(json.dumps(rows[-1]), flush=True)
    if args.out is not None:
        args.out.write_text(json.dumps(rows, indent=1))
        print(f"results: {args.out}")


if __name__ == "__main__":
    main()
