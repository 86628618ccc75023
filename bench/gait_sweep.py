"""How long and how fast a step can the G1 hold under the whole-body QP? Nine walks
tracked offline (robot.tracking.track with stepping, from the stand pose): 2.5 m forward,
1 m back, turns of +90 and -90 deg on the spot, 1.5 m forward then +90 deg or -60 deg,
and side-and-diagonal walks of 0.5 m left, 0.5 m right and 0.8 m left (a third of the
way forward too), for each step configuration named. The references slide the feet with
the pelvis (robot.reference.walk_motion): the footsteps are the planner's, within the
configuration's step limits.

Per configuration: falls (each walk stops at its first), and per walk (falls, simulated
seconds until the walk was done and settled, end x m, end y m, end yaw deg). The live
robot's steps (robot.live.LIVE_STEPS) were chosen here: 0.2 m forward, 0.08 m back and
sideways, 0.35 rad turns, 0.4 s single support held all nine.

    python bench/gait_sweep.py                             # StepConfig's and the live steps, ~1.5 min
    python bench/gait_sweep.py --variant fast max_step_forward_m=0.25 single_support_s=0.45
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import time
from pathlib import Path

import numpy as np

from engine import rotations as rot
from robot.live import LIVE_STEPS
from robot.reference import walk_motion
from robot.retarget import yaw_of
from robot.robot_csv import RobotMotion
from robot.sim import SimulatedG1
from robot.stepping import StepConfig
from robot.tracking import track

WALK_SPEED_M_S = 0.42  # the references walk at a person's pace (the model's "walk forward": 2.6 m in 6 s)


def walks(sim: SimulatedG1) -> list[tuple[str, RobotMotion]]:
    """(name, reference) of the nine walks."""
    out = []
    for forward_m, turn_deg in ((2.5, 0), (-1.0, 0), (0.0, 90), (0.0, -90), (1.5, 90), (1.5, -60)):
        name = f"forward {forward_m:g} m, turn {turn_deg:g} deg"
        out.append((name, walk_motion(sim, forward_m=forward_m, turn_deg=turn_deg,
                                      walk_s=max(abs(forward_m) / WALK_SPEED_M_S, 0.1), turn_s=2.0)))
    for side_m in (0.5, -0.5, 0.8):
        motion = walk_motion(sim, forward_m=0.001, turn_deg=0.0, walk_s=4.0, turn_s=0.1)
        root = motion.root_pos.copy()
        ramp = np.clip(np.arange(len(root)) / motion.fps / 4.0, 0.0, 1.0)
        root[:, 1] += side_m * ramp
        root[:, 0] += abs(side_m) / 3 * ramp
        out.append((f"side {side_m:g} m", dataclasses.replace(motion, root_pos=root)))
    return out


def run_variant(name: str, config: StepConfig) -> dict:
    rows = {}
    wall0 = time.perf_counter()
    for walk_name, motion in walks(SimulatedG1(realtime=False)):
        sim = SimulatedG1(realtime=False)
        result = track(sim, motion, stepping=True, step_config=config, max_falls=1)
        state = sim.observe()
        yaw_deg = math.degrees(yaw_of(np.asarray(rot.quat_wxyz_to_matrix(state.base_quat_wxyz))))
        rows[walk_name] = {"falls": result.falls, "done_s": round(float(result.time_s[-1]), 1),
                           "x_m": round(float(state.base_pos_m[0]), 2), "y_m": round(float(state.base_pos_m[1]), 2),
                           "yaw_deg": round(yaw_deg)}
        sim.close()
    return {"variant": name, "falls": sum(r["falls"] for r in rows.values()),
            "done_s_total": round(sum(r["done_s"] for r in rows.values()), 1),
            "wall_s": round(time.perf_counter() - wall0, 1), "walks": rows}


def _override(text: str) -> tuple[str, object]:
    key, _, value = text.partition("=")
    if key not in {f.name for f in dataclasses.fields(StepConfig)} or not value:
        raise argparse.ArgumentTypeError(f"{text!r}: expected FIELD=VALUE with a StepConfig field")
    kind = type(getattr(StepConfig(), key))
    if kind is bool:
        return key, value.lower() in ("1", "true", "yes", "on")
    try:
        return key, kind(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: {key} takes a {kind.__name__}") from None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--variant", nargs="+", action="append", metavar="NAME FIELD=VALUE",
                        help="a step configuration of your own: a name, then StepConfig fields (repeatable)")
    parser.add_argument("--out", type=Path, help="write the rows as JSON here")
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    variants = {"StepConfig()": StepConfig(), "LIVE_STEPS": LIVE_STEPS}
    for name, *fields in args.variant or []:
        try:
            variants[name] = StepConfig(**dict(_override(f) for f in fields))
        except (argparse.ArgumentTypeError, ValueError) as error:
            parser.error(str(error))
    rows = []
    for name, config in variants.items():
        rows.append(run_variant(name, config))
        print(json.dumps(rows[-1]), flush=True)
    if args.out is not None:
        args.out.write_text(json.dumps(rows, indent=1))
        print(f"results: {args.out}")


if __name__ == "__main__":
    main()
