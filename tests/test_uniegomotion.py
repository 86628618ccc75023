"""The UniEgoMotion baseline: the network, its checkpoint, training and DDPM sampling through the shared engine."""

import dataclasses

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from conftest import make_clip
from engine.baselines import UNIEGOMOTION_PRESETS, UniEgoMotion, UniEgoMotionConfig
from engine.baselines.uniegomotion import UniEgoMotionConfigError
from engine.batching import DataMixtureError, DataSource, TrainingData
from engine.checkpoint import MODEL_CLASSES, load_checkpoint, save_checkpoint
from engine.encoders import FeatureCache
from engine.generate import GenerateError, generate_motion
from engine.model import PRESETS, TripleStreamDiT, parameter_count
from engine.train import TrainConfig, TrainConfigError, train
from test_batching import T, write_dataset
from test_model import full_conditions

TINY = UniEgoMotionConfig(width=32, heads=2, n_blocks=2, t_max=T, max_image_frames=24)


def randomized(model, seed=0, std=0.2):
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.copy_(torch.randn(p.shape, generator=gen) * std)
    return model.eval()


@pytest.fixture(scope="module")
def setup():
    model = randomized(UniEgoMotion(TINY))
    gen = torch.Generator().manual_seed(2)
    x = torch.randn(2, T, 205, generator=gen)
    t = torch.tensor([3, 870])
    cond = full_conditions(TINY, n_valid=(T, 40), n_images=12)
    with torch.no_grad():
        reference = model(x, t, cond)
    return model, x, t, cond, reference


def run(model, x, t, cond):
    with torch.no_grad():
        return model(x, t, cond)


# ----------------------------------------------------------------------------- the network


def test_output_shape_and_timestep_types(setup):
    model, x, t, cond, reference = setup
    assert reference.shape == (2, T, 205) and torch.isfinite(reference).all()
    torch.testing.assert_close(run(model, x, t.float(), cond), reference)  # int or float timesteps
    assert not torch.allclose(run(model, x, torch.tensor([500, 500]), cond), reference)


def test_small_preset_matches_the_triple_stream_dit_small_in_size():
    ours, theirs = parameter_count(PRESETS["small"]), parameter_count(UNIEGOMOTION_PRESETS["small"], UniEgoMotion)
    print(f"parameters: TripleStreamDiT small {ours:,}, UniEgoMotion small {theirs:,} ({theirs / ours - 1:+.1%})")
    assert abs(theirs / ours - 1) < 0.2


def test_text_is_ignored(setup):
    model, x, t, cond, reference = setup
    gen = torch.Generator().manual_seed(5)
    other = cond.replace(text_visible=~cond.text_visible, text_tokens=torch.randn(cond.text_tokens.shape, generator=gen),
                         text_pooled=torch.randn(cond.text_pooled.shape, generator=gen))
    assert torch.equal(run(model, x, t, other), reference)
    assert not any("text" in name for name, _ in model.named_parameters())


def test_hidden_values_do_not_reach_the_output(setup):
    model, x, t, cond, reference = setup
    gen = torch.Generator().manual_seed(6)
    noise = lambda v: torch.randn(v.shape, generator=gen) * 100
    changed = cond.replace(
        motion_values=torch.where(cond.motion_visible[..., None], cond.motion_values, noise(cond.motion_values)),
        head_cue=torch.where(cond.head_visible[..., None], cond.head_cue, noise(cond.head_cue)),
        image_pooled=torch.where(cond.image_visible[..., None], cond.image_pooled, noise(cond.image_pooled)),
    )
    torch.testing.assert_close(run(model, x, t, changed), reference)
    # padded frames are never attended: sample 1's frames past 40 do not change its real frames
    x_pad = x.clone()
    x_pad[1, 40:] = 1e3
    torch.testing.assert_close(run(model, x_pad, t, cond)[1, :40], reference[1, :40])


def test_each_visible_stream_changes_the_output(setup):
    model, x, t, cond, reference = setup
    for field, mask in (("motion_values", "motion_visible"), ("head_cue", "head_visible"),
                        ("image_pooled", "image_visible")):
        values = getattr(cond, field)
        shifted = torch.where(getattr(cond, mask)[..., None], values + 1.0, values)
        assert not torch.allclose(run(model, x, t, cond.replace(**{field: shifted})), reference), field


