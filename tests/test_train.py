import dataclasses

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from engine.batching import DataSource, SampleSpec, TrainingData
from engine.checkpoint import load_checkpoint, load_training_state
from engine.encoders import FeatureCache
from engine.errors import CheckpointError
from engine.flow import sample_euler
from engine.metrics import mpjpe_m
from engine.model import ModelConfig, TripleStreamDiT
from engine.motion import joints_from_features
from engine.train import TrainConfig, TrainConfigError, can_init_from, train, fitted_state
from test_batching import T, write_dataset
from test_model import full_conditions, inputs, randomized

# 32-frame windows (1.1 s: 11 ego frames at 10 fps) keep CPU steps cheap; width 256 > 205 features, so the
# network can carry x_tau through
OVERFIT_T = 32
OVERFIT = ModelConfig(width=256, heads=4, n_triple_blocks=1, n_single_blocks=1, t_max=OVERFIT_T, max_image_frames=12)
SMALL = ModelConfig(width=32, heads=2, n_triple_blocks=1, n_single_blocks=1, t_max=T, max_image_frames=24)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("data"))


@pytest.fixture(scope="module")
def data(dataset, tmp_path_factory):
    cache = FeatureCache(tmp_path_factory.mktemp("cache"))
    return TrainingData.load((DataSource(str(dataset)),), t_max=T, cache=cache, progress=False)


def config(dataset, **changes):
    values = dict(data=(DataSource(str(dataset)),), preset="tiny", model=SMALL, steps=4, batch_size=4, lr=1e-3,
                  log_every=1, ckpt_every=1000)
    return TrainConfig(**{**values, **changes})


def test_writes_the_run_folder(tmp_path, dataset, data):
    result = train(config(dataset), tmp_path / "run", progress=False, data=data)
    assert result.step == 4 and len(result.losses) == 4 and np.isfinite(result.losses).all()
    assert result.plot.stat().st_size > 1000 and result.log.read_text().count("\n") == 5
    loaded = load_checkpoint(result.checkpoint)
    assert loaded.step == 4 and loaded.model_config == SMALL and loaded.train_config["lr"] == 1e-3
    assert loaded.encoders == data.encoders and loaded.has_training_state
    assert (tmp_path / "run" / "train_config.json").is_file()


def test_resume_continues_with_identical_state(tmp_path, dataset, data):
    straight = train(config(dataset, steps=6, ckpt_every=3), tmp_path / "a", progress=False, data=data)
    train(config(dataset, steps=3), tmp_path / "b", progress=False, data=data)
    with open(tmp_path / "b" / "loss.csv", "a") as f:
        f.write("4,9.9,1,1\n")  # logged after the checkpoint by a run that then died: dropped on resume
    resumed = train(config(dataset, steps=6), tmp_path / "b", resume=True, progress=False, data=data)
    assert resumed.step == 6 and len(resumed.losses) == 3
    assert resumed.losses == straight.losses[3:]
    for name in ("model.safetensors",):
        a, b = load_file(straight.checkpoint / name), load_file(resumed.checkpoint / name)
        assert all(torch.equal(a[k], b[k]) for k in a)
    state_a, state_b = load_training_state(straight.checkpoint), load_training_state(resumed.checkpoint)
    assert all(torch.equal(state_a["model"][k], state_b["model"][k]) for k in state_a["model"])
    assert state_a["numpy_rng"] == state_b["numpy_rng"]
    assert resumed.log.read_text().count("\n") == 7  # header + 6 steps


def test_init_fine_tunes_from_a_checkpoint_and_keeps_its_statistics(tmp_path, dataset, data):
    base = train(config(dataset), tmp_path / "base", progress=False, data=data)
    tuned = train(config(dataset, steps=2), tmp_path / "tuned", init=base.checkpoint, progress=False, data=data)
    a, b = load_checkpoint(base.checkpoint), load_checkpoint(tuned.checkpoint)
    np.testing.assert_array_equal(a.normalizer.mean, b.normalizer.mean)
    with pytest.raises(CheckpointError, match=r"config.json: field 'model_config': --init has a TripleStreamDiT"):
        train(config(dataset, model=None), tmp_path / "other", init=base.checkpoint, progress=False, data=data)


