"""Retargeting quality on five synthetic motions (one a walk): keypoint error against
the scaled SMPL targets, planted-foot drift, soles in stance and in swing, joint-limit
violations and arm-torso clearance (robot/retarget_quality.py), plus frames/s.

    python bench/retarget_errors.py            # prints a markdown table
    python bench/retarget_errors.py --out retarget_errors.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from engine import skeleton as sk
from engine.synth.world import synthesize_clip
from robot.interactions import contact_interactions
from robot.retarget import Retargeter
from robot.retarget_quality import measure_retargeting

MOTIONS = (("walk forward", ("walk_forward",)), ("wave", ("wave",)), ("squat", ("squat",)),
           ("kick the ball", ("kick_ball",)), ("clap", ("clap",)))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seed", type=int, default=0, help="synthetic world seed (default 0)")
    parser.add_argument("--out", type=Path, help="also write the rows as JSON here")
    args = parser.parse_args()
    rows = []
    for name, skills in MOTIONS:
        synth = synthesize_clip(args.seed, 1, skills=skills, streams="text")
        clip = synth.clip
        joints = sk.joints_from_pose(clip.pose_aa.astype(np.float64), clip.trans.astype(np.float64))
        rt = Retargeter(fps=clip.fps)
        interactions = contact_interactions(joints, clip.scene, clip.fps)
        start = time.perf_counter()
        motion = rt.retarget_clip(joints, clip.fps, interactions=interactions)
        fps = len(joints) / (time.perf_counter() - start)
        rows.append({"motion": name, "frames": len(joints), "frames/s": fps,
                     **measure_retargeting(rt, joints, motion).row()})
    keys = list(rows[0])
    print("| " + " | ".join(keys) + " |")
    print("|" + "---|" * len(keys))
    for row in rows:
        print("| " + " | ".join(f"{v:.1f}" if isinstance(v, float) else str(v) for v in row.values()) + " |")
    if args.out:
        args.out.write_text(json.dumps(rows, indent=1))
        print(f"rows: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
