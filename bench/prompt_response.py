"""Does the model follow the prompt? Simple motion descriptors of generated motion, per prompt.

    python bench/prompt_response.py [--checkpoint C] [--seeds 4] [--steps 50] [--sampler euler]

For each prompt and seed, generation (no clip) of 8 s; prints the median over seeds of:
forward_m (pelvis displacement along the initial heading), yaw_deg (heading change),
pelvis_drop_m / pelvis_rise_m (below / above the first frame's pelvis height),
rwrist_raised_s / lwrist_raised_s (time a wrist is above its shoulder),
foot_lift_m (highest ankle lift above its lowest point, either foot).
The descriptors are engine.metrics.motion_descriptors.
"""

from __future__ import annotations

import argparse
import statistics

PROMPTS = (
    "stand still", "walk forward", "walk backward", "turn left", "turn right", "wave with your right hand",
    "raise both hands", "squat down", "jump", "kick the red ball with your left foot", "clap your hands",
    "punch with your right hand", "bow",
)


def main() -> int:
    from engine.checkpoint import load_checkpoint, shipped_checkpoint_dir
    from engine.encoders import TextEncoder
    from engine.generate import generate_motion
    from engine.metrics import motion_descriptors
    from engine.skeleton import joints_from_pose

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", help="checkpoint folder (default: the shipped one)")
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--sampler", default="euler")
    parser.add_argument("--guidance", type=float, default=1.0)
    parser.add_argument("--prompt", action="append", help="prompts to try (default: a fixed list)")
    args = parser.parse_args()
    loaded = load_checkpoint(args.checkpoint or shipped_checkpoint_dir())
    text = TextEncoder()
    print(f"checkpoint {loaded.path} step {loaded.step}; {args.sampler} {args.steps} steps, guidance {args.guidance}, "
          f"median of {args.seeds} seeds")
    keys = None
    for prompt in args.prompt or PROMPTS:
        rows = []
        for seed in range(args.seeds):
            clip = generate_motion(loaded, prompt, None, steps=args.steps, sampler=args.sampler, seed=seed,
                                   guidance=args.guidance, text_encoder=text)
            rows.append(motion_descriptors(joints_from_pose(clip.pose_aa, clip.trans), clip.fps))
        if keys is None:
            keys = list(rows[0])
            print(f"{'prompt':40s}" + "".join(f"{k:>20s}" for k in keys))
        print(f"{prompt[:40]:40s}" + "".join(f"{statistics.median(r[k] for r in rows):20.2f}" for k in keys))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