def test_init_adds_the_word_token_features_without_changing_the_model(tmp_path, dataset, data):
    """A checkpoint trained without MiniLM's embedding-layer features starts a model that reads
    them: the new input columns start at zero, so the outputs are the old model's exactly."""
    words = dataclasses.replace(SMALL, text_word_tokens=True)
    assert can_init_from(SMALL, words) and not can_init_from(words, SMALL)
    assert not can_init_from(SMALL, dataclasses.replace(words, width=64))
    old = randomized(TripleStreamDiT(SMALL))
    new = TripleStreamDiT(words)
    new.load_state_dict(fitted_state(old.state_dict(), SMALL, words))
    x, tau = inputs(words)
    cond = full_conditions(words, n_valid=(T, 30), n_images=24)
    with torch.no_grad():
        expected = old(x, tau, cond.replace(text_tokens=cond.text_tokens[..., :SMALL.text_token_dim]))
        assert torch.equal(new(x, tau, cond), expected)
    base = train(config(dataset), tmp_path / "base", progress=False, data=data)
    tuned = train(config(dataset, model=words, steps=1), tmp_path / "tuned", init=base.checkpoint, progress=False,
                  data=data)
    assert load_checkpoint(tuned.checkpoint).model_config == words
    with pytest.raises(CheckpointError, match="--init has a TripleStreamDiT"):
        train(config(dataset, model=SMALL, steps=1), tmp_path / "back", init=tuned.checkpoint, progress=False,
              data=data)


def test_training_standardizes_image_features_by_its_datas_statistics(tmp_path, dataset, data):
    """A model with image_standardize holds the training data's per-channel image mean and
    std, divides by them before its image projection, and keeps them through save and load."""
    mean, std = data.image_stats()  # (1280,) each
    tokens = np.concatenate([r.image_tokens.reshape(-1, 1280) for recs in data.records for r in recs
                             if r.image_tokens is not None])
    np.testing.assert_allclose(mean, tokens.mean(axis=0), rtol=1e-4, atol=1e-6)
    raw_std = tokens.std(axis=0)
    floor = 0.1 * np.median(raw_std)  # channels that hardly varied are not magnified beyond 10 / median std
    np.testing.assert_allclose(std, np.maximum(raw_std, floor), rtol=1e-3, atol=1e-6)
    assert 0 < (raw_std < floor).sum() < 1280 and std.min() == pytest.approx(floor, rel=1e-3)
    standard = dataclasses.replace(SMALL, image_standardize=True)
    result = train(config(dataset, model=standard, steps=1), tmp_path / "std", progress=False, data=data)
    embed = load_checkpoint(result.checkpoint).model.embed
    np.testing.assert_array_equal(embed.image_mean.numpy(), mean)
    np.testing.assert_array_equal(embed.image_std.numpy(), std)
    # the projection reads (x - mean) / std: a frame at the data's mean reads as zeros
    x, tau = inputs(standard)
    cond = full_conditions(standard, n_valid=(T, 30), n_images=24)
    at_mean = cond.replace(image_pooled=torch.from_numpy(mean).expand_as(cond.image_pooled).clone())
    with torch.no_grad():
        tokens_at_mean = embed(x, tau, at_mean).image
    zero_read = embed.image_in.bias + embed.image_slot_embed[0]  # (D,)
    visible = at_mean.image_visible[:, :, None].expand(-1, -1, zero_read.shape[0])
    assert torch.allclose(tokens_at_mean[visible], zero_read.expand_as(tokens_at_mean)[visible], atol=1e-5)