def test_dropout_only_in_training_mode(setup):
    model, x, t, cond, reference = setup
    model.train()
    try:
        with torch.no_grad():
            a, b = model(x, t, cond), model(x, t, cond)
    finally:
        model.eval()
    assert not torch.equal(a, b)
    assert torch.equal(run(model, x, t, cond), reference)


def test_config_errors_say_the_numbers():
    with pytest.raises(UniEgoMotionConfigError, match=r"width=30 is not divisible by heads=4 \(remainder 2\)"):
        UniEgoMotionConfig(width=30, heads=4)
    with pytest.raises(UniEgoMotionConfigError, match=r"n_blocks must be a positive int, got 0"):
        UniEgoMotionConfig(n_blocks=0)
    with pytest.raises(UniEgoMotionConfigError, match=r"dropout must be in \[0, 1\), got 1.5"):
        UniEgoMotionConfig(dropout=1.5)
    with pytest.raises(UniEgoMotionConfigError, match=r"unknown UniEgoMotionConfig fields \['n_triple_blocks'\]"):
        UniEgoMotionConfig.from_dict({"n_triple_blocks": 2})
    assert UniEgoMotionConfig.from_dict(TINY.to_dict()) == TINY


def test_checkpoint_round_trip_gives_identical_outputs(setup, tmp_path):
    from engine.motion import Normalizer

    model, x, t, cond, reference = setup
    normalizer = Normalizer(np.zeros(205, np.float32), np.ones(205, np.float32), count=1)
    save_checkpoint(tmp_path / "ckpt", model, normalizer, step=7)
    loaded = load_checkpoint(tmp_path / "ckpt")
    assert type(loaded.model) is UniEgoMotion and loaded.model_config == TINY and loaded.step == 7
    assert MODEL_CLASSES["UniEgoMotion"] is UniEgoMotion
    assert torch.equal(run(loaded.model, x, t, cond), reference)


# ----------------------------------------------------------------------------- training and sampling


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("data"))  # 3 clips of 60 frames, only clip 0 with ego frames


@pytest.fixture(scope="module")
def data(dataset, tmp_path_factory):
    cache = FeatureCache(tmp_path_factory.mktemp("cache"))
    return TrainingData.load((DataSource(str(dataset)),), t_max=T, cache=cache, progress=False)


def config(dataset, **changes):
    values = {"data": (DataSource(str(dataset)),), "preset": "tiny", "model_class": "UniEgoMotion", "model": TINY,
              "steps": 4, "batch_size": 4, "lr": 1e-3, "log_every": 1, "ckpt_every": 1000}
    return TrainConfig(**{**values, **changes})


@pytest.fixture(scope="module")
def trained(dataset, data, tmp_path_factory):
    return train(config(dataset, steps=40), tmp_path_factory.mktemp("run"), progress=False, data=data)


def test_trains_with_falling_loss(trained):
    losses = trained.losses
    assert len(losses) == 40 and np.isfinite(losses).all()
    assert np.mean(losses[-5:]) < 0.7 * np.mean(losses[:5]), (losses[:5], losses[-5:])
    loaded = load_checkpoint(trained.checkpoint)
    assert type(loaded.model) is UniEgoMotion and loaded.train_config["model_class"] == "UniEgoMotion"


def test_only_windows_with_ego_frames_are_drawn(data, dataset):
    assert config(dataset).draws_ego_windows_only and not config(dataset, ego_windows_only=False).draws_ego_windows_only
    assert not TrainConfig(data=(DataSource(str(dataset)),), preset="tiny").draws_ego_windows_only
    specs = data.draw(np.random.default_rng(0), 64, ego_windows_only=True)
    assert all(data.records[s.dataset][s.window].image_tokens is not None for s in specs)
    assert any(r.image_tokens is None for r in data.records[0])  # the filter had something to drop
    no_ego = TrainingData(data.sources, [[dataclasses.replace(r, image_tokens=None) for r in data.records[0]]],
                          data.texts, T)
    with pytest.raises(DataMixtureError, match=r"trains only on windows with egocentric frames, and none of"):
        no_ego.draw(np.random.default_rng(0), 4, ego_windows_only=True)


