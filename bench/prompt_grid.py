"""A picture of what the model makes of a few prompts: one row per prompt, frames of the
generated body (third-person render) at a few times, the prompt written on the row.

    python bench/prompt_grid.py --out docs/images/generate_six_prompts.jpg [--checkpoint C] [--seed 0]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

PROMPTS = ("walk forward", "squat down", "jump", "raise both hands", "wave with your right hand", "turn left")
TIMES_S = (0.5, 2.0, 3.5, 5.0, 6.5)


def main() -> int:
    from app.render import clip_scene
    from engine.checkpoint import load_checkpoint, shipped_checkpoint_dir
    from engine.encoders import TextEncoder
    from engine.generate import generate_motion
    from engine.synth.render import EgoRenderer, follow_camera_poses

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="image to write (.jpg or .png)")
    parser.add_argument("--checkpoint", help="checkpoint folder (default: the shipped one)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--guidance", type=float, default=2.5, help="classifier-free guidance (default 2.5, "
                        "as `egoprimo generate`)")
    parser.add_argument("--prompt", action="append", help="prompts (default: six fixed ones)")
    args = parser.parse_args()
    loaded = load_checkpoint(args.checkpoint or shipped_checkpoint_dir())
    text = TextEncoder()
    w, h, label_w = 200, 200, 190
    rows = []
    for prompt in args.prompt or PROMPTS:
        clip = generate_motion(loaded, prompt, None, steps=args.steps, seed=args.seed, guidance=args.guidance,
                               text_encoder=text)
        scene, _ = clip_scene(clip)
        pose, trans = clip.pose_aa.astype(np.float64), clip.trans.astype(np.float64)
        cams = follow_camera_poses(pose, trans, scene.room, height_m=2.5)
        idx = np.array([min(round(t * clip.fps), clip.n_frames - 1) for t in TIMES_S])
        with EgoRenderer(scene, max_size=(w, h)) as renderer:
            views = renderer.render_third_person(pose, trans, idx, w, h, camera_pose=cams[idx])
        label = np.full((h, label_w, 3), 32, np.uint8)
        for k, line in enumerate(_wrap(prompt, 18)):
            cv2.putText(label, line, (8, 30 + 24 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (235, 235, 235), 1, cv2.LINE_AA)
        rows.append(np.concatenate([label] + [np.ascontiguousarray(v[:, :, ::-1]) for v in views], axis=1))
    header = np.full((28, rows[0].shape[1], 3), 32, np.uint8)
    for k, t in enumerate(TIMES_S):
        cv2.putText(header, f"{t:.1f} s", (label_w + k * w + 8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (235, 235, 235), 1,
                    cv2.LINE_AA)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), np.concatenate([header] + rows, axis=0))
    print(f"checkpoint {loaded.path} step {loaded.step}, {args.steps} Euler steps, guidance {args.guidance}, "
          f"seed {args.seed}")
    print(f"image: {args.out}")
    return 0


def _wrap(text: str, width: int) -> list[str]:
    lines, line = [], ""
    for word in text.split():
        if line and len(line) + 1 + len(word) > width:
            lines.append(line)
            line = word
        else:
            line = f"{line} {word}".strip()
    return lines + [line]


if __name__ == "__main__":
    raise SystemExit(main())