def test_init_adds_image_standardization_without_changing_the_model(tmp_path, dataset, data):
    """A checkpoint that read raw image features starts a standardising one whose projection
    has the statistics folded in, so its outputs are the old model's; it never goes back."""
    standard = dataclasses.replace(SMALL, image_standardize=True)
    assert can_init_from(SMALL, standard) and not can_init_from(standard, SMALL)
    rng = np.random.default_rng(0)
    stats = (rng.normal(0.2, 0.1, 1280).astype(np.float32), rng.uniform(0.05, 2.0, 1280).astype(np.float32))
    old = randomized(TripleStreamDiT(SMALL))
    new = TripleStreamDiT(standard)
    new.load_state_dict(fitted_state(old.state_dict(), SMALL, standard, stats))
    assert torch.equal(new.embed.image_std, torch.from_numpy(stats[1]))
    x, tau = inputs(standard)
    cond = full_conditions(standard, n_valid=(T, 30), n_images=24)
    with torch.no_grad():
        torch.testing.assert_close(new(x, tau, cond), old(x, tau, cond), rtol=1e-4, atol=1e-5)
    with pytest.raises(TrainConfigError, match="needs the data's image statistics"):
        fitted_state(old.state_dict(), SMALL, standard)
    base = train(config(dataset), tmp_path / "base", progress=False, data=data)
    tuned = train(config(dataset, model=standard, steps=1), tmp_path / "tuned", init=base.checkpoint,
                  progress=False, data=data)
    embed = load_checkpoint(tuned.checkpoint).model.embed
    np.testing.assert_array_equal(embed.image_mean.numpy(), data.image_stats()[0])
    with pytest.raises(CheckpointError, match="--init has a TripleStreamDiT"):
        train(config(dataset, model=SMALL, steps=1), tmp_path / "back", init=tuned.checkpoint, progress=False,
              data=data)


def test_errors_say_what_to_do(tmp_path, dataset):
    with pytest.raises(CheckpointError, match=r"field '<folder>': no checkpoint to resume in this run folder"):
        train(config(dataset), tmp_path / "empty", resume=True, progress=False)
    with pytest.raises(TrainConfigError, match=r"unknown preset 'huge'"):
        config(dataset, preset="huge")
    with pytest.raises(TrainConfigError, match=r"TrainConfig.steps must be an int >= 1, got 0"):
        config(dataset, steps=0)
    with pytest.raises(TrainConfigError, match=r"frame_difference_weight must be >= 0, got -1"):
        config(dataset, frame_difference_weight=-1.0)
    with pytest.raises(TrainConfigError, match=r"UniEgoMotion trains ddpm_x0: leave it at 0"):
        TrainConfig(data=(DataSource(str(dataset)),), model_class="UniEgoMotion", preset="tiny",
                    frame_difference_weight=1.0)


def test_cli_train_writes_checkpoint_log_and_plot(tmp_path, dataset, monkeypatch, capsys):
    from app.cli import main

    monkeypatch.setenv("EGOPRIMO_CACHE", str(tmp_path / "cache"))
    run = tmp_path / "run"
    assert main(["train", "--data", f"{dataset}:70", "--preset", "tiny", "--steps", "20", "--batch-size", "4",
                 "--out", str(run), "--threads", "2", "--ego-windows-only"]) == 0
    out = capsys.readouterr().out
    for path in (run / "checkpoint", run / "loss.csv", run / "loss.png"):
        assert path.exists() and str(path) in out
    loaded = load_checkpoint(run / "checkpoint")
    assert loaded.step == 20 and loaded.train_config["ego_windows_only"] is True  # the data-recipe ablation's flag


@pytest.mark.slow
def test_tiny_model_overfits_a_few_clips(tmp_path):
    """Loss falls 10x; Euler-50 reconstructions and forecasts reproduce the clips within 5 cm MPJPE."""
    dataset = write_dataset(tmp_path / "data", n_frames=OVERFIT_T - 4)  # one window a clip
    data = TrainingData.load((DataSource(str(dataset)),), t_max=OVERFIT_T, cache=FeatureCache(tmp_path / "cache"),
                             progress=False)
    cfg = config(dataset, model=OVERFIT, steps=600, batch_size=8, lr=3e-3, lr_schedule="cosine", text_dropout=0.0, ego_dropout=0.0,
                 log_every=50)
    result = train(cfg, tmp_path / "run", progress=False, data=data)
    first, last = np.mean(result.losses[:10]), np.mean(result.losses[-10:])
    assert last < first / 10, (first, last)
    ckpt = load_checkpoint(result.checkpoint)
    errors = {}
    for task in ("recon", "forecast"):
        for w, record in enumerate(data.records[0]):
            batch = data.collate([SampleSpec(0, w, task, record.text_ids[0], True)], ckpt.normalizer, ckpt.model_config)
            x0 = torch.randn(batch.x1.shape, generator=torch.Generator().manual_seed(w))
            with torch.no_grad():
                x = sample_euler(lambda x, tau: ckpt.model(x, tau, batch.cond), x0, 50,  # noqa: B023
                                 batch.cond.motion_visible, batch.x1)
            features = ckpt.normalizer.denormalize(x[0, : record.n_valid]).numpy()
            errors[task, w] = mpjpe_m(joints_from_features(features), joints_from_features(record.features))
    assert max(errors.values()) < 0.05, errors


