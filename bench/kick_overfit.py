"""Can the view carry the ball's distance into the kick at all? A memorisation check.

    python bench/kick_overfit.py train RUN [--steps 300] [--data KICKS] [--init C]   # ~5 min on 2 cores
    python bench/kick_overfit.py eval RUN/checkpoint [--data KICKS]

Fine-tunes the shipped checkpoint on 16 full-stream kick clips of KICKS (default
/tmp/synth_kickwide300, made by `egoprimo data synth --out /tmp/synth_kickwide300 --clips 300
--seed 4 --skills kick_ball --stream-mix 0.5,0,0.5`), every sample a generation task (training's
own draw is 0.4 / 0.3 / 0.3 by design; patched here), lr 3e-4, no condition dropout; then
generates each clip's narrated kick from its first second of frames and its narration (and
from the narration alone) and compares the kicking toe's forward reach with the data's. A
reach that follows the data's from the view says the image stream can carry the distance;
each clip's narration is unique, so "text only" can memorise too.
"""
import argparse
import json
from pathlib import Path

import numpy as np

import engine.batching as batching
from engine.batching import DataSource
from engine.data.clip import read_clip
from engine.data.dataset import build_manifest, write_manifest
from kick_reaches_ball import _forward  # bench/ is the script's folder

ROOT = Path("/tmp/kick16")  # the 16 clips, linked from KICKS
CLIPS = 16


def make_subset(kicks: Path) -> list[str]:
    manifest = json.loads((kicks / "manifest.json").read_text())
    chosen = [c for c in manifest["clips"] if c["split"] == "train" and all(c["streams"].values())][:CLIPS]
    ROOT.mkdir(exist_ok=True)
    for c in chosen:
        link = ROOT / c["path"]
        if not link.exists():
            link.symlink_to(kicks / c["path"])
    write_manifest(build_manifest(ROOT, splits={c["path"]: "train" for c in chosen}, progress=False).manifest)
    return [c["path"] for c in chosen]


def evaluate(ckpt, names, seeds=2):
    from engine.checkpoint import load_checkpoint
    from engine.encoders import FeatureCache, ImageEncoder, TextEncoder
    from engine.generate import generate_motion
    from engine.skeleton import joints_from_pose
    loaded = load_checkpoint(ckpt)
    cache = FeatureCache()
    text, image = TextEncoder(cache=cache), ImageEncoder(cache=cache)
    rows = []
    for name in names:
        clip = read_clip(ROOT / name)
        kick = clip.texts[0]
        toe = 10 if "left" in kick.text else 11
        n = int(round(kick.end_s * clip.fps))
        dj = joints_from_pose(clip.pose_aa[:n], clip.trans[:n])
        origin, fwd = dj[0, 0, :2], _forward(dj[0])
        data_reach = float(((dj[:, toe, :2] - origin) @ fwd).max())
        reaches = []
        for given in (clip, clip.replace(ego_frames=None, ego_times_s=None)):
            r = []
            for seed in range(seeds):
                m = generate_motion(loaded, kick.text, given, task="gen", steps=20, seed=seed, duration_s=kick.end_s,
                                    text_encoder=text, image_encoder=image)
                j = joints_from_pose(m.pose_aa, m.trans)
                r.append(((j[:, toe, :2] - origin) @ fwd).max())
            reaches.append(float(np.mean(r)))
        rows.append([data_reach] + reaches)
        print(name, kick.text[:40], f"data {data_reach:.2f} with ego {reaches[0]:.2f} text only {reaches[1]:.2f}",
              flush=True)
    rows = np.array(rows)
    for k, label in ((1, "with ego"), (2, "text only")):
        print(f"{label}: reach err {np.abs(rows[:, k] - rows[:, 0]).mean():.3f} m, "
              f"corr with data reach {np.corrcoef(rows[:, k], rows[:, 0])[0, 1]:.2f}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("action", choices=("train", "eval"))
    parser.add_argument("path", help="train: the run folder to write; eval: a checkpoint folder")
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--data", type=Path, default=Path("/tmp/synth_kickwide300"), help="a kick dataset")
    parser.add_argument("--init", help="checkpoint to fine-tune (default: the shipped one)")
    args = parser.parse_args()
    if not (args.data / "manifest.json").is_file():
        parser.error(f"--data {args.data}: no manifest.json; make the kicks first (see above)")
    names = make_subset(args.data)
    if args.action == "eval":
        evaluate(args.path, names)
        return 0
    from engine.checkpoint import shipped_checkpoint_dir
    from engine.train import TrainConfig, train

    batching.sample_task = lambda rng, n_valid=None, t_max=240: "gen"  # every sample a generation task
    config = TrainConfig(data=(DataSource(str(ROOT)),), preset="small", steps=args.steps, batch_size=16, lr=3e-4,
                         lr_schedule="cosine", threads=2, ckpt_every=10_000, frame_difference_weight=1.0,
                         text_dropout=0.0, ego_dropout=0.0)
    result = train(config, args.path, init=args.init or shipped_checkpoint_dir())
    print(f"checkpoint: {result.checkpoint}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
