"""How many of the synthetic world's kicks the G1 holds (issue 7's open case).

The first --clips kicks of the synthetic world (seed --seed, skill kick_ball: walk up to a
ball, kick it with one foot, walk on) are retargeted with their ball contacts and tracked
in the simulator by the whole-body controller with free swings (robot.stepping,
StepConfig(free_swings=True)): the walk-up stepped, the kick swung in single support.
Per clip: footsteps, swings, falls and when, keypoint error, foot slip; then how many
held (no fall).

    python bench/kick_hold.py                 # 9 kicks, seed 0 (~5-8 min on 2 cores)
    python bench/kick_hold.py --clips 3 --out kicks.json
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path


def kick_hold(n_clips: int = 9, seed: int = 0, say=print) -> list[dict]:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from engine.skeleton import joints_from_pose
    from engine.synth.world import synthesize_clip
    from robot.control import WholeBodyController, track
    from robot.interactions import contact_interactions
    from robot.retarget import Retargeter
    from robot.sim import SimulatedG1
    from robot.stepping import StepConfig

    rows = []
    for index in range(n_clips):
        started = time.perf_counter()
        clip = synthesize_clip(seed, index, skills=("kick_ball",), streams="full").clip
        joints = joints_from_pose(clip.pose_aa, clip.trans)  # (T, 24, 3)
        reference = Retargeter(fps=clip.fps).retarget_clip(
            joints, clip.fps, interactions=contact_interactions(joints, clip.scene, clip.fps))
        sim = SimulatedG1(realtime=False)
        try:
            result = track(sim, reference, WholeBodyController(), step_config=StepConfig(free_swings=True))
        finally:
            sim.close()
        row = {"clip": index, "duration_s": round(clip.duration_s, 2), "footsteps": result.footsteps,
               "swings": result.swings, "falls": result.falls,
               "fall_at_s": [round(float(e.time_s), 2) for e in result.fall_events],
               "keypoint_err_cm": round(100 * float(result.keypoint_error_m.mean()), 1),
               "foot_slip_cm": round(100 * result.foot_slip_m, 1), "wall_s": round(time.perf_counter() - started, 1)}
        say("  " + ", ".join(f"{k} {v}" for k, v in row.items()))
        rows.append(row)
    held = sum(r["falls"] == 0 for r in rows)
    say(f"held {held}/{len(rows)} kicks (seed {seed}, free swings)")
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--clips", type=int, default=9, help="kicks to track (default 9)")
    parser.add_argument("--seed", type=int, default=0, help="the synthetic world's seed (default 0)")
    parser.add_argument("--out", type=Path, help="also write the rows as JSON here")
    args = parser.parse_args()
    rows = kick_hold(args.clips, args.seed)
    if args.out:
        args.out.write_text(json.dumps(rows, indent=1))
        print(f"rows: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