def _ddp_worker(rank, world_size, port, data, normalizer, out_dir):
    """One gloo rank: its share of the global batch through DistributedDataParallel, then a 2-step train()."""
    import os

    import torch.distributed as dist
    from torch.nn.parallel import DistributedDataParallel

    from engine.train import draw_noise, setup_distributed, training_loss

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE=str(world_size),
                      LOCAL_RANK=str(rank))
    torch.set_num_threads(1)
    info = setup_distributed("cpu")
    assert (info.rank, info.world_size) == (rank, world_size) and dist.get_backend() == "gloo"
    model = _seeded_model()
    batch = data.sample_batch(np.random.default_rng(0), 4, normalizer, SMALL, rank=rank, world_size=world_size)
    x0, tau = draw_noise(torch.Generator().manual_seed(1), 4, T, 205, rank, world_size)
    ddp = DistributedDataParallel(model)  # kept alive through backward: its hooks all-reduce the gradients
    training_loss(ddp, batch, x0, tau).backward()
    if rank == 0:
        torch.save({n: p.grad for n, p in model.named_parameters()}, f"{out_dir}/grads.pt")
    train(config(data.sources[0].path, steps=2), f"{out_dir}/run", progress=False, data=data)
    dist.barrier()
    dist.destroy_process_group()


def _seeded_model():
    from engine.model import TripleStreamDiT

    torch.manual_seed(0)
    model = TripleStreamDiT(SMALL)
    with torch.no_grad():  # past the zero init, so every parameter has a gradient
        for p in model.parameters():
            p.add_(0.02 * torch.randn_like(p))
    return model


def test_frame_difference_weight_adds_its_term_to_eq1(data):
    from engine.flow import flow_matching_loss, frame_difference_loss, hold_visible, interpolate
    from engine.train import draw_noise, training_loss

    model = _seeded_model().eval()
    batch = data.sample_batch(np.random.default_rng(0), 4, data.normalizer(), SMALL)
    x0, tau = draw_noise(torch.Generator().manual_seed(1), 4, T, 205)
    with torch.no_grad():
        v = model(hold_visible(interpolate(x0, batch.x1, tau), batch.cond.motion_visible, batch.x1), tau, batch.cond)
        eq1 = flow_matching_loss(v, x0, batch.x1, batch.predict_mask, batch.padding_mask)
        diff = frame_difference_loss(v, x0, batch.x1, batch.predict_mask, batch.padding_mask)
        assert training_loss(model, batch, x0, tau).item() == pytest.approx(eq1.item(), rel=1e-6)
        got = training_loss(model, batch, x0, tau, frame_difference_weight=0.5).item()
    assert diff.item() > 0 and got == pytest.approx(eq1.item() + 0.5 * diff.item(), rel=1e-6)


def test_ddp_with_two_gloo_processes_matches_single_process_gradients(tmp_path, data):
    import socket

    import torch.multiprocessing as mp

    from engine.train import draw_noise, training_loss

    normalizer = data.normalizer()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    mp.spawn(_ddp_worker, args=(2, port, data, normalizer, str(tmp_path)), nprocs=2, join=True)

    model = _seeded_model()
    batch = data.sample_batch(np.random.default_rng(0), 4, normalizer, SMALL)
    x0, tau = draw_noise(torch.Generator().manual_seed(1), 4, T, 205)
    training_loss(model, batch, x0, tau).backward()
    ddp_grads = torch.load(tmp_path / "grads.pt")
    for name, p in model.named_parameters():
        torch.testing.assert_close(ddp_grads[name], p.grad, rtol=1e-4, atol=1e-7, msg=lambda m, n=name: f"{n}: {m}")
    assert load_checkpoint(tmp_path / "run" / "checkpoint").step == 2  # rank 0 wrote the DDP run
