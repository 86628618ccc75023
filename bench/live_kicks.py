"""Does the live robot kick the ball? "kick the ball" in the app's own live session
(app.live_session, lockstep: the shipped model in this process, each re-plan waited for),
in the default furnished room with its ball moved to a distance between --near and --far
ahead (evenly over the sessions), one seeded session each: 2 s standing, the prompt, then
--run-s more. Per session: how far the ball moved (its largest distance from where it lay),
the kicks swung (free swings on one foot), the walks stepped and the falls; then how many
sessions moved the ball at least --moved-m and how many had no fall.

    python bench/live_kicks.py                       # 20 sessions, ~12 min on 2 cores
    python bench/live_kicks.py --sessions 4 --out kicks.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
from pathlib import Path

import numpy as np


def run_session(seed: int, ball_ahead_m: float, run_s: float) -> dict:
    import torch

    torch.set_num_threads(1)
    from app.live_session import LiveSession, SessionConfig
    from engine.checkpoint import load_checkpoint, shipped_checkpoint_dir
    from engine.model_process import InProcessModel, faster_precision
    from engine.streaming import StreamConfig
    from robot.world import default_scene

    scene = default_scene()
    objects = tuple(dataclasses.replace(o, pos=(ball_ahead_m, o.pos[1], o.pos[2])) if o.kind == "ball" else o
                    for o in scene.objects)
    scene = dataclasses.replace(scene, objects=objects)
    checkpoint = load_checkpoint(shipped_checkpoint_dir())
    session = LiveSession(InProcessModel(checkpoint, bf16=faster_precision(checkpoint).bf16),
                          SessionConfig(lockstep=True, realtime=False, stream=StreamConfig(seed=seed), scene=scene))
    session.start(threaded=False)
    name = next(n for n in session.sim.object_names if n.endswith("ball"))
    start = session.sim.object_poses()[name][:2].copy()
    moved, t = 0.0, 0.0
    try:
        while t < 2.0 + run_s:
            t += 0.1
            session.step_until(t)
            if abs(t - 2.0) < 0.05:
                session.handle("kick the ball")
            moved = max(moved, float(np.linalg.norm(session.sim.object_poses()[name][:2] - start)))
    finally:
        session.close()
    tracker = session.tracker
    return {"seed": seed, "ball_ahead_m": round(ball_ahead_m, 3), "ball_moved_m": round(moved, 3),
            "kicks": tracker.kicks, "walks": tracker.walks, "falls": tracker.falls,
            "fell_while": tracker.fall_doings}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sessions", type=int, default=20)
    parser.add_argument("--near", type=float, default=0.6, help="the nearest ball, m ahead of the robot's pelvis")
    parser.add_argument("--far", type=float, default=1.0, help="the farthest ball, m ahead")
    parser.add_argument("--run-s", type=float, default=12.0, help="simulated seconds after the prompt")
    parser.add_argument("--moved-m", type=float, default=0.3, help="a ball moved this far counts as kicked")
    parser.add_argument("--out", type=Path, help="write the rows as JSON here")
    args = parser.parse_args()
    if args.sessions < 1:
        parser.error("--sessions must be at least 1")
    os.environ.setdefault("MUJOCO_GL", "egl")
    logging.disable(logging.WARNING)
    rows = []
    for k in range(args.sessions):
        ahead = args.near + (args.far - args.near) * (k / (args.sessions - 1) if args.sessions > 1 else 0.5)
        rows.append(run_session(k, ahead, args.run_s))
        print(json.dumps(rows[-1]), flush=True)
    kicked = sum(r["ball_moved_m"] >= args.moved_m for r in rows)
    standing = sum(r["falls"] == 0 for r in rows)
    print(f"{len(rows)} sessions: the ball moved >= {args.moved_m:g} m in {kicked}, no fall in {standing}, "
          f"kicks swung {sum(r['kicks'] for r in rows)}, walks {sum(r['walks'] for r in rows)}")
    if args.out is not None:
        args.out.write_text(json.dumps(rows, indent=1))
        print(f"results: {args.out}")


if __name__ == "__main__":
    main()
