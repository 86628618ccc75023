import dataclasses
import json

import pytest
import torch
from safetensors.torch import load_file, save_file

from engine.model import (
    PRESETS, SINGLE_CONCAT_PRESETS, Conditions, ConditionsError, ModelConfig, ModelConfigError, SingleStreamConcatDiT, TripleStreamBlock,
    TripleStreamDiT, apply_rope, parameter_count, rope_angles,
)

TINY = PRESETS["tiny"]
TINY_GRID = dataclasses.replace(TINY, image_grid=2)


def randomized(model, seed=0, std=0.2):
    """The model with every parameter random, so no zero-initialised path hides a leak."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.copy_(torch.randn(p.shape, generator=gen) * std)
    return model.eval()


def full_conditions(config, batch=2, n_valid=(200, 150), n_images=20, text_len=6, seed=1):
    """Conditions with every stream present and about half of everything visible."""
    gen = torch.Generator().manual_seed(seed)
    T, g = config.t_max, config.image_grid
    cond = Conditions.hidden(config, batch, n_images=n_images, text_len=text_len)
    padding = torch.stack([torch.arange(T) < n for n in n_valid])
    return cond.replace(
        padding_mask=padding,
        motion_visible=(torch.arange(T) < 60).expand(batch, T).clone(),
        motion_values=torch.randn(batch, T, config.motion_dim, generator=gen),
        head_cue=torch.randn(batch, T, config.head_cue_dim, generator=gen),
        head_visible=torch.rand(batch, T, generator=gen) < 0.5,
        image_pooled=torch.randn(batch, n_images, config.image_dim, generator=gen),
        image_visible=torch.rand(batch, n_images, generator=gen) < 0.5,
        text_tokens=torch.randn(batch, text_len, config.text_token_dim, generator=gen),
        text_token_mask=torch.arange(text_len).expand(batch, text_len) < 4,
        text_pooled=torch.randn(batch, config.text_dim, generator=gen),
        text_visible=torch.tensor([True, False]),
        image_grid=torch.randn(batch, n_images, g, g, config.image_dim, generator=gen) if g else None,
    )


def inputs(config, batch=2, seed=2):
    gen = torch.Generator().manual_seed(seed)
    return torch.randn(batch, config.t_max, config.motion_dim, generator=gen), torch.rand(batch, generator=gen)


@pytest.fixture(scope="module", params=[TINY, TINY_GRID], ids=["pooled", "grid"])
def setup(request):
    config = request.param
    model = randomized(TripleStreamDiT(config))
    x, tau = inputs(config)
    cond = full_conditions(config)
    with torch.no_grad():
        reference = model(x, tau, cond)
    return config, model, x, tau, cond, reference


def run(model, x, tau, cond):
    with torch.no_grad():
        return model(x, tau, cond)


# ----------------------------------------------------------------------------- shapes and init


@pytest.mark.parametrize("name,batch", [("tiny", 2), ("small", 1)])
def test_forward_shape_each_preset(name, batch):
    config = PRESETS[name]
    model = TripleStreamDiT(config)
    x, tau = inputs(config, batch)
    out = run(model, x, tau, full_conditions(config, batch, n_valid=(240, 100)[:batch]).replace(
        text_visible=torch.ones(batch, dtype=torch.bool)))
    assert out.shape == (batch, 240, 205)


@pytest.mark.parametrize("model_cls", [TripleStreamDiT, SingleStreamConcatDiT])
def test_initial_output_is_exactly_zero(model_cls):
    model = model_cls(TINY_GRID)
    x, tau = inputs(TINY_GRID)
    assert torch.equal(run(model, x, tau, full_conditions(TINY_GRID)), torch.zeros(2, 240, 205))


def test_ablation_model_runs_and_learns_from_conditions():
    model = randomized(SingleStreamConcatDiT(TINY))
    x, tau = inputs(TINY)
    cond = full_conditions(TINY)
    out = run(model, x, tau, cond)
    assert out.shape == (2, 240, 205) and torch.isfinite(out).all()
    assert not torch.equal(out, run(model, x, tau, cond.replace(image_pooled=cond.image_pooled + 1)))
    assert not hasattr(model, "triple_blocks") and len(model.single_blocks) == 2


def test_block_names_each_streams_parts():
    names = {n.split(".")[0] for n, _ in TripleStreamBlock(TINY).named_parameters()}
    for stream in ("motion", "image", "text"):
        for part in ("mod", "attn", "mlp"):
            assert f"{stream}_{part}" in names


# ----------------------------------------------------------------------------- hidden streams cannot leak


def test_visible_conditions_do_change_the_output(setup):
    config, model, x, tau, cond, reference = setup
    changes = {
        "image_pooled": cond.image_pooled + 1, "head_cue": cond.head_cue + 1,
        "motion_values": cond.motion_values + 1, "text_tokens": cond.text_tokens + 1,
        "text_pooled": cond.text_pooled + 1,
    }
    for field, value in changes.items():
        assert not torch.allclose(run(model, x, tau, cond.replace(**{field: value})), reference), field
    words = cond.text_tokens.clone()
    words[..., config.text_dim:] += 1  # MiniLM's embedding-layer half alone
    assert config.text_word_tokens and not torch.allclose(run(model, x, tau, cond.replace(text_tokens=words)), reference)


def test_hidden_image_features_cannot_change_the_output(setup):
    config, model, x, tau, cond, reference = setup
    hidden = ~cond.image_visible
    pooled = torch.where(hidden[..., None], torch.randn_like(cond.image_pooled) * 100, cond.image_pooled)
    changed = {"image_pooled": pooled}
    if config.image_grid:
        changed["image_grid"] = torch.where(hidden[..., None, None, None], cond.image_grid * -7 + 3, cond.image_grid)
    assert torch.equal(run(model, x, tau, cond.replace(**changed)), reference)


def test_hidden_text_cannot_change_the_output(setup):
    config, model, x, tau, cond, reference = setup  # sample 1's text is hidden
    tokens, pooled, token_mask = cond.text_tokens.clone(), cond.text_pooled.clone(), cond.text_token_mask.clone()
    tokens[1], pooled[1], token_mask[1] = 50.0, -3.0, True
    out = run(model, x, tau, cond.replace(text_tokens=tokens, text_pooled=pooled, text_token_mask=token_mask))
    assert torch.equal(out, reference)
    # and a visible text's padding tokens are never attended
    tokens = cond.text_tokens.clone()
    tokens[0, 4:] = 99.0
    assert torch.equal(run(model, x, tau, cond.replace(text_tokens=tokens)), reference)


def test_hidden_head_cues_cannot_change_the_output(setup):
    config, model, x, tau, cond, reference = setup
    cue = torch.where(cond.head_visible[..., None], cond.head_cue, torch.randn_like(cond.head_cue) * 100)
    assert torch.equal(run(model, x, tau, cond.replace(head_cue=cue)), reference)


def test_hidden_motion_frames_cannot_change_the_output(setup):
    config, model, x, tau, cond, reference = setup
    values = torch.where(cond.motion_visible[..., None], cond.motion_values, torch.full_like(cond.motion_values, 1e4))
    assert torch.equal(run(model, x, tau, cond.replace(motion_values=values)), reference)


def test_padded_frames_cannot_change_valid_outputs(setup):
    config, model, x, tau, cond, reference = setup
    pad = ~cond.padding_mask[..., None]  # (B, T, 1)
    out = run(model, torch.where(pad, torch.randn_like(x) * 100, x), tau, cond.replace(
        motion_values=torch.where(pad, -cond.motion_values * 50, cond.motion_values),
        motion_visible=cond.motion_visible | ~cond.padding_mask,
        head_cue=torch.where(pad, cond.head_cue + 20, cond.head_cue),
        head_visible=cond.head_visible | ~cond.padding_mask,
    ))
    valid = cond.padding_mask
    assert torch.equal(out[valid], reference[valid])


@pytest.mark.parametrize("model_cls", [TripleStreamDiT, SingleStreamConcatDiT])
def test_cutting_the_padded_tail_leaves_every_real_frame_as_it_was(setup, model_cls):
    config, _, x, tau, cond, _ = setup
    model = randomized(model_cls(config))
    reference = run(model, x, tau, cond)
    cut = cond.without_padded_tail()
    T = int(cond.padding_mask.sum(dim=1).max())
    assert cut.padding_mask.shape == (2, T) and cut.head_cue.shape == (2, T, config.head_cue_dim)
    out = run(model, x[:, :T], tau, cut)
    valid = cut.padding_mask
    assert torch.allclose(out[valid], reference[:, :T][valid], atol=1e-5)
    assert cut.image_pooled.shape == cond.image_pooled.shape  # image and text tokens are all kept


def test_all_hidden_is_one_unconditional_model():
    """With every stream hidden, the conditions' values do not matter at all."""
    model = randomized(TripleStreamDiT(TINY))
    x, tau = inputs(TINY)
    a = full_conditions(TINY, seed=1)
    b = full_conditions(TINY, seed=5)
    none = torch.zeros(2, 240, dtype=torch.bool)
    hide = dict(motion_visible=none, head_visible=none,
                image_visible=torch.zeros(2, 20, dtype=torch.bool), text_visible=torch.zeros(2, dtype=torch.bool))
    assert torch.equal(run(model, x, tau, a.replace(**hide)), run(model, x, tau, b.replace(**hide)))


