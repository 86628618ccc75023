"""Does the live robot hold long walks? The live tracker (robot.live.LiveTracker: the real
controller, the footwork planner's process, walks chained one into the next) follows SMPL
references that walk on and on: straight ahead at 0.45 m/s, curves of +-15 deg/s and
-8 deg/s at 0.45 m/s, a tight curve (0.3 m/s, 30 deg/s) and a turn on the spot (40 deg/s),
for --duration simulated seconds each, in the empty 8 m x 8 m room. No model: the
references are made here, so a fall can be replayed. A fall resets the simulation and the
walk goes on.

Per walk: the falls (simulated s), the walks stepped, how many were stepped on straight
from the last one's end (chained), where the pelvis ended, and the wall time. This is how
the falls of walks that combined full steps ahead, aside and turning (placo's naive
planner clips each axis on its own: robot.stepping._share_step_limits) and of walks into
the wall (robot.live's _clear_way) were found: 6 falls in the first five walks of 60 s
before (2 straight ahead, at the wall; 4 in the +15 deg/s curve), 0 in all six after.

    python bench/live_curves.py                    # ~2 min on 2 cores
    python bench/live_curves.py --duration 120 --walks 0.45,15 0.6,0
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

import numpy as np

DEFAULT_WALKS = ("0.45,0", "0.45,15", "0.45,-15", "0.3,30", "0,40", "0.45,-8")
SMPL_L_SHOULDER, SMPL_R_SHOULDER = 16, 17


def _standing() -> np.ndarray:
    """(24, 3) SMPL joints standing, arms down."""
    from engine import skeleton as sk

    pose, trans = sk.rest_pose_upright(1)
    pose[0, SMPL_L_SHOULDER] = [0, 0, -1.3]
    pose[0, SMPL_R_SHOULDER] = [0, 0, 1.3]
    return sk.joints_from_pose(pose, trans)[0]


def curve_reference(speed_m_s: float, turn_deg_s: float, start_s: float = 1.0):
    """joints_at(t_s) -> (24, 3): the standing body walking from start_s on at speed_m_s along a
    circle turning turn_deg_s (a straight line at 0), its heading along the way."""
    from engine import rotations as rot

    stand = _standing()
    rate = math.radians(turn_deg_s)

    def joints_at(t_s: float) -> np.ndarray:
        u = max(0.0, t_s - start_s)
        yaw = rate * u
        if abs(rate) < 1e-9:
            x, y = speed_m_s * u, 0.0
        else:
            radius = speed_m_s / rate
            x, y = radius * math.sin(yaw), radius * (1.0 - math.cos(yaw))
        return stand @ rot.rotation_about_z(yaw).T + np.array([x, y, 0.0])

    return joints_at


def run_walk(speed_m_s: float, turn_deg_s: float, duration_s: float) -> dict:
    from robot.live import LiveTracker
    from robot.sim import SimulatedG1

    reference = curve_reference(speed_m_s, turn_deg_s)
    sim = SimulatedG1(realtime=False)
    tracker = LiveTracker(sim)
    falls = []
    wall0 = time.perf_counter()
    try:
        tracker.reset(reference)
        while tracker.clock_s < duration_s:
            if tracker.tick(reference).fell is not None:
                falls.append(round(tracker.clock_s, 1))
                tracker.reset(reference)
        end = sim.observe().base_pos_m[:2]
    finally:
        tracker.close()
        sim.close()
    return {"speed_m_s": speed_m_s, "turn_deg_s": turn_deg_s, "falls_at_s": falls, "walks": tracker.walks,
            "chained": tracker.chained_walks, "pelvis_end_m": np.round(end, 2).tolist(),
            "wall_s": round(time.perf_counter() - wall0, 1)}


def _walk(text: str) -> tuple[float, float]:
    try:
        speed, turn = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected SPEED_M_S,TURN_DEG_S (say 0.45,15)") from None
    if not (0.0 <= speed <= 1.5 and abs(turn) <= 90.0):
        raise argparse.ArgumentTypeError(f"{text!r}: speed 0-1.5 m/s, turn within +-90 deg/s")
    return speed, turn


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--walks", nargs="+", type=_walk, default=[_walk(w) for w in DEFAULT_WALKS],
                        metavar="SPEED_M_S,TURN_DEG_S", help="the walks (default: %s)" % " ".join(DEFAULT_WALKS))
    parser.add_argument("--duration", type=float, default=60.0, help="simulated seconds per walk")
    parser.add_argument("--out", type=Path, help="write the rows as JSON here")
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    import logging

    logging.disable(logging.WARNING)
    rows = []
    for speed, turn in args.walks:
        rows.append(run_walk(speed, turn, args.duration))
        print(json.dumps(rows[-1]), flush=True)
    print(f"falls: {sum(len(r['falls_at_s']) for r in rows)} in {len(rows)} walks of {args.duration:g} s")
    if args.out is not None:
        args.out.write_text(json.dumps(rows, indent=1))
        print(f"results: {args.out}")


if __name__ == "__main__":
    main()
