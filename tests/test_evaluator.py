import json
import shutil

import numpy as np
import pytest
import torch
from conftest import walking_motion
from safetensors.torch import load_file, save_file

from app.cli import main
from engine import skeleton as sk
from engine.data.clip import write_clip
from engine.data.dataset import build_manifest, write_manifest
from engine.errors import EgoPriMoError
from engine.evaluator import (
    EVALUATOR_PRESETS,
    Evaluator,
    EvaluatorConfig,
    EvaluatorConfigError,
    EvaluatorError,
    TextMotionEvaluator,
    contrastive_loss,
    load_evaluator,
    save_evaluator,
    train_evaluator,
)
from engine.synth.world import SynthConfig, synthesize_clip, synthesize_dataset

SKILLS = ("walk_forward", "wave", "squat", "jump")
N_TRAIN = 12  # clips 0..11 train (3 per skill), 12..15 test (one per skill)
MICRO = EvaluatorConfig(width=32, heads=2, layers=1, text_layers=1, ffn=64)  # ~6 s for 150 CPU steps


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def skill_clips(tmp_path_factory):
    """16 text-only synthetic clips of one skill each, written as a dataset: (folder, [(skill, clip)])."""
    root = tmp_path_factory.mktemp("skills")
    made, splits = [], {}
    for i in range(N_TRAIN + len(SKILLS)):
        skill = SKILLS[i % len(SKILLS)]
        clip = synthesize_clip(0, i, skills=(skill,), streams="text").clip
        name = f"clip_{i:02d}.npz"
        write_clip(clip, root / name)
        splits[name] = "train" if i < N_TRAIN else "test"
        made.append((skill, clip))
    write_manifest(build_manifest(root, splits=splits, progress=False).manifest)
    return root, made


@pytest.fixture(scope="module")
def trained(skill_clips, tmp_path_factory):
    root, _ = skill_clips
    out = tmp_path_factory.mktemp("evaluator")
    result = train_evaluator([root], out, steps=150, batch_size=16, lr=1e-3, seed=0, progress=False,
                             config=MICRO, cache_dir=str(tmp_path_factory.mktemp("cache")))
    return result


def _joints(clip):
    return sk.joints_from_pose(clip.pose_aa.astype(np.float64), clip.trans.astype(np.float64))


def test_presets_and_config_round_trip():
    for config in EVALUATOR_PRESETS.values():
        assert EvaluatorConfig.from_dict(config.to_dict()) == config
    small = EVALUATOR_PRESETS["small"]
    assert (small.width, small.heads, small.layers, small.ffn, small.latent, small.max_frames) == (256, 4, 4, 1024, 256, 160)
    with pytest.raises(EvaluatorConfigError, match="width=30 must be a multiple of heads=4"):
        EvaluatorConfig(width=30)
    with pytest.raises(EvaluatorConfigError, match="unknown EvaluatorConfig fields \\['depth'\\]"):
        EvaluatorConfig.from_dict({"depth": 3})


def test_trained_evaluator_retrieves_the_skill_of_its_text(trained, skill_clips):
    _, made = skill_clips
    evaluator = load_evaluator(trained.out_dir)
    texts = [clip.texts[0].text for _, clip in made]  # the skill's own narration (a jump clip ends with "stand")
    skills = np.array([skill for skill, _ in made])
    sim = evaluator.embed_text(texts) @ evaluator.embed_motion([_joints(c) for _, c in made]).T  # (16, 16)
    hit = skills[sim.argmax(axis=1)] == skills  # top-1 motion has the text's skill; chance is 1/4
    assert hit[:N_TRAIN].mean() >= 0.75, f"train texts: {hit[:N_TRAIN].mean():.2f} of top-1 motions share the skill"
    assert hit[N_TRAIN:].mean() >= 0.5, f"held-out texts: {hit[N_TRAIN:].mean():.2f}"
    assert trained.losses[-1] < 0.5 * trained.losses[0]

    log = (trained.out_dir / "loss.csv").read_text().splitlines()
    assert log[0] == "step,loss,samples_per_s,elapsed_s" and log[-1].startswith("150,") and len(log) == 16
    retrieval = json.loads(trained.retrieval_path.read_text())
    assert retrieval == trained.retrieval
    # 4 held-out windows, and the jump clip's two narrated moments ("jump", then "stand") as crops of their own
    assert retrieval["split"] == "test" and retrieval["n_motions"] == 6
    assert retrieval["n_queries"] == 6
    for key in ("R@1", "R@5", "R@10", "MedR", "R-precision top-1", "R-precision top-2", "R-precision top-3"):
        assert np.isfinite(retrieval[key])
    assert retrieval["R@10"] == 1.0 and retrieval["r_precision_batch"] == 6  # fewer than 32 held-out samples


