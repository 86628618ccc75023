"""Does the kick go where the ball is? The closest approach of the kicking toe to the ball.

    python bench/kick_reaches_ball.py [--checkpoint C] [--clips 12] [--steps 50] [--seeds 2] [--guidance 1]
                                      [--task gen|forecast] [--world-seed 0] [--split test]

On kick clips of the synthetic world's held-out family (a kick_ball skill first, every
stream), the narrated kick's span (its narration's end, at most 4.5 s; a longer request
with a kick prompt makes more kicks, as the data's kick-only windows have) is generated
(task gen: the first second of ego frames and the narration), and this is run
with the clip's egocentric view and with text only (ego frames removed), and with the view
but no text (ego only: does the view alone say how far to reach?); for each, the closest
approach (m) of the kicking toe (SMPL L_foot / R_foot) to the ball's centre.
The data itself comes to 0 by construction (the contact moment is the closest approach).

--task forecast instead takes clips where the wearer stands for at least the 2 s a forecast
sees (motion, head poses and, but for "text only", ego frames) before the kick is narrated: the
head poses then tell the camera's height and pitch, which generation (no head pose) must guess
from the frames alone; the synthetic world draws them per clip (1.1-1.8 m, -45..0 degrees).

The ball lies 0.5-1.4 m ahead (the synthetic kick's range, KickBall.DISTANCE_M), which only the egocentric
view shows: the script also reports how far the generated kick reaches (the kicking
toe's largest forward distance from the first pelvis position, along the first heading)
against how far the ball is, as a correlation over the clips, with and without the view, and
against the data's own reach for the same ball (mean absolute difference, m): a kick that sweeps
far forward passes close to any ball on its line, so the closest approach alone flatters it.
"""

from __future__ import annotations

import argparse

import numpy as np

FORECAST_PAST_S = 2.0  # what a forecast of an 8 s window is shown (engine.tasks.forecast_frames)


def main() -> int:
    from engine.checkpoint import load_checkpoint, shipped_checkpoint_dir
    from engine.encoders import FeatureCache, ImageEncoder, TextEncoder
    from engine.generate import generate_motion
    from engine.metrics import object_contact_error_m
    from engine.skeleton import joints_from_pose
    from engine.synth.world import clip_split, synthesize_clip

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", help="checkpoint folder (default: the shipped one)")
    parser.add_argument("--clips", type=int, default=12)
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--guidance", type=float, default=1.0, help="classifier-free guidance (default 1: none)")
    parser.add_argument("--task", choices=("gen", "forecast"), default="gen",
                        help="gen (default): from the narration and the first second's frames; forecast: the kick "
                             "after 2 s of standing, seen with its head poses (see above)")
    parser.add_argument("--world-seed", type=int, default=0, help="the synthetic world's seed (default 0)")
    parser.add_argument("--split", choices=("train", "val", "test"), default="test",
                        help="which family the kicks come from (default test, the held-out one; train: kicks like "
                             "those `egoprimo data synth --seed SEED` trained on, to tell fitting from generalising)")
    args = parser.parse_args()
    loaded = load_checkpoint(args.checkpoint or shipped_checkpoint_dir())
    cache = FeatureCache()
    text, image = TextEncoder(cache=cache), ImageEncoder(cache=cache)
    skills = ("kick_ball",) if args.task == "gen" else ("stand", "kick_ball")
    indices = (i for i in range(100 * args.clips + 100) if clip_split(args.world_seed, i) == args.split)
    rows = []
    for i in indices:
        if len(rows) == args.clips:
            break
        synth = synthesize_clip(args.world_seed, i, skills=skills, streams="full")
        clip, contact = synth.clip, synth.interactions[0]
        ball = np.array(clip.scene[contact.object_index].pos)
        toe = 10 if contact.joint == "left_foot" else 11
        kick_text = next(t for t in clip.texts if t.start_s <= contact.time_s <= t.end_s)
        if args.task == "forecast" and kick_text.start_s < FORECAST_PAST_S:
            continue  # the kick starts inside the past the forecast is shown
        prompt = kick_text.text
        kick_frames = int(round(kick_text.end_s * clip.fps))  # the narrated kick, not what follows it
        data_joints = joints_from_pose(clip.pose_aa[:kick_frames], clip.trans[:kick_frames])
        origin, forward = data_joints[0, 0, :2], _forward(data_joints[0])
        errors, reaches = [], []
        for given, said in ((clip, prompt), (clip.replace(ego_frames=None, ego_times_s=None), prompt), (clip, None)):
            made = [joints_from_pose(m.pose_aa, m.trans) for m in (
                generate_motion(loaded, said, given, task=args.task, steps=args.steps, seed=seed, guidance=args.guidance,
                                duration_s=kick_text.end_s, text_encoder=text, image_encoder=image) for seed in range(args.seeds))]
            errors.append(float(np.mean([object_contact_error_m(j, toe, ball) for j in made])))
            reaches.append(float(np.mean([((j[:, toe, :2] - origin) @ forward).max() for j in made])))
        ball_ahead = float((ball[:2] - origin) @ forward)
        data_reach = float(((data_joints[:, toe, :2] - origin) @ forward).max())
        rows.append(errors + reaches + [ball_ahead, data_reach])
        print(f"clip {i:4d} {prompt[:40]:40s} ball {ball_ahead:.2f} m ahead; toe to ball: with ego {errors[0]:.3f} m, "
              f"text only {errors[1]:.3f} m, ego only {errors[2]:.3f} m; kick reaches {reaches[0]:.2f} / "
              f"{reaches[1]:.2f} / {reaches[2]:.2f} m", flush=True)
    rows = np.array(rows)
    mean = rows.mean(axis=0)
    print(f"closest approach of the kicking toe to the ball, mean of {len(rows)} clips: with ego {mean[0]:.3f} m, "
          f"text only {mean[1]:.3f} m, ego only {mean[2]:.3f} m")
    corr = [float(np.corrcoef(rows[:, k], rows[:, 6])[0, 1]) for k in (3, 4, 5)]
    corr_data = float(np.corrcoef(rows[:, 7], rows[:, 6])[0, 1])
    print(f"correlation of the kick's reach with the ball's distance over {len(rows)} clips: with ego {corr[0]:.2f}, "
          f"text only {corr[1]:.2f}, ego only {corr[2]:.2f} (the data's own kicks: {corr_data:.2f})")
    reach_error = [float(np.abs(rows[:, k] - rows[:, 7]).mean()) for k in (3, 4, 5)]
    print(f"kick reach against the data's reach for the same ball, mean absolute difference: with ego "
          f"{reach_error[0]:.3f} m, text only {reach_error[1]:.3f} m, ego only {reach_error[2]:.3f} m")
    return 0


def _forward(joints_t: np.ndarray) -> np.ndarray:
    """(2,) the body's forward direction on the floor (hips' across vector turned -90 degrees)."""
    across = joints_t[1, :2] - joints_t[2, :2]  # right hip -> left hip
    forward = np.array([across[1], -across[0]])
    return forward / np.linalg.norm(forward)


if __name__ == "__main__":
    raise SystemExit(main())
