"""How many of the synthetic world's kicks the G1 holds (issue 7).

The first --clips kicks of the synthetic world (each of --seeds, skill kick_ball: walk up to a
ball, kick it with one foot, walk on) are retargeted with their ball contacts and tracked
in the simulator by the whole-body controller with free swings (robot.stepping,
StepConfig.free_swings, the default): the walk-up stepped, the kick swung in single support
(--no-free-swings: the kick's approach and landing walked, its swing left out).
A clip stops at its first fall (track's max_falls=1). Per clip: footsteps, swings, whether
and when it fell, keypoint error, foot slip; then how many held.

    python bench/kick_hold.py                          # 9 kicks, seed 0 (~1.5 min on 2 cores)
    python bench/kick_hold.py --clips 24 --seeds 0 1 2 --workers 2 --out kicks.json   # ~6 min
"""

from __future__ import annotations

import argparse
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from contextlib import nullcontext
from pathlib import Path


def kick_row(seed: int, index: int, free_swings: bool = True) -> dict:
    """Track kick `index` of the synthetic world `seed` (with free swings, or not); stop at its first fall."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from engine.skeleton import joints_from_pose
    from engine.synth.world import synthesize_clip
    from robot.control import WholeBodyController
    from robot.tracking import track
    from robot.interactions import contact_interactions
    from robot.retarget import Retargeter
    from robot.sim import SimulatedG1
    from robot.stepping import StepConfig

    started = time.perf_counter()
    clip = synthesize_clip(seed, index, skills=("kick_ball",), streams="full").clip
    joints = joints_from_pose(clip.pose_aa, clip.trans)  # (T, 24, 3)
    reference = Retargeter(fps=clip.fps).retarget_clip(
        joints, clip.fps, interactions=contact_interactions(joints, clip.scene, clip.fps))
    sim = SimulatedG1(realtime=False)
    try:
        result = track(sim, reference, WholeBodyController(), step_config=StepConfig(free_swings=free_swings),
                       max_falls=1)
    finally:
        sim.close()
    return {"seed": seed, "clip": index, "duration_s": round(clip.duration_s, 2), "footsteps": result.footsteps,
            "swings": result.swings, "fell": result.falls > 0,
            "fall_at_s": round(float(result.fall_events[0].time_s), 2) if result.falls else None,
            "keypoint_err_cm": round(100 * float(result.keypoint_error_m.mean()), 1),
            "foot_slip_cm": round(100 * result.foot_slip_m, 1), "wall_s": round(time.perf_counter() - started, 1)}


def kick_hold(n_clips: int = 9, seeds: tuple[int, ...] = (0,), workers: int = 1, free_swings: bool = True,
              say=print) -> list[dict]:
    """kick_row for the first n_clips kicks of each seed, on `workers` processes; prints each row and the count."""
    jobs = [(seed, index, free_swings) for seed in seeds for index in range(n_clips)]
    how = "free swings" if free_swings else "swings left out"
    rows = []
    with ProcessPoolExecutor(workers) if workers > 1 else nullcontext() as pool:
        for row in (pool.map if pool else map)(kick_row, *zip(*jobs)):  # in the jobs' order
            rows.append(row)
            say("  " + ", ".join(f"{k} {v}" for k, v in row.items()))
    for seed in seeds:
        mine = [r for r in rows if r["seed"] == seed]
        say(f"seed {seed}: held {sum(not r['fell'] for r in mine)}/{len(mine)} kicks ({how})")
    if len(seeds) > 1:
        say(f"all: held {sum(not r['fell'] for r in rows)}/{len(rows)} kicks")
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--clips", type=int, default=9, help="kicks to track per seed (default 9)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0], help="the synthetic world's seeds (default 0)")
    parser.add_argument("--workers", type=int, default=1, help="processes tracking kicks side by side (default 1)")
    parser.add_argument("--no-free-swings", dest="free_swings", action="store_false",
                        help="walk each kick's approach and landing, leave its swing out")
    parser.add_argument("--out", type=Path, help="also write the rows as JSON here")
    args = parser.parse_args()
    if args.clips < 1 or args.workers < 1:
        parser.error("--clips and --workers must be at least 1")
    rows = kick_hold(args.clips, tuple(args.seeds), args.workers, args.free_swings)
    if args.out:
        args.out.write_text(json.dumps(rows, indent=1))
        print(f"rows: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
