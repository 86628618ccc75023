"""Does the motion match its prompt, as the evaluator sees it? Text-to-motion retrieval among prompts.

    python bench/prompt_retrieval.py [--checkpoint C] [--evaluator E] [--seeds 6] [--steps 50] [--guidance 2.5]

For each prompt of bench/prompt_response.py and each seed, generation (task gen, no clip)
of 8 s; the shipped text-motion evaluator (assets/evaluator, `egoprimo train-evaluator`)
embeds every motion and every prompt. Per prompt: how often its motions are closest to
their own prompt among all prompts (top-1, top-3), and the median rank of the own prompt.
Chance is 1/13 for top-1 and 3/13 for top-3 with the 13 prompts.
"""

from __future__ import annotations

import argparse

import numpy as np


def main() -> int:
    from prompt_response import PROMPTS

    from engine.checkpoint import load_checkpoint, shipped_checkpoint_dir
    from engine.encoders import TextEncoder
    from engine.evaluation import load_optional_evaluator
    from engine.generate import generate_motion
    from engine.skeleton import joints_from_pose

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", help="checkpoint folder (default: the shipped one)")
    parser.add_argument("--evaluator", help="evaluator folder (default: the shipped one)")
    parser.add_argument("--seeds", type=int, default=6)
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--guidance", type=float, default=2.5)
    args = parser.parse_args()
    evaluator, where = load_optional_evaluator(args.evaluator)
    if evaluator is None:
        print(where)
        return 1
    loaded = load_checkpoint(args.checkpoint or shipped_checkpoint_dir())
    text = TextEncoder()
    print(f"checkpoint {loaded.path} step {loaded.step}; evaluator {where}; euler {args.steps} steps, "
          f"guidance {args.guidance}, {args.seeds} seeds")
    prompt_latent = evaluator.embed_text(list(PROMPTS))  # (P, D)
    prompt_latent = prompt_latent / np.linalg.norm(prompt_latent, axis=1, keepdims=True)
    ranks = {}
    for p, prompt in enumerate(PROMPTS):
        joints = []
        for seed in range(args.seeds):
            clip = generate_motion(loaded, prompt, None, steps=args.steps, seed=seed, guidance=args.guidance,
                                   text_encoder=text)
            joints.append(joints_from_pose(clip.pose_aa, clip.trans))
        motion_latent = evaluator.embed_motion(joints, 30.0)  # (S, D)
        motion_latent = motion_latent / np.linalg.norm(motion_latent, axis=1, keepdims=True)
        sims = motion_latent @ prompt_latent.T  # (S, P)
        ranks[prompt] = [int((row > row[p]).sum()) + 1 for row in sims]
        print(f"{prompt[:40]:40s} top-1 {np.mean([r == 1 for r in ranks[prompt]]):.2f}  top-3 "
              f"{np.mean([r <= 3 for r in ranks[prompt]]):.2f}  median rank {np.median(ranks[prompt]):.1f}  "
              f"closest prompt of seed 0: {PROMPTS[int(np.argmax(sims[0]))]!r}", flush=True)
    every = [r for rs in ranks.values() for r in rs]
    print(f"all prompts: top-1 {np.mean([r == 1 for r in every]):.2f}, top-3 {np.mean([r <= 3 for r in every]):.2f} "
          f"(chance {1 / len(PROMPTS):.2f} / {3 / len(PROMPTS):.2f}), median rank {np.median(every):.1f} of {len(PROMPTS)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
