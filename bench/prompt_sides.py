"""Does the model tell left from right? For each prompt that names a side, how many seeds'
samples go that side (generation, no clip).

    python bench/prompt_sides.py [--checkpoint C] [--seeds 6] [--steps 50] [--guidance 2.5]

A turn counts when the heading changes more than 30 degrees the said way (left: positive
yaw, counter-clockwise seen from above); a wave when the said wrist is above its shoulder at
least 0.3 s longer than the other. Prints each sample's yaw and wrist times, and the total.
Chance is about half.
"""

from __future__ import annotations

import argparse

SIDES = {
    "turn left": lambda d: d["yaw_deg"] > 30,
    "turn right": lambda d: d["yaw_deg"] < -30,
    "wave with your right hand": lambda d: d["rwrist_raised_s"] > d["lwrist_raised_s"] + 0.3,
    "wave with your left hand": lambda d: d["lwrist_raised_s"] > d["rwrist_raised_s"] + 0.3,
}


def main() -> int:
    from engine.checkpoint import load_checkpoint, shipped_checkpoint_dir
    from engine.encoders import TextEncoder
    from engine.generate import generate_motion
    from engine.metrics import motion_descriptors
    from engine.skeleton import joints_from_pose

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", help="checkpoint folder (default: the shipped one)")
    parser.add_argument("--seeds", type=int, default=6)
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--guidance", type=float, default=2.5)
    args = parser.parse_args()
    loaded = load_checkpoint(args.checkpoint or shipped_checkpoint_dir())
    text = TextEncoder()
    print(f"checkpoint {loaded.path} step {loaded.step}; euler {args.steps} steps, guidance {args.guidance}")
    total = 0
    for prompt, goes_that_side in SIDES.items():
        rows = []
        for seed in range(args.seeds):
            clip = generate_motion(loaded, prompt, None, steps=args.steps, sampler="euler", guidance=args.guidance,
                                   seed=seed, text_encoder=text)
            rows.append(motion_descriptors(joints_from_pose(clip.pose_aa, clip.trans), clip.fps))
        right = sum(bool(goes_that_side(r)) for r in rows)
        total += right
        print(f"{prompt:28s} {right}/{args.seeds} on its side | yaw deg "
              + " ".join(f"{r['yaw_deg']:+.0f}" for r in rows) + " | right/left wrist up s "
              + " ".join(f"{r['rwrist_raised_s']:.1f}/{r['lwrist_raised_s']:.1f}" for r in rows), flush=True)
    print(f"all: {total}/{args.seeds * len(SIDES)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
