"""The synthetic egocentric world: clips, their rules, splits and the dataset command."""

import numpy as np
import pytest

from engine import skeleton as sk
from engine.data.clip import read_clip, write_clip
from engine.metrics import air_ratio, ground_penetration, planted_foot_displacement_mm
from engine.synth.render import project_points
from engine.synth.skills import SKILLS
from engine.synth.world import (
    PALETTES, SynthConfig, choose_streams, clip_rng, clip_split, narration_templates, synthesize_clip,
    synthesize_dataset,
)

INTERACTIVE = [name for name, skill in SKILLS.items() if skill.needs is not None]


def joints_of(clip):
    return sk.joints_from_pose(clip.pose_aa.astype(np.float64), clip.trans.astype(np.float64))


def test_there_are_at_least_20_skills_and_each_has_narrations():
    assert len(SKILLS) >= 20
    templates = narration_templates()
    for name in SKILLS:
        assert len(templates[name]["train"]) + len(templates[name]["heldout"]) >= 5, name


def test_clips_are_deterministic_by_seed_and_index():
    a, b = synthesize_clip(7, 3), synthesize_clip(7, 3)
    np.testing.assert_array_equal(a.clip.pose_aa, b.clip.pose_aa)
    np.testing.assert_array_equal(a.clip.trans, b.clip.trans)
    assert a.clip.texts == b.clip.texts and a.clip.scene == b.clip.scene and a.skills == b.skills
    if a.clip.ego_frames is not None:
        np.testing.assert_array_equal(a.clip.ego_frames, b.clip.ego_frames)
    c = synthesize_clip(8, 3)
    assert not np.array_equal(a.clip.trans, c.clip.trans)


@pytest.mark.parametrize("name", sorted(SKILLS))
def test_every_skill_makes_a_valid_clip_that_keeps_the_contact_rules(tmp_path, name):
    made = synthesize_clip(11, 0, skills=(name,), streams="text")
    clip = read_clip(write_clip(made.clip, tmp_path / f"{name}.npz"))
    assert clip.n_frames == 240 and clip.fps == 30.0 and clip.source == "synth"
    assert name in [seg.text for seg in clip.labels] and clip.texts
    joints = joints_of(clip)
    assert ground_penetration(joints).max_depth_m <= 0.01
    moving = planted_foot_displacement_mm(joints, None, clip.fps)
    assert np.isnan(moving) or moving < 2.0
    if name != "jump":
        assert air_ratio(joints) < 0.02


def test_random_compositions_keep_the_rules():
    for index in range(8):
        made = synthesize_clip(3, index, streams="text")
        joints = joints_of(made.clip)
        assert ground_penetration(joints).max_depth_m <= 0.01, made.skills
        moving = planted_foot_displacement_mm(joints, None, 30.0)
        assert np.isnan(moving) or moving < 2.0, made.skills
        if "jump" not in made.skills:
            assert air_ratio(joints) < 0.02, made.skills


def test_the_kick_reaches_the_ball_and_the_camera_sees_it():
    made = synthesize_clip(5, 1, skills=("kick_ball",), streams="full")
    clip = made.clip
    kick = next(i for i in made.interactions if i.joint.endswith("foot"))
    frame = int(round(kick.time_s * clip.fps))
    ball = clip.scene[kick.object_index]
    foot = joints_of(clip)[frame, sk.JOINT_INDEX[kick.joint]]
    assert np.linalg.norm(foot - np.asarray(ball.pos)) < 0.10
    uv, in_front = project_points(np.asarray(ball.pos)[None], clip.head_pose[frame], clip.camera["fovy_deg"], 128, 128)
    assert in_front[0] and (0 <= uv[0]).all() and (uv[0] < 128).all()
    assert clip.ego_frames.shape == (80, 128, 128, 3) and clip.ego_frames.std() > 5


@pytest.mark.parametrize("name", INTERACTIVE)
def test_the_camera_sees_the_target_at_the_moment_of_interaction(name):
    made = synthesize_clip(9, 2, skills=(name,), streams="ego")
    clip = made.clip
    assert made.interactions, f"{name} reports no interaction"
    for inter in made.interactions:
        frame = min(int(round(inter.time_s * clip.fps)), clip.n_frames - 1)
        target = np.asarray(clip.scene[inter.object_index].pos)
        uv, in_front = project_points(target[None], clip.head_pose[frame], clip.camera["fovy_deg"], 128, 128)
        assert in_front[0] and (0 <= uv[0]).all() and (uv[0] < 128).all(), (name, uv)


