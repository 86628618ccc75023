import math

import numpy as np
import pytest
import torch

from engine.flow import flow_matching_loss, frame_difference_loss, guided_velocity, hold_visible, interpolate, sample_euler, sample_heun
from engine.model import PRESETS, Conditions, TripleStreamDiT


def test_interpolate_runs_from_noise_to_motion():
    x0, x1 = torch.randn(3, 5, 4), torch.randn(3, 5, 4)
    tau = torch.tensor([0.0, 0.25, 1.0])
    x = interpolate(x0, x1, tau)
    assert torch.equal(x[0], x0[0]) and torch.equal(x[2], x1[2])
    torch.testing.assert_close(x[1], 0.75 * x0[1] + 0.25 * x1[1])


def test_loss_is_eq1_by_hand():
    rng = np.random.default_rng(0)
    B, T, F = 3, 6, 4
    v, x0, x1 = (rng.normal(size=(B, T, F)) for _ in range(3))
    w = rng.random((B, T)) < 0.6
    p = np.arange(T)[None] < np.array([[6], [4], [2]])
    w[2] = False  # a sample with nothing predicted contributes 0
    eps = 1e-6
    per_sample = []
    for b in range(B):
        num = sum(w[b, t] * p[b, t] * np.sum((v[b, t] - (x1[b, t] - x0[b, t])) ** 2) for t in range(T))
        per_sample.append(num / (F * sum(w[b, t] * p[b, t] for t in range(T)) + eps))
    expected = np.mean(per_sample)
    t = lambda a: torch.tensor(a, dtype=torch.float64)  # noqa: E731
    got = flow_matching_loss(t(v), t(x0), t(x1), torch.tensor(w), torch.tensor(p), eps=eps)
    assert got.item() == pytest.approx(expected, rel=1e-12)


def test_loss_is_zero_for_the_true_velocity_and_ignores_masked_frames():
    x0, x1 = torch.randn(2, 8, 3), torch.randn(2, 8, 3)
    w = torch.ones(2, 8, dtype=torch.bool)
    p = torch.arange(8).expand(2, 8) < 5
    v = (x1 - x0).clone()
    v[:, 5:] = 1e6  # padding
    assert flow_matching_loss(v, x0, x1, w, p).item() == 0.0


def test_frame_difference_loss_by_hand():
    rng = np.random.default_rng(1)
    B, T, F = 3, 6, 4
    v, x0, x1 = (rng.normal(size=(B, T, F)) for _ in range(3))
    w = rng.random((B, T)) < 0.7
    w[0] = [False, True, True, False, True, True]  # two pairs: (1, 2) and (4, 5)
    p = np.arange(T)[None] < np.array([[6], [5], [3]])
    w[2] = [True, False, True, False, False, False]  # no two predicted frames in a row: 0
    e = v - (x1 - x0)
    eps = 1e-6
    per_sample = []
    for b in range(B):
        m = w[b] * p[b]
        num = sum(m[t] * m[t + 1] * np.sum((e[b, t + 1] - e[b, t]) ** 2) for t in range(T - 1))
        per_sample.append(num / (F * sum(m[t] * m[t + 1] for t in range(T - 1)) + eps))
    assert per_sample[2] == 0.0
    t = lambda a: torch.tensor(a, dtype=torch.float64)  # noqa: E731
    got = frame_difference_loss(t(v), t(x0), t(x1), torch.tensor(w), torch.tensor(p), eps=eps)
    assert got.item() == pytest.approx(np.mean(per_sample), rel=1e-12)
    # an error that is the same on every frame does not change from frame to frame
    same = t(x1 - x0) + 0.3
    assert frame_difference_loss(same, t(x0), t(x1), torch.ones(B, T), torch.ones(B, T)).item() == pytest.approx(0.0)


def test_hold_visible_needs_values():
    with pytest.raises(ValueError, match="without visible_values"):
        hold_visible(torch.zeros(1, 2, 3), torch.ones(1, 2, dtype=torch.bool), None)


