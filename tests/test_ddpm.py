import math

import pytest
import torch

from engine.ddpm import (
    N_STEPS, alphas_cumprod, cosine_betas, ddpm_x0_loss, q_sample, respaced_betas, respaced_timesteps, sample_ddpm,
)


def test_cosine_schedule_is_monotone_and_in_range():
    betas = cosine_betas()
    abar = alphas_cumprod(betas)
    assert betas.shape == (N_STEPS,) and betas.dtype == torch.float64
    assert (betas > 0).all() and (betas <= 0.999).all() and (betas[1:] >= betas[:-1]).all()
    assert (abar > 0).all() and (abar < 1).all() and (abar[1:] < abar[:-1]).all()
    # closed form: abar_t = f(t + 1) / f(0), f(u) = cos((u / T + s) / (1 + s) pi / 2)^2, before the 0.999 clip
    f = lambda u: math.cos((u / N_STEPS + 0.008) / 1.008 * math.pi / 2) ** 2
    for t in (0, 10, 500, 900):
        assert abar[t].item() == pytest.approx(f(t + 1) / f(0), rel=1e-12)


def test_respacing_with_every_step_is_the_original_schedule():
    betas = cosine_betas()
    timesteps = respaced_timesteps(N_STEPS)
    assert torch.equal(timesteps, torch.arange(N_STEPS))
    torch.testing.assert_close(respaced_betas(alphas_cumprod(betas), timesteps), betas, rtol=1e-10, atol=1e-12)


def test_respaced_timesteps_are_evenly_spaced_and_keep_the_ends():
    t = respaced_timesteps(50)
    assert len(t) == 50 and t[0] == 0 and t[-1] == N_STEPS - 1 and (t[1:] > t[:-1]).all()
    assert set((t[1:] - t[:-1]).tolist()) <= {20, 21}
    assert respaced_timesteps(1).tolist() == [N_STEPS - 1]
    abar = alphas_cumprod(cosine_betas())
    torch.testing.assert_close(alphas_cumprod(respaced_betas(abar, t)), abar[t])  # the same noise levels
    for bad in (0, 1001, 2.5):
        with pytest.raises(ValueError, match=r"int number of steps in \[1, 1000\]"):
            respaced_timesteps(bad)


def test_q_sample_mixes_by_the_schedule():
    x1, noise = torch.ones(2, 3, 4), torch.full((2, 3, 4), 2.0)
    t = torch.tensor([0, 999])
    abar = alphas_cumprod(cosine_betas())
    x_t = q_sample(x1, t, noise)
    for b in range(2):
        a = abar[t[b]].item()
        torch.testing.assert_close(x_t[b], torch.full((3, 4), math.sqrt(a) + 2 * math.sqrt(1 - a)))


def test_loss_matches_a_hand_computation():
    # B = 2, T = 3, F = 2; sample 0 predicts frames 1, 2 (frame 2 is padding); sample 1 predicts none
    x1 = torch.zeros(2, 3, 2)
    x1_pred = torch.tensor([[[9.0, 9.0], [1.0, 2.0], [5.0, 5.0]], [[1.0, 1.0], [1.0, 1.0], [1.0, 1.0]]])
    predict = torch.tensor([[False, True, True], [False, False, False]])
    padding = torch.tensor([[True, True, False], [True, True, True]])
    # sample 0: only frame 1 counts: (1 + 4) / (F = 2 * 1 frame) = 2.5; sample 1: 0; mean 1.25
    assert ddpm_x0_loss(x1_pred, x1, predict, padding).item() == pytest.approx(1.25)


@pytest.mark.parametrize("steps", [1, 50, 1000])
def test_a_perfect_predictor_gives_the_data_back_exactly(steps):
    gen = torch.Generator().manual_seed(0)
    x1 = torch.randn(2, 16, 5, generator=gen)
    x_T = torch.randn(2, 16, 5, generator=gen)
    seen = []

    def perfect(x, t):
        seen.append(int(t[0]))
        assert t.dtype == torch.long and t.shape == (2,)
        return x1

    out = sample_ddpm(perfect, x_T, steps, generator=torch.Generator().manual_seed(1))
    assert torch.equal(out, x1)
    assert seen == respaced_timesteps(steps).flip(0).tolist()  # from the noisiest timestep down to 0


def test_visible_frames_come_back_exactly():
    gen = torch.Generator().manual_seed(0)
    x_T = torch.randn(1, 10, 3, generator=gen)
    values = torch.randn(1, 10, 3, generator=gen)
    visible = torch.zeros(1, 10, dtype=torch.bool)
    visible[:, :4] = True
    inputs = []

    def shrink(x, t):  # an arbitrary predictor; it must see the clean frames at every step
        inputs.append(x.clone())
        return 0.5 * x

    out = sample_ddpm(shrink, x_T, 20, visible, values, torch.Generator().manual_seed(1))
    assert torch.equal(out[:, :4], values[:, :4])
    assert all(torch.equal(x[:, :4], values[:, :4]) for x in inputs) and len(inputs) == 20
    assert torch.isfinite(out).all() and not torch.allclose(out[:, 4:], values[:, 4:])


def test_the_same_generator_gives_the_same_sample():
    x_T = torch.randn(1, 8, 3, generator=torch.Generator().manual_seed(0))
    fn = lambda x, t: 0.1 * x
    a = sample_ddpm(fn, x_T, 10, generator=torch.Generator().manual_seed(5))
    b = sample_ddpm(fn, x_T, 10, generator=torch.Generator().manual_seed(5))
    c = sample_ddpm(fn, x_T, 10, generator=torch.Generator().manual_seed(6))
    assert torch.equal(a, b) and not torch.equal(a, c)
