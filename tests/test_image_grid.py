"""Image grid tokens (ModelConfig.image_grid = g): each ego frame adds g x g spatial cells
beside its frame token, through training (batching), fine-tuning from a model without
them, generation, the streaming engine's encoder and evaluation."""

import dataclasses

import numpy as np
import pytest
import torch

from conftest import make_clip
from engine.batching import DataMixtureError, DataSource, SampleSpec, TrainingData, ego_tokens
from engine.checkpoint import load_checkpoint
from engine.data.clip import TextSegment, write_clip
from engine.data.dataset import build_manifest, write_manifest
from engine.encoders import FeatureCache, ImageEncoder
from engine.errors import ManifestError
from engine.evaluation import load_eval_clips
from engine.generate import generate_motion
from engine.model import ModelConfig, ModelConfigError, TripleStreamDiT
from engine.model_process import InProcessModel
from engine.train import TrainConfig, can_init_from, fitted_state, train

T = 90
POOLED = ModelConfig(width=32, heads=2, n_triple_blocks=1, n_single_blocks=1, t_max=T, max_image_frames=30)
GRID = dataclasses.replace(POOLED, image_grid=2)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return FeatureCache(tmp_path_factory.mktemp("cache"))


@pytest.fixture(scope="module")
def encoder(cache):
    return ImageEncoder(cache=cache)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    names = []
    for i in range(2):
        clip = make_clip(n_frames=T, seed=i)
        write_clip(clip.replace(texts=[TextSegment(0.0, clip.duration_s, f"walk forward {i}")]), root / f"c{i}.npz")
        names.append(f"c{i}.npz")
    write_manifest(build_manifest(root, splits={n: "train" for n in names}, progress=False).manifest)
    return root


@pytest.fixture(scope="module")
def grid_data(dataset, cache, encoder):
    return TrainingData.load((DataSource(str(dataset)),), t_max=T, cache=cache, image_encoder=encoder,
                             progress=False, image_grid=2)


@pytest.fixture(scope="module")
def grid_checkpoint(dataset, grid_data, tmp_path_factory):
    """A grid model fine-tuned for 2 steps from a pooled-only one (--init)."""
    run = tmp_path_factory.mktemp("runs")
    pooled_data = TrainingData.load((DataSource(str(dataset)),), t_max=T, progress=False,
                                    image_encoder=ImageEncoder(cache=FeatureCache(run / "cache")))
    base = train(_config(dataset, POOLED), run / "pooled", progress=False, data=pooled_data)
    tuned = train(_config(dataset, GRID), run / "grid", init=base.checkpoint, progress=False, data=grid_data)
    return load_checkpoint(base.checkpoint), load_checkpoint(tuned.checkpoint)


def _config(dataset, model):
    return TrainConfig(data=(DataSource(str(dataset)),), preset="tiny", model=model, steps=2, batch_size=2, lr=1e-3,
                       log_every=1, ckpt_every=1000)


def test_tokens_are_the_frame_token_then_the_cells_from_frames_or_from_features(encoder):
    clip = make_clip(n_frames=T)
    n = len(clip.ego_times_s)
    assert ego_tokens(clip, lambda: encoder).shape == (n, 1, 1280)
    tokens = ego_tokens(clip, lambda: encoder, grid=2)  # (N, 1 + 4, 1280)
    cells = encoder.encode(clip.ego_frames, grid=2).grid  # (N, 2, 2, 1280)
    assert tokens.shape == (n, 5, 1280)
    np.testing.assert_allclose(tokens[:, 1:], cells.reshape(n, 4, 1280))
    np.testing.assert_allclose(tokens[:, 0], cells.mean(axis=(1, 2)), rtol=1e-5, atol=1e-6)
    # a clip carrying those cells as its own features makes the very same tokens (the streaming path)
    carried = clip.replace(ego_frames=None, ego_features=cells)
    np.testing.assert_array_equal(ego_tokens(carried, lambda: pytest.fail("no encoder needed")), tokens[:, :1])
    np.testing.assert_array_equal(ego_tokens(carried, None, grid=2), tokens)
    pooled_only = clip.replace(ego_frames=None, ego_features=encoder.encode(clip.ego_frames).pooled)
    with pytest.raises(ManifestError, match=r"ego_features.*\(1280,\) per frame.*image_grid=2.*\(2, 2, 1280\)"):
        ego_tokens(pooled_only, None, grid=2)
    with pytest.raises(ModelConfigError, match="at most 7 x 7"):
        dataclasses.replace(POOLED, image_grid=8)


