"""assets/evaluator: the shipped text-motion evaluator loads and tells held-out synthetic
motions apart by their narrations (trained by `egoprimo train-evaluator`, see its MODEL_CARD)."""

import json

import numpy as np

from assets import asset_path
from engine.evaluation import load_optional_evaluator
from engine.skeleton import joints_from_pose
from engine.synth.world import clip_split, synthesize_clip

SKILLS = ("walk_forward", "squat", "wave", "jump", "sit_chair", "kick_ball", "clap", "turn_left")


def test_the_shipped_evaluator_loads_with_its_reported_retrieval():
    evaluator, where = load_optional_evaluator(None)
    assert evaluator is not None, where
    retrieval = json.loads((asset_path("evaluator") / "retrieval.json").read_text())
    assert retrieval["split"] == "test" and retrieval["R@10"] > 0.9
    assert (asset_path("evaluator") / "MODEL_CARD.md").is_file()


def test_the_shipped_evaluator_matches_held_out_motions_to_their_narrations():
    evaluator, _ = load_optional_evaluator(None)
    held_out = [i for i in range(1000) if clip_split(0, i) == "test"]
    joints, texts = [], []
    for skill, index in zip(SKILLS, held_out):
        clip = synthesize_clip(0, index, skills=(skill,), streams="text").clip
        joints.append(joints_from_pose(clip.pose_aa, clip.trans))
        texts.append(clip.texts[0].text)
    motion = evaluator.embed_motion(joints, 30.0)
    text = evaluator.embed_text(texts)
    motion /= np.linalg.norm(motion, axis=1, keepdims=True)
    text /= np.linalg.norm(text, axis=1, keepdims=True)
    sims = text @ motion.T  # (texts, motions)
    top1 = float(np.mean(np.argmax(sims, axis=1) == np.arange(len(SKILLS))))
    print("top-1", top1)
    assert top1 >= 0.5, (top1, texts)  # chance: 1/8