def test_save_load_round_trip_gives_identical_embeddings(tmp_path):
    torch.manual_seed(0)
    model = TextMotionEvaluator(MICRO)
    rng = np.random.default_rng(0)
    model.set_statistics(rng.normal(size=263), rng.uniform(0.5, 2.0, size=263))
    before = Evaluator(model)
    save_evaluator(tmp_path / "ev", model, step=7, text_encoder_name="whatever")
    after = load_evaluator(tmp_path / "ev")
    motions = [_joints_of(walking_motion(90, seed=s)) for s in range(2)]
    np.testing.assert_array_equal(before.embed_motion(motions), after.embed_motion(motions))
    tokens = rng.normal(size=(3, 32, 384)).astype(np.float32)
    mask = np.arange(32)[None] < np.array([[5], [12], [32]])
    np.testing.assert_array_equal(before.embed_tokens(tokens, mask), after.embed_tokens(tokens, mask))
    for name, tensor in model.state_dict().items():
        assert torch.equal(after.model.state_dict()[name], tensor), name
    assert json.loads((tmp_path / "ev/config.json").read_text())["step"] == 7
    assert not list((tmp_path / "ev").glob(".*.tmp"))
    with pytest.raises(EvaluatorError, match=r"ev/config\.json: field 'encoders\.text': the evaluator was trained on whatever"):
        after.embed_text(["walk forward"])  # another MiniLM than the one it was trained with


def _joints_of(pose_trans):
    pose, trans = pose_trans
    return sk.joints_from_pose(pose.astype(np.float64), trans.astype(np.float64))


def test_embeddings_are_unit_norm_of_the_latent_size_and_ignore_padding(trained):
    evaluator = load_evaluator(trained.out_dir)
    short, long = _joints_of(walking_motion(45, seed=1)), _joints_of(walking_motion(300, seed=2))  # 300 > 160 rows
    motions = evaluator.embed_motion([short, long, short[:, :22]])
    texts = evaluator.embed_text(["walk forward", "wave with the right hand"])
    assert motions.shape == (3, 256) and texts.shape == (2, 256) and motions.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(motions, axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(texts, axis=1), 1.0, atol=1e-5)
    alone = evaluator.embed_motion([short])[0]  # no padding, against padded to the long motion's 160 rows
    np.testing.assert_allclose(motions[0], alone, atol=1e-5)
    np.testing.assert_allclose(motions[2], alone, atol=1e-6)  # 22 or 24 joints: the same features
    np.testing.assert_allclose(evaluator.embed_text(["walk forward"])[0], texts[0], atol=1e-5)


def _unit(x) -> torch.Tensor:
    return torch.nn.functional.normalize(torch.as_tensor(x, dtype=torch.float32), dim=-1)


def _infonce_by_hand(text, motion, dropped: set, temperature=0.1) -> float:
    """Mean of both directions' cross-entropies, the (row, column) pairs in `dropped` left out."""
    logits = (text @ motion.T / temperature).numpy().astype(np.float64)  # (B texts, B motions)
    total = 0.0
    for direction in (logits, logits.T):
        for i in range(len(direction)):
            keep = [j for j in range(len(direction)) if j == i or (i, j) not in dropped]
            total += np.log(np.exp(direction[i, keep]).sum()) - direction[i, i]
    return total / (2 * len(logits))


def test_near_duplicate_texts_are_not_negatives():
    rng = np.random.default_rng(0)
    text, motion = _unit(rng.normal(size=(4, 8))), _unit(rng.normal(size=(4, 8)))
    pooled = _unit(rng.normal(size=(4, 384)))  # random 384-d directions: cosines near 0
    pooled[1] = pooled[0]  # texts 0 and 1 are the same sentence
    loss = float(contrastive_loss(text, motion, pooled, temperature=0.1, near_duplicate_cos=0.8))
    assert loss == pytest.approx(_infonce_by_hand(text, motion, {(0, 1), (1, 0)}), rel=1e-5)
    assert loss < _infonce_by_hand(text, motion, set())  # fewer negatives, lower loss

    # the threshold is on the pooled cosine: 0.79 stays a negative, 0.81 does not
    base = pooled[0]
    other = torch.randn(384, generator=torch.Generator().manual_seed(3))
    other = _unit(other - (other @ base) * base)  # unit, orthogonal to text 0's
    for cos, dropped in ((0.79, set()), (0.81, {(0, 1), (1, 0)})):
        near = pooled.clone()
        near[1] = cos * base + np.sqrt(1 - cos**2) * other  # pooled cosine with text 0: cos
        assert float(contrastive_loss(text, motion, near)) == pytest.approx(
            _infonce_by_hand(text, motion, dropped), rel=1e-5), cos