@pytest.mark.parametrize("sampler", [sample_euler, sample_heun])
def test_one_step_is_exact_on_a_straight_path(sampler):
    x0, x1 = torch.randn(2, 10, 5), torch.randn(2, 10, 5)
    out = sampler(lambda x, tau: x1 - x0, x0, steps=1)
    torch.testing.assert_close(out, x1, atol=1e-6, rtol=0)


@pytest.mark.parametrize("sampler", [sample_euler, sample_heun])
@pytest.mark.parametrize("steps", [1, 3, 7])
def test_visible_frames_come_back_exactly(sampler, steps):
    visible = torch.arange(12).expand(2, 12) < 4
    values = torch.randn(2, 12, 5)
    out = sampler(lambda x, tau: torch.sin(x) + tau[:, None, None], torch.randn(2, 12, 5), steps, visible, values)
    assert torch.equal(out[visible], values[visible])
    assert not torch.equal(out[~visible], values[~visible])


def test_visible_frames_are_held_at_every_step():
    visible = torch.tensor([[True, False, False]])
    values = torch.full((1, 3, 2), 7.0)
    seen = []

    def velocity(x, tau):
        seen.append(x[0, 0].clone())
        return torch.ones_like(x)

    sample_heun(velocity, torch.zeros(1, 3, 2), 4, visible, values)
    assert len(seen) == 8 and all(torch.equal(s, values[0, 0]) for s in seen)


def test_heun_converges_faster_than_euler_on_a_curved_field():
    """dx/dtau = x: x(1) = e x(0); Euler's error falls as 1/n, Heun's as 1/n^2."""
    x_init = torch.ones(1, 1, 1, dtype=torch.float64)
    exact = math.e

    def error(sampler, n):
        return abs(sampler(lambda x, tau: x, x_init, n).item() - exact)

    for n in (4, 8, 16):
        assert error(sample_heun, n) < error(sample_euler, n) / 10
    assert error(sample_euler, 8) / error(sample_euler, 16) == pytest.approx(2, rel=0.1)
    assert error(sample_heun, 8) / error(sample_heun, 16) == pytest.approx(4, rel=0.1)


def test_guided_velocity_extrapolates_from_unconditional_in_one_batch():
    config = PRESETS["tiny"]
    torch.manual_seed(0)
    model = TripleStreamDiT(config).eval()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.05)
    uncond = Conditions.hidden(config, 2, n_valid=120, n_images=8, text_len=3)
    cond = uncond.replace(text_visible=torch.ones(2, dtype=torch.bool), text_pooled=torch.randn(2, 384))
    x, tau = torch.randn(2, 240, 205), torch.tensor([0.2, 0.7])
    calls = []

    def counted(x, tau, c):
        calls.append(x.shape[0])
        return model(x, tau, c)

    with torch.no_grad():
        v_c, v_u = model(x, tau, cond), model(x, tau, uncond)
        guided = guided_velocity(counted, cond, uncond, scale=2.5)(x, tau)
        torch.testing.assert_close(guided, v_u + 2.5 * (v_c - v_u), atol=1e-5, rtol=1e-5)
        assert calls == [4]  # both branches in one batch of 2B
        calls.clear()
        torch.testing.assert_close(guided_velocity(counted, cond, uncond, scale=1.0)(x, tau), v_c)
    assert calls == [2]  # scale 1 skips the unconditional branch
    with pytest.raises(ValueError, match=r"steps >= 1, got 0"):
        sample_euler(lambda x, tau: x, x, 0)


def test_samplers_drive_the_model_with_guidance():
    config = PRESETS["tiny"]
    model = TripleStreamDiT(config).eval()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.05)
    uncond = Conditions.hidden(config, 1, n_valid=120, n_images=8, text_len=3)
    cond = uncond.replace(text_visible=torch.ones(1, dtype=torch.bool), text_pooled=torch.randn(1, 384))
    visible = torch.arange(240)[None] < 30
    values = torch.randn(1, 240, 205)
    with torch.no_grad():
        out = sample_euler(guided_velocity(model, cond, uncond, 2.0), torch.randn(1, 240, 205), 3, visible, values)
    assert torch.isfinite(out).all() and torch.equal(out[visible], values[visible])
