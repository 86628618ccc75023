"""Does the live robot go where the prompt says? "walk forward", "turn left", "turn right"
through the streaming engine (the shipped model, in this process) and the live tracker
with live stepping, without the wall clock (each re-plan is waited for), as bench/live_falls.py
runs them. For each prompt, held for --prompt-s: the reference's travel and yaw change (the
SMPL plan's pelvis, as executed) over that time, and the robot's pelvis travel and yaw
change by then and --after-s later (it walks at its own pace), with the walks it stepped
and its falls. Yaw changes are unwrapped (the model's "turn left" can turn past 180 degrees).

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


def run_prompt(prompt: str, prompt_s: float, after_s: float, seed: int) -> dict:
    """One fresh session: 2 s standing, `prompt` for prompt_s, "stand still" for after_s."""
    import torch

    torch.set_num_threads(1)
    from engine import rotations as rot
    from engine.checkpoint import load_checkpoint, shipped_checkpoint_dir
    from engine.model_process import InProcessModel, faster_precision
    from engine.streaming import StreamConfig, StreamingEngine
    from robot.live import LiveTracker, feet_heading_rad
    from robot.sim import SimulatedG1

    checkpoint = load_checkpoint(shipped_checkpoint_dir())
    engine = StreamingEngine(InProcessModel(checkpoint, bf16=faster_precision(checkpoint).bf16),
                             StreamConfig(seed=seed))
    engine.start(0.0)
    sim = SimulatedG1(realtime=False)
    tracker = LiveTracker(sim)
    tracker.reset(engine.joints_at)
    start_s, end_s = 2.0, 2.0 + prompt_s
    marks: dict[str, tuple] = {}
    prompted = stilled = False
    headings, unwrapped, at_start, at_end = [], [], 0, 0  # per tick: (reference, robot) yaw deg, and unwrapped

    def mark(name: str) -> None:  # the reference's pelvis and the way its feet point; the robot's pelvis
        joints = engine.joints_at(tracker.clock_s)
        state = sim.observe()
        marks[name] = (np.asarray(joints[0], float).copy(), math.degrees(feet_heading_rad(joints)),
                       np.asarray(state.base_pos_m, float).copy(),
                       _yaw_deg(np.asarray(rot.quat_wxyz_to_matrix(state.base_quat_wxyz))))

    try:
        while tracker.clock_s < end_s + after_s:
            t = tracker.clock_s
            before = engine.status().replans
            engine.advance(t)
            if not prompted and t >= start_s:
                mark("start")
                at_start = len(unwrapped)
                engine.prompt(prompt)
                prompted = True
                engine.advance(t)
                engine.wait_for_plan(before, 30)
            elif prompted and not stilled and t >= end_s:
                mark("end")
                engine.prompt("stand still")
                stilled = True
                engine.advance(t)
                engine.wait_for_plan(before, 30)
            elif engine.replan_due:
                engine.wait_for_plan(before, 30)
            report = tracker.tick(engine.joints_at)
            if report.fell is not None:
                tracker.reset(engine.joints_at)
            headings.append((math.degrees(feet_heading_rad(engine.joints_at(tracker.clock_s))),
                             _yaw_deg(np.asarray(rot.quat_wxyz_to_matrix(sim.observe().base_quat_wxyz)))))
            unwrapped.append(unwrapped[-1] + np.array([_wrap_deg(a - b) for a, b in zip(headings[-1], headings[-2])])
                             if len(headings) > 1 else np.zeros(2))
            if not stilled:
                at_end = len(unwrapped) - 1
        mark("after")
    finally:
        engine.close()
        tracker.close()
        sim.close()
    ref0, ref_yaw0, rob0, rob_yaw0 = marks["start"]
    ref1, ref_yaw1, rob1, rob_yaw1 = marks["end"]
    _, _, rob2, rob_yaw2 = marks["after"]
    ref_heading = math.radians(ref_yaw0)
    forward = lambda d, yaw: float(d[0] * math.cos(yaw) + d[1] * math.sin(yaw))  # noqa: E731
    return {"prompt": prompt, "seed": seed,
            "reference_travel_m": round(float(np.linalg.norm((ref1 - ref0)[:2])), 3),
            "reference_forward_m": round(forward(ref1 - ref0, ref_heading), 3),
            "reference_yaw_deg": round(float(unwrapped[at_end][0] - unwrapped[at_start][0]), 1),
            "robot_travel_m": round(float(np.linalg.norm((rob1 - rob0)[:2])), 3),
            "robot_travel_after_m": round(float(np.linalg.norm((rob2 - rob0)[:2])), 3),
            "robot_forward_after_m": round(forward(rob2 - rob0, math.radians(rob_yaw0)), 3),
            "robot_yaw_deg": round(float(unwrapped[at_end][1] - unwrapped[at_start][1]), 1),
            "robot_yaw_after_deg": round(float(unwrapped[-1][1] - unwrapped[at_start][1]), 1),
            "walks": tracker.walks, "falls": tracker.falls}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--prompts", nargs="+", default=["walk forward", "turn left", "turn right"])
    parser.add_argument("--prompt-s", type=float, default=6.0, help="each prompt held this long (simulated s)")
    parser.add_argument("--after-s", type=float, default=10.0, help="then 'stand still' this long")
    parser.add_argument("--seed", type=int, default=0, help="the engine's sampling seed")
    parser.add_argument("--out", type=Path, help="write the rows as JSON here")
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    logging.disable(logging.WARNING)
    rows = []
    for prompt in args.prompts:
        rows.append(run_prompt(prompt, args.prompt_s, args.after_s, args.seed))
        print(json.dumps(rows[-1]), flush=True)
    if args.out is not None:
        args.out.write_text(json.dumps(rows, indent=1))
        print(f"results: {args.out}")


if __name__ == "__main__":
    main()
