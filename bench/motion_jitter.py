"""How much does generated motion shake, against the data? For a few prompts: the mean
joint acceleration (22 body joints, m/s^2) and the largest pelvis step in one frame (m) of
generated 3 s motions, with the app's sampler (Euler 5) and the tables' (Euler 50), beside
the same numbers for the synthetic world's clips of that skill.

    python bench/motion_jitter.py [--checkpoint C] [--data /tmp/synth1000] [--seeds 4] [--guidance 2.5]

A walk in the data accelerates its joints 2-3 m/s^2 on average and moves its pelvis at most
about 0.04 m a frame (30 fps); frame-to-frame noise in a model's output shows as much more.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

PROMPTS = {"walk forward": "walk", "wave your right hand": "wave", "squat down": "squat"}


def shake(pose_aa: np.ndarray, trans: np.ndarray, fps: float) -> tuple[float, float]:
    """(mean joint acceleration m/s^2 over 22 body joints, largest pelvis step in one frame m)."""
    from engine.skeleton import joints_from_pose

    joints = joints_from_pose(np.asarray(pose_aa, np.float64), np.asarray(trans, np.float64))[:, :22]
    accel = float(np.linalg.norm(np.diff(joints, 2, axis=0), axis=-1).mean() * fps * fps)
    step = float(np.linalg.norm(np.diff(np.asarray(trans, np.float64), axis=0), axis=-1).max())
    return accel, step


def data_shake(data: Path, word: str, limit: int = 400) -> tuple[float, float, int]:
    """Medians of `shake` over the dataset's clips whose first narration contains `word`."""
    from engine.data.clip import read_clip
    from engine.data.dataset import read_manifest

    manifest = read_manifest(data)
    rows = []
    for entry in manifest.entries[:limit]:
        clip = read_clip(manifest.root / entry.path, load_frames=False)
        if clip.texts and word in clip.texts[0].text:
            rows.append(shake(clip.pose_aa, clip.trans, clip.fps))
    if not rows:
        return float("nan"), float("nan"), 0
    return float(np.median([r[0] for r in rows])), float(np.median([r[1] for r in rows])), len(rows)


def main() -> int:
    from engine.checkpoint import load_checkpoint, shipped_checkpoint_dir
    from engine.encoders import TextEncoder
    from engine.generate import generate_motion

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", help="checkpoint folder (default: the shipped one)")
    parser.add_argument("--data", type=Path, help="a dataset folder to measure the same skills in (optional)")
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--guidance", type=float, default=2.5)
    args = parser.parse_args()
    loaded = load_checkpoint(args.checkpoint or shipped_checkpoint_dir())
    text = TextEncoder()
    print(f"checkpoint {loaded.path} step {loaded.step}; 3 s, guidance {args.guidance}, {args.seeds} seeds; "
          f"mean joint acceleration m/s^2 | largest pelvis step m (medians over seeds)")
    for prompt, word in PROMPTS.items():
        cells = []
        for steps in (5, 50):
            rows = [shake(c.pose_aa, c.trans, c.fps) for c in (
                generate_motion(loaded, prompt, None, steps=steps, sampler="euler", guidance=args.guidance,
                                seed=seed, duration_s=3.0, text_encoder=text) for seed in range(args.seeds))]
            cells.append(f"Euler {steps:2d}: {np.median([r[0] for r in rows]):5.1f} | "
                         f"{np.median([r[1] for r in rows]):.3f}")
        if args.data is not None:
            accel, step, n = data_shake(args.data, word)
            cells.append(f"data ({n} '{word}' clips): {accel:5.1f} | {step:.3f}")
        print(f"{prompt:22s} " + "   ".join(cells), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