def test_near_duplicate_mask_keeps_the_loss_finite_when_every_text_is_the_same():
    rng = np.random.default_rng(1)
    text = _unit(rng.normal(size=(3, 8)))
    pooled = _unit(torch.ones(3, 384))  # one sentence three times
    loss = contrastive_loss(text, text.clone(), pooled)
    assert float(loss) == pytest.approx(0.0, abs=1e-6)  # no negatives left: each row is its positive alone


def test_cli_trains_an_evaluator_end_to_end(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("EGOPRIMO_CACHE", str(tmp_path / "cache"))
    config = SynthConfig(stream_mix=(0.0, 1.0, 0.0), split_fractions=(0.5, 0.25, 0.25))  # text only: no rendering
    synthesize_dataset(tmp_path / "data", 6, seed=0, workers=1, config=config, progress=False)
    out = tmp_path / "ev"
    argv = ["train-evaluator", "--data", str(tmp_path / "data"), "--out", str(out), "--steps", "3",
            "--batch-size", "4", "--preset", "tiny", "--threads", "1", "--seed", "1"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    retrieval = json.loads((out / "retrieval.json").read_text())
    assert retrieval["split"] in ("test", "val") and retrieval["n_motions"] >= 1
    assert f"retrieval:  {out / 'retrieval.json'}" in printed and f"evaluator:  {out}" in printed
    assert "R@1" in printed and "MedR" in printed
    config_json = json.loads((out / "config.json").read_text())
    assert config_json["format"] == "egoprimo-evaluator-v1" and config_json["step"] == 3
    assert config_json["evaluator_config"] == EVALUATOR_PRESETS["tiny"].to_dict()
    assert load_evaluator(out).embed_text(["walk forward"]).shape == (1, 256)


def test_cli_on_a_folder_without_a_manifest_is_a_one_line_error(tmp_path, capsys):
    assert main(["train-evaluator", "--data", str(tmp_path), "--out", str(tmp_path / "ev"), "--steps", "1"]) == 1
    err = capsys.readouterr().err
    assert "manifest.json" in err and "Traceback" not in err


def test_malformed_evaluator_folders_raise_a_typed_error_naming_the_file(trained, tmp_path):
    with pytest.raises(EvaluatorError, match="no such evaluator folder"):
        load_evaluator(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(EvaluatorError, match=r"empty/config\.json: field '<file>': missing"):
        load_evaluator(tmp_path / "empty")

    bad = tmp_path / "bad"
    shutil.copytree(trained.out_dir, bad)
    config = json.loads((bad / "config.json").read_text())
    (bad / "config.json").write_text(json.dumps({**config, "format": "egoprimo-checkpoint-v1"}))
    with pytest.raises(EvaluatorError, match=r"bad/config\.json: field 'format': 'egoprimo-checkpoint-v1' is not"):
        load_evaluator(bad)
    (bad / "config.json").write_text(json.dumps({**config, "evaluator_config": {**config["evaluator_config"], "heads": 3}}))
    with pytest.raises(EvaluatorError, match=r"config\.json: field 'evaluator_config': .*multiple of heads=3"):
        load_evaluator(bad)
    (bad / "config.json").write_text(json.dumps(config))

    weights = load_file(str(bad / "model.safetensors"))
    weights["motion_mean"] = torch.zeros(200)
    save_file(weights, str(bad / "model.safetensors"))
    with pytest.raises(EvaluatorError, match=r"model\.safetensors: field 'motion_mean': shape \(200,\)"):
        load_evaluator(bad)
    (bad / "model.safetensors").write_bytes(b"junk")
    with pytest.raises(EvaluatorError, match=r"model\.safetensors: field '<file>': not a readable safetensors"):
        load_evaluator(bad)
    (bad / "model.safetensors").unlink()
    with pytest.raises(EvaluatorError, match=r"model\.safetensors: field '<file>': missing"):
        load_evaluator(bad)
    assert issubclass(EvaluatorError, EgoPriMoError)