def test_batches_carry_each_frames_cells_at_its_time(grid_data):
    norm = grid_data.normalizer()
    record = grid_data.records[0][0]
    n = len(record.image_times_s)
    batch = grid_data.collate([SampleSpec(0, 0, "recon", None, True)], norm, GRID)
    assert batch.cond.image_grid.shape == (1, GRID.max_image_frames, 2, 2, 1280)
    np.testing.assert_array_equal(batch.cond.image_grid[0, :n].numpy(), record.image_tokens[:, 1:].reshape(n, 2, 2, 1280))
    np.testing.assert_array_equal(batch.cond.image_pooled[0, :n].numpy(), record.image_tokens[:, 0])
    with pytest.raises(DataMixtureError, match=r"encoded as 5 image tokens each, the model \(image_grid=0\) reads 1"):
        grid_data.collate([SampleSpec(0, 0, "recon", None, True)], norm, POOLED)


def test_a_pooled_model_starts_a_grid_model_whose_cells_start_as_the_frame_token():
    assert can_init_from(POOLED, GRID) and not can_init_from(GRID, POOLED)
    assert not can_init_from(GRID, dataclasses.replace(GRID, image_grid=3))
    torch.manual_seed(0)
    old = TripleStreamDiT(POOLED)
    with torch.no_grad():
        old.embed.image_slot_embed.normal_()
    new = TripleStreamDiT(GRID)
    new.load_state_dict(fitted_state(old.state_dict(), POOLED, GRID))
    slots = new.embed.image_slot_embed.detach()
    assert slots.shape == (5, 32) and torch.equal(slots, old.embed.image_slot_embed.detach().expand(5, -1))


def test_a_grid_checkpoint_generates_from_frames_and_from_the_streamed_cells(grid_checkpoint, encoder):
    pooled, tuned = grid_checkpoint
    assert tuned.model_config.image_grid == 2 and tuned.step == 2
    assert not torch.equal(tuned.model.embed.image_slot_embed[1], tuned.model.embed.image_slot_embed[2])  # learned
    clip = make_clip(n_frames=T)
    from_frames = generate_motion(tuned, "walk forward", clip, task="recon", steps=3, duration_s=3.0,
                                  image_encoder=encoder)
    # the streaming engine's encoder gives this model the cells of each frame; its clips carry them
    model = InProcessModel(tuned, image_encoder=encoder)
    streamed = np.stack([model.encode_image(frame) for frame in clip.ego_frames])  # (N, 2, 2, 1280)
    assert streamed.shape == (len(clip.ego_frames), 2, 2, 1280)
    assert InProcessModel(pooled, image_encoder=encoder).encode_image(clip.ego_frames[0]).shape == (1280,)
    from_cells = generate_motion(tuned, "walk forward", clip.replace(ego_frames=None, ego_features=streamed),
                                 task="recon", steps=3, duration_s=3.0)
    np.testing.assert_allclose(from_cells.pose_aa, from_frames.pose_aa, atol=1e-4)


def test_evaluation_gives_each_model_the_tokens_it_reads(dataset, encoder):
    (clip,) = load_eval_clips(dataset, "train", samples=1, image_encoder=encoder, progress=False, image_grids=(0, 2))
    assert clip.clip.ego_features.shape[1:] == (1280,) and clip.for_grid(0) is clip.clip
    assert clip.for_grid(2).ego_features.shape[1:] == (2, 2, 1280)


def test_cli_trains_a_grid_model_and_refuses_one_for_uniegomotion(dataset, tmp_path, capsys):
    from app.cli import main

    out = tmp_path / "run"
    assert main(["train", "--data", str(dataset), "--preset", "tiny", "--image-grid", "2", "--steps", "1",
                 "--batch-size", "2", "--out", str(out)]) == 0
    assert load_checkpoint(out / "checkpoint").model_config.image_grid == 2
    assert f"checkpoint: {out / 'checkpoint'}" in capsys.readouterr().out
    assert main(["train", "--data", str(dataset), "--model", "uniegomotion", "--preset", "tiny", "--image-grid", "2",
                 "--steps", "1", "--out", str(tmp_path / "u")]) == 1
    assert "--image-grid: uniegomotion reads pooled image features only" in capsys.readouterr().err