def test_held_out_split_uses_other_paraphrases_and_colours():
    seed = 0
    test_index = next(i for i in range(500) if clip_split(seed, i) == "test")
    train_index = next(i for i in range(500) if clip_split(seed, i) == "train")
    heldout = {t for v in narration_templates().values() for t in v["heldout"]}
    made = synthesize_clip(seed, test_index, streams="text")
    for seg in made.clip.texts:
        assert any(_matches(t, seg.text) for t in heldout), seg.text
    train = synthesize_clip(seed, train_index, streams="text")
    for seg in train.clip.texts:
        assert not any(_matches(t, seg.text) for t in heldout), seg.text
    colours = {tuple(np.round(rgb, 3)) for rgb in PALETTES["heldout"].values()}
    assert all(tuple(np.round(o.rgba[:3], 3)) in colours for o in made.clip.scene)


def _matches(template: str, text: str) -> bool:
    import re

    pattern = re.escape(template)
    for key in ("side", "hand", "foot", "object"):
        pattern = pattern.replace(re.escape("{" + key + "}"), ".+")
    return re.fullmatch(pattern, text) is not None


def test_streams_mix_most_full_some_text_only_some_ego_only():
    config = SynthConfig()
    kinds = [choose_streams(clip_rng(0, i), config) for i in range(400)]
    assert 0.6 < kinds.count("full") / 400 < 0.8
    assert kinds.count("text") > 30 and kinds.count("ego") > 30
    halves = [choose_streams(clip_rng(0, i), SynthConfig(stream_mix=(0.5, 0.0, 0.5))) for i in range(400)]
    assert "text" not in halves and 150 < halves.count("ego") < 250
    text_only = synthesize_clip(0, 0, streams="text").clip
    assert text_only.has_text and not text_only.has_ego and not text_only.has_head
    ego_only = synthesize_clip(0, 0, streams="ego").clip
    assert ego_only.has_ego and ego_only.has_head and not ego_only.has_text and ego_only.labels


def test_bad_requests_are_refused():
    with pytest.raises(ValueError, match="skills must be 1 to 3 of"):
        synthesize_clip(0, 0, skills=("fly",))
    with pytest.raises(ValueError, match="streams must be 'full', 'text' or 'ego'"):
        synthesize_clip(0, 0, streams="audio")


@pytest.mark.slow
def test_dataset_is_the_same_with_one_or_two_workers_and_resumes(tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    synthesize_dataset(one, 4, seed=2, workers=1, progress=False)
    manifest, errors = synthesize_dataset(two, 4, seed=2, workers=2, progress=False)
    assert errors == [] and manifest.is_file()
    for i in range(4):
        a, b = read_clip(one / f"clip_{i:06d}.npz"), read_clip(two / f"clip_{i:06d}.npz")
        np.testing.assert_array_equal(a.pose_aa, b.pose_aa)
        assert a.texts == b.texts
    with pytest.raises(ValueError, match="made with seed 2 and another config"):
        synthesize_dataset(one, 4, seed=3, workers=1, progress=False)
    (one / "clip_000001.npz").unlink()
    synthesize_dataset(one, 4, seed=2, workers=1, progress=False)  # resumes: makes the missing clip
    np.testing.assert_array_equal(read_clip(one / "clip_000001.npz").pose_aa, read_clip(two / "clip_000001.npz").pose_aa)


def test_a_dataset_of_chosen_skills(tmp_path):
    config = SynthConfig(skills=("kick_ball", "wave"))
    for i in range(6):
        made = synthesize_clip(5, i, config)
        assert set(made.skills) - {"stand"} <= {"kick_ball", "wave"} and set(made.skills) - {"stand"}, made.skills
    with pytest.raises(ValueError, match=r"unknown skills \['fly'\]; the skills are bend_down, bow"):
        SynthConfig(skills=("kick_ball", "fly"))
    # a dataset written before SynthConfig had `skills` resumes as one of every skill
    import json

    synthesize_dataset(tmp_path, 1, seed=2, progress=False)
    info = json.loads((tmp_path / "synth.json").read_text())
    del info["config"]["skills"]
    (tmp_path / "synth.json").write_text(json.dumps(info))
    synthesize_dataset(tmp_path, 1, seed=2, progress=False)
    with pytest.raises(ValueError, match="another config"):
        synthesize_dataset(tmp_path, 1, seed=2, progress=False, config=config)
