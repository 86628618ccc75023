import json

import numpy as np
import pytest
import torch

from engine.checkpoint import (
    CHECKPOINT_FORMAT,
    export_checkpoint,
    load_checkpoint,
    load_training_state,
    save_checkpoint,
)
from engine.errors import CheckpointError
from engine.model import PRESETS, Conditions, SingleStreamConcatDiT, TripleStreamDiT
from engine.motion import FEATURE_DIM, Normalizer


def trained_like(cls=TripleStreamDiT, seed=0):
    """A tiny model with every weight random (the zero-initialised ones too), so outputs differ from zero."""
    torch.manual_seed(seed)
    model = cls(PRESETS["tiny"])
    with torch.no_grad():
        for p in model.parameters():
            p.normal_(0, 0.05)
    return model.eval()


def normalizer():
    rng = np.random.default_rng(0)
    return Normalizer.from_features([rng.normal(size=(50, FEATURE_DIM))])


def outputs(model):
    config = model.config
    g = torch.Generator().manual_seed(1)
    cond = Conditions.hidden(config, batch=2, n_valid=100)
    cond = cond.replace(text_visible=torch.tensor([True, False]), text_pooled=torch.randn(2, config.text_dim, generator=g))
    x = torch.randn(2, config.t_max, config.motion_dim, generator=g)
    with torch.no_grad():
        return model(x, torch.tensor([0.3, 0.7]), cond)


@pytest.mark.parametrize("cls", [TripleStreamDiT, SingleStreamConcatDiT])
def test_round_trip_gives_identical_outputs(tmp_path, cls):
    model, stats = trained_like(cls), normalizer()
    save_checkpoint(tmp_path / "ckpt", model, stats, step=7, train_config={"lr": 5e-5}, encoders={"text": "t@1"})
    loaded = load_checkpoint(tmp_path / "ckpt")
    assert type(loaded.model) is cls and loaded.model_config == model.config
    assert loaded.step == 7 and loaded.train_config == {"lr": 5e-5} and loaded.encoders == {"text": "t@1"}
    assert torch.equal(outputs(model), outputs(loaded.model))
    np.testing.assert_array_equal(loaded.normalizer.mean, stats.mean)
    np.testing.assert_array_equal(loaded.normalizer.std, stats.std)
    assert not loaded.has_training_state
    config = json.loads((tmp_path / "ckpt" / "config.json").read_text())
    assert config["format"] == CHECKPOINT_FORMAT and config["model_class"] == cls.__name__


def test_half_precision_is_close_and_smaller(tmp_path):
    model, stats = trained_like(), normalizer()
    save_checkpoint(tmp_path / "f32", model, stats)
    save_checkpoint(tmp_path / "f16", model, stats, half=True)
    size = lambda d: (tmp_path / d / "model.safetensors").stat().st_size  # noqa: E731
    assert size("f16") < 0.6 * size("f32")
    loaded = load_checkpoint(tmp_path / "f16")
    assert loaded.dtype == "float16"
    torch.testing.assert_close(outputs(loaded.model), outputs(model), atol=2e-2, rtol=2e-2)


def test_training_state_round_trip(tmp_path):
    state = {"step": 3, "rng": torch.get_rng_state(), "numpy": {"a": 1}}
    save_checkpoint(tmp_path / "c", trained_like(), normalizer(), training_state=state)
    assert load_checkpoint(tmp_path / "c").has_training_state
    back = load_training_state(tmp_path / "c")
    assert back["step"] == 3 and torch.equal(back["rng"], state["rng"])


def test_export_for_shipping_drops_the_training_state_and_halves_the_weights(tmp_path):
    model, stats = trained_like(), normalizer()
    save_checkpoint(tmp_path / "run", model, stats, step=12, train_config={"lr": 2e-4}, encoders={"text": "t@1"},
                    training_state={"step": 12})
    shipped = load_checkpoint(export_checkpoint(tmp_path / "run", tmp_path / "ship"))
    assert shipped.dtype == "float16" and not shipped.has_training_state
    assert shipped.step == 12 and shipped.train_config == {"lr": 2e-4} and shipped.encoders == {"text": "t@1"}
    torch.testing.assert_close(outputs(shipped.model), outputs(model), atol=2e-2, rtol=2e-2)
    with pytest.raises(CheckpointError, match="cannot be resumed"):
        load_training_state(tmp_path / "ship")


def _saved(tmp_path):
    save_checkpoint(tmp_path / "c", trained_like(), normalizer())
    return tmp_path / "c"


def test_missing_folder(tmp_path):
    with pytest.raises(CheckpointError, match=r"nope: field '<folder>': no such checkpoint folder"):
        load_checkpoint(tmp_path / "nope")


@pytest.mark.parametrize("name, message", [
    ("config.json", r"config.json: field '<file>': missing"),
    ("model.safetensors", r"model.safetensors: field '<file>': missing; the checkpoint has no weights"),
    ("stats.safetensors", r"stats.safetensors: field '<file>': missing; the checkpoint has no normalisation"),
])
def test_missing_file(tmp_path, name, message):
    folder = _saved(tmp_path)
    (folder / name).unlink()
    with pytest.raises(CheckpointError, match=message):
        load_checkpoint(folder)


def test_missing_training_state(tmp_path):
    with pytest.raises(CheckpointError, match=r"training_state.pt: field '<file>': missing; this checkpoint cannot be resumed"):
        load_training_state(_saved(tmp_path))


def _edit_config(folder, **changes):
    path = folder / "config.json"
    config = json.loads(path.read_text())
    config.update(changes)
    path.write_text(json.dumps(config))


def test_unknown_format_version(tmp_path):
    folder = _saved(tmp_path)
    _edit_config(folder, format="egoprimo-checkpoint-v9")
    with pytest.raises(CheckpointError, match=r"field 'format': 'egoprimo-checkpoint-v9' is not a checkpoint format"):
        load_checkpoint(folder)


def test_unknown_model_class(tmp_path):
    folder = _saved(tmp_path)
    _edit_config(folder, model_class="QuadStreamDiT")
    with pytest.raises(CheckpointError, match=r"field 'model_class': 'QuadStreamDiT' is not a known model class"):
        load_checkpoint(folder)


def test_bad_model_config(tmp_path):
    folder = _saved(tmp_path)
    _edit_config(folder, model_config={**PRESETS["tiny"].to_dict(), "heads": 3})
    with pytest.raises(CheckpointError, match=r"field 'model_config': ModelConfig.width=32 is not divisible by heads=3"):
        load_checkpoint(folder)


def test_config_weights_shape_mismatch(tmp_path):
    folder = _saved(tmp_path)
    _edit_config(folder, model_config={**PRESETS["tiny"].to_dict(), "width": 64})
    with pytest.raises(CheckpointError, match=r"model.safetensors: field '.+': shape \(\d+.*needs .*different models"):
        load_checkpoint(folder)


def test_config_weights_class_mismatch(tmp_path):
    folder = _saved(tmp_path)
    _edit_config(folder, model_class="SingleStreamConcatDiT")
    with pytest.raises(CheckpointError, match=r"model.safetensors: field 'single_blocks.1.*do not fit config.json's SingleStreamConcatDiT"):
        load_checkpoint(folder)


def test_unreadable_weights(tmp_path):
    folder = _saved(tmp_path)
    (folder / "model.safetensors").write_bytes(b"not safetensors")
    with pytest.raises(CheckpointError, match=r"model.safetensors: field '<file>': not a readable safetensors file"):
        load_checkpoint(folder)