# ----------------------------------------------------------------------------- RoPE


def test_rope_scores_depend_only_on_relative_position():
    gen = torch.Generator().manual_seed(0)
    q, k = torch.randn(2, 3, 7, 16, generator=gen), torch.randn(2, 3, 7, 16, generator=gen)
    positions = torch.rand(2, 7, generator=gen) * 240  # fractional motion-frame positions
    scores = []
    for shift in (0.0, 37.5, 1000.0):
        angles = rope_angles(positions + shift, 16, 10_000.0)
        scores.append(apply_rope(q, angles) @ apply_rope(k, angles).transpose(-1, -2))
    torch.testing.assert_close(scores[1], scores[0], atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(scores[2], scores[0], atol=1e-3, rtol=1e-3)
    assert not torch.allclose(scores[0], q @ k.transpose(-1, -2), atol=1e-3)  # RoPE did something


def test_rope_at_position_zero_is_identity():
    x = torch.randn(1, 2, 5, 8)
    assert torch.equal(apply_rope(x, rope_angles(torch.zeros(1, 5), 8, 10_000.0)), x)


def test_image_tokens_sit_at_their_timestamps():
    """Moving every image frame in time changes the output (its RoPE position is used)."""
    model = randomized(TripleStreamDiT(TINY))
    x, tau = inputs(TINY)
    cond = full_conditions(TINY).replace(image_visible=torch.ones(2, 20, dtype=torch.bool))
    out = run(model, x, tau, cond)
    assert not torch.allclose(out, run(model, x, tau, cond.replace(image_times_s=cond.image_times_s + 1.0)))


# ----------------------------------------------------------------------------- config, counts, round trip


def test_config_errors_say_the_numbers():
    with pytest.raises(ModelConfigError, match=r"width=100 is not divisible by heads=3"):
        ModelConfig(width=100, heads=3)
    with pytest.raises(ModelConfigError, match=r"head dim .* = 3 is odd"):
        ModelConfig(width=6, heads=2)
    with pytest.raises(ModelConfigError, match=r"unknown ModelConfig fields \['depth'\]"):
        ModelConfig.from_dict({"depth": 3})


def test_conditions_errors_name_the_field():
    model = TripleStreamDiT(TINY)
    x, tau = inputs(TINY)
    cond = full_conditions(TINY)
    with pytest.raises(ConditionsError, match=r"Conditions.head_cue has shape \(2, 240, 17\)"):
        model(x, tau, cond.replace(head_cue=cond.head_cue[..., :17]))
    with pytest.raises(ConditionsError, match=r"image_grid is None"):
        TripleStreamDiT(TINY_GRID)(x, tau, full_conditions(TINY))


def test_parameter_counts():
    counts = {name: parameter_count(config) for name, config in PRESETS.items()}
    assert 100_000 <= counts["tiny"] <= 300_000
    assert 8_000_000 <= counts["small"] <= 12_000_000  # 256 wide: at least the 205 motion features
    assert 0.9e9 <= counts["paper"] <= 1.3e9  # "near 1B" at 1024 wide, 16 + 16 blocks
    assert counts["tiny"] == sum(p.numel() for p in TripleStreamDiT(TINY).parameters())
    assert parameter_count(TINY, SingleStreamConcatDiT) < counts["tiny"]  # tiny: the same depth, for tests
    for name in ("small", "paper"):  # the ablation's own presets: the DiT's count, for an equal budget
        single = parameter_count(SINGLE_CONCAT_PRESETS[name], SingleStreamConcatDiT)
        assert 0.95 < single / counts[name] < 1.05, (name, single, counts[name])
        assert SingleStreamConcatDiT.presets[name] is SINGLE_CONCAT_PRESETS[name]


def test_save_load_round_trip_gives_identical_outputs(tmp_path, setup):
    config, model, x, tau, cond, reference = setup
    save_file(model.state_dict(), tmp_path / "model.safetensors")
    (tmp_path / "config.json").write_text(json.dumps(config.to_dict()))
    loaded = TripleStreamDiT(ModelConfig.from_dict(json.loads((tmp_path / "config.json").read_text())))
    loaded.load_state_dict(load_file(tmp_path / "model.safetensors"))
    assert loaded.config == config
    assert torch.equal(run(loaded.eval(), x, tau, cond), reference)


def test_the_default_presets_output_layer_can_span_every_motion_feature():
    # a Linear(width -> 205) output spans at most `width` directions: narrower presets leave noise behind
    from engine.model import PRESETS

    for name in ("small", "paper"):
        assert PRESETS[name].width >= PRESETS[name].motion_dim, name