def test_resume_continues_with_identical_state(tmp_path, dataset, data):
    """Dropout draws from torch's global generator, which the training state now carries."""
    straight = train(config(dataset, steps=6, ckpt_every=3), tmp_path / "a", progress=False, data=data)
    train(config(dataset, steps=3), tmp_path / "b", progress=False, data=data)
    resumed = train(config(dataset, steps=6), tmp_path / "b", resume=True, progress=False, data=data)
    assert resumed.step == 6 and resumed.losses == straight.losses[3:]
    a, b = load_file(straight.checkpoint / "model.safetensors"), load_file(resumed.checkpoint / "model.safetensors")
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_train_config_errors(dataset):
    with pytest.raises(TrainConfigError, match=r"unknown preset 'huge' of UniEgoMotion; the presets are"):
        config(dataset, preset="huge", model=None)
    with pytest.raises(TrainConfigError, match=r"TrainConfig.model is a ModelConfig, but UniEgoMotion is sized by a "
                                               r"UniEgoMotionConfig"):
        config(dataset, model=PRESETS["tiny"])
    assert config(dataset, model=None, preset="small").model_config == UNIEGOMOTION_PRESETS["small"]


def test_generate_with_ddpm_gives_finite_motion_of_the_asked_length(trained):
    ckpt = load_checkpoint(trained.checkpoint)
    out = generate_motion(ckpt, "ignored prompt", None, steps=5, duration_s=1.5)
    assert out.n_frames == 45 and np.isfinite(out.pose_aa).all() and np.isfinite(out.trans).all()
    clip = make_clip(n_frames=60, seed=0)
    clip = clip.replace(ego_frames=None, ego_features=np.random.default_rng(0).normal(
        size=(len(clip.ego_times_s), 1280)).astype(np.float32))
    recon = generate_motion(ckpt, None, clip, task="recon", steps=3, sampler="ddpm", duration_s=2.0)
    assert recon.n_frames == 60 and np.isfinite(recon.pose_aa).all()
    a = generate_motion(ckpt, None, None, steps=4, duration_s=1.0, seed=3)
    b = generate_motion(ckpt, None, None, steps=4, duration_s=1.0, seed=3)
    np.testing.assert_array_equal(a.pose_aa, b.pose_aa)


def test_sampler_must_fit_the_objective(trained, tmp_path):
    ckpt = load_checkpoint(trained.checkpoint)
    for sampler in ("euler", "heun"):
        with pytest.raises(GenerateError, match=rf"--sampler {sampler} does not fit this checkpoint: it holds a DDPM "
                                                r"\(x0-prediction\) model; use --sampler ddpm"):
            generate_motion(ckpt, None, None, steps=2, sampler=sampler, duration_s=1.0)
    with pytest.raises(GenerateError, match=r"--steps 1001 is more than the DDPM schedule's 1000 timesteps"):
        generate_motion(ckpt, None, None, steps=1001, duration_s=1.0)
    with pytest.raises(GenerateError, match=r"samples without classifier-free guidance"):
        generate_motion(ckpt, None, None, steps=2, guidance=2.0, duration_s=1.0)
    save_checkpoint(tmp_path / "flow", TripleStreamDiT(PRESETS["tiny"]), ckpt.normalizer)
    flow = load_checkpoint(tmp_path / "flow")
    with pytest.raises(GenerateError, match=r"--sampler ddpm does not fit this checkpoint: it holds a flow-matching "
                                            r"model; use --sampler euler or heun"):
        generate_motion(flow, None, None, steps=2, sampler="ddpm", duration_s=1.0)


def test_cli_trains_uniegomotion(tmp_path, dataset, monkeypatch, capsys):
    from app.cli import main

    monkeypatch.setenv("EGOPRIMO_CACHE", str(tmp_path / "cache"))
    run = tmp_path / "run"
    assert main(["train", "--model", "uniegomotion", "--data", str(dataset), "--preset", "tiny", "--steps", "2",
                 "--batch-size", "2", "--out", str(run), "--threads", "1"]) == 0
    assert str(run / "checkpoint") in capsys.readouterr().out
    loaded = load_checkpoint(run / "checkpoint")
    assert type(loaded.model) is UniEgoMotion and loaded.model_config == UNIEGOMOTION_PRESETS["tiny"]
    out = tmp_path / "m.npz"
    assert main(["generate", "--prompt", "x", "--checkpoint", str(run / "checkpoint"), "--steps", "2", "--duration",
                 "1", "--out", str(out), "--threads", "1"]) == 0
    assert "2 ddpm steps" in capsys.readouterr().out and out.is_file()
