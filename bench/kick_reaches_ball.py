"""Does the kick go where the ball is? The closest approach of the kicking toe to the ball.

    python bench/kick_reaches_ball.py [--checkpoint C] [--clips 6] [--steps 50] [--seeds 2] [--guidance 1]

On kick clips of the synthetic world's held-out family (one kick_ball skill each, every
stream), generation (task gen: the first second of ego frames and the narration) is run
with the clip's egocentric view and with text only (ego frames removed); for each, the
closest approach (m) of the kicking toe (SMPL L_foot / R_foot) to the ball's centre.
The data itself comes to 0 by construction (the contact moment is the closest approach).
"""

from __future__ import annotations

import argparse

import numpy as np


def main() -> int:
    from engine.checkpoint import load_checkpoint, shipped_checkpoint_dir
    from engine.encoders import FeatureCache, ImageEncoder, TextEncoder
    from engine.generate import generate_motion
    from engine.metrics import object_contact_error_m
    from engine.skeleton import joints_from_pose
    from engine.synth.world import clip_split, synthesize_clip

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", help="checkpoint folder (default: the shipped one)")
    parser.add_argument("--clips", type=int, default=6)
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--guidance", type=float, default=1.0, help="classifier-free guidance (default 1: none)")
    args = parser.parse_args()
    loaded = load_checkpoint(args.checkpoint or shipped_checkpoint_dir())
    cache = FeatureCache()
    text, image = TextEncoder(cache=cache), ImageEncoder(cache=cache)
    indices = [i for i in range(10 * args.clips + 100) if clip_split(0, i) == "test"][: args.clips]
    rows = []
    for i in indices:
        synth = synthesize_clip(0, i, skills=("kick_ball",), streams="full")
        clip, contact = synth.clip, synth.interactions[0]
        ball = np.array(clip.scene[contact.object_index].pos)
        toe = 10 if contact.joint == "left_foot" else 11
        prompt = clip.texts[0].text
        errors = []
        for given in (clip, clip.replace(ego_frames=None, ego_times_s=None)):
            per_seed = [object_contact_error_m(joints_from_pose(m.pose_aa, m.trans), toe, ball) for m in (
                generate_motion(loaded, prompt, given, task="gen", steps=args.steps, seed=seed, guidance=args.guidance,
                                text_encoder=text, image_encoder=image) for seed in range(args.seeds))]
            errors.append(float(np.mean(per_seed)))
        rows.append(errors)
        print(f"clip {i:4d} {prompt[:45]:45s} with ego {errors[0]:.3f} m, text only {errors[1]:.3f} m", flush=True)
    mean = np.mean(rows, axis=0)
    print(f"closest approach of the kicking toe to the ball, mean of {len(rows)} clips: with ego {mean[0]:.3f} m, "
          f"text only {mean[1]:.3f} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
