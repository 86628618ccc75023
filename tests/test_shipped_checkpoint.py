"""The checkpoint shipped in assets/checkpoints/small: what it is, and that it follows its prompt.

The prompt checks use engine.metrics.motion_descriptors on motion generated with the
app's interactive sampler (engine.generate.INTERACTIVE_SAMPLER["gen"]; six seeds, the
median): a walk goes forward and a backward walk back, a squat lowers the pelvis, a
jump lifts it (both more than a walk does), raised hands go over the shoulders and
standing still does not, a wave raises the hand, and "turn left" / "turn right" turn
that way (which hand a wave raises, right or left, the model does not yet tell apart
reliably: not asserted).
"""

import json

import numpy as np
import pytest

from engine.checkpoint import load_checkpoint, shipped_checkpoint_dir
from engine.encoders import TextEncoder
from engine.generate import INTERACTIVE_SAMPLER, generate_motion
from engine.metrics import motion_descriptors
from engine.model import PRESETS
from engine.skeleton import joints_from_pose

MAX_BYTES = 50 * 1024**2


@pytest.fixture(scope="module")
def shipped():
    return load_checkpoint(shipped_checkpoint_dir())


@pytest.fixture(scope="module")
def describe(shipped):
    text = TextEncoder()
    memo = {}

    def describe(prompt: str) -> dict[str, float]:
        if prompt not in memo:
            rows = []
            for seed in range(6):
                setting = INTERACTIVE_SAMPLER["gen"]
                clip = generate_motion(shipped, prompt, None, steps=setting.steps, sampler=setting.sampler,
                                       guidance=setting.guidance, seed=seed, text_encoder=text)
                rows.append(motion_descriptors(joints_from_pose(clip.pose_aa, clip.trans), clip.fps))
            memo[prompt] = {k: float(np.median([r[k] for r in rows])) for k in rows[0]}
        return memo[prompt]

    return describe


def test_the_shipped_checkpoint_is_small_half_precision_and_documented(shipped):
    folder = shipped_checkpoint_dir()
    assert sum(p.stat().st_size for p in folder.iterdir()) < MAX_BYTES
    assert shipped.dtype == "float16" and not shipped.has_training_state
    assert shipped.model_config == PRESETS["small"] and type(shipped.model).__name__ == "TripleStreamDiT"
    assert shipped.step >= 500  # config.json counts its last fine-tune's steps only (stage 6: 800; 13400 in all)
    card = (folder / "MODEL_CARD.md").read_text()
    for heading in ("## Training", "## Intended use", "## Limits", "## Licence"):
        assert heading in card
    config = json.loads((folder / "config.json").read_text())
    assert config["train_config"]["preset"] == "small"


def test_it_walks_forward_when_asked_and_stands_when_asked(describe):
    walk, stand = describe("walk forward"), describe("stand still")
    assert walk["forward_m"] > 1.0 and abs(stand["forward_m"]) < 0.5, (walk, stand)
    assert describe("walk backward")["forward_m"] < -0.5


def test_it_squats_and_jumps(describe):
    walk = describe("walk forward")  # neither drops nor lifts the pelvis
    assert describe("squat down")["pelvis_drop_m"] > walk["pelvis_drop_m"] + 0.05
    assert describe("jump")["pelvis_rise_m"] > walk["pelvis_rise_m"] + 0.1


def test_it_raises_both_hands(describe):
    hands, stand = describe("raise both hands"), describe("stand still")
    assert hands["rwrist_raised_s"] > 1.0 and hands["lwrist_raised_s"] > 1.0, hands
    assert stand["rwrist_raised_s"] < 0.2 and stand["lwrist_raised_s"] < 0.2, stand


def test_it_raises_a_hand_to_wave(describe):
    wave, stand = describe("wave with your right hand"), describe("stand still")
    assert wave["rwrist_raised_s"] > 1.0 and stand["rwrist_raised_s"] < 0.2, (wave, stand)


def test_it_turns_the_way_it_is_told(describe):
    left, right = describe("turn left"), describe("turn right")  # yaw: left positive, unwrapped
    assert left["yaw_deg"] > 30 and right["yaw_deg"] < -30, (left["yaw_deg"], right["yaw_deg"])
