"""Gaussian DDPM with x0 prediction (the UniEgoMotion baseline's objective), as pure functions.

Names follow this repository's flow convention, not the DDPM papers': x1 is the
clean motion (DDPM's x_0), `noise` is eps ~ N(0, I), and t is an integer
timestep of the N_STEPS = 1000 step schedule (t = 0 is the least noisy):

    x_t = sqrt(abar_t) x1 + sqrt(1 - abar_t) eps,   abar_t = prod_{s <= t} (1 - beta_s).

The schedule is the cosine one of Nichol & Dhariwal (improved DDPM, s = 0.008,
betas clipped at 0.999). The network predicts x1 directly, and the loss has the
form of eq. 1 (engine.flow.flow_matching_loss): the same predict mask w_t,
padding mask p_t and 1/F normalisation, with the x1 error in place of the
velocity error, so the two objectives' numbers read alike.

Sampling is ancestral (posterior q(x_{t-1} | x_t, x1_hat), fixed-small variance)
on a respaced schedule: `steps` evenly spaced timesteps of the 1000, with the
betas recomputed from abar at those timesteps (improved DDPM's respacing), so
steps = 1000 is the full schedule and fewer steps stay a valid DDPM. Visible
frames are held at their clean values at every step and in the result, like
engine.flow.hold_visible does for the flow samplers (inpainting); the trainer
feeds the network the same thing.

An x0 function here is any `x0_fn(x_t, t) -> x1_hat` with x_t, x1_hat (B, T, F)
and t (B,) int64 timesteps of the 1000-step schedule.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import Tensor

from engine.flow import hold_visible

N_STEPS = 1000  # timesteps of the training schedule
COSINE_OFFSET = 0.008  # s of the cosine schedule
MAX_BETA = 0.999

X0Fn = Callable[[Tensor, Tensor], Tensor]  # (x_t (B, T, F), t (B,) int64) -> x1_hat (B, T, F)


def cosine_betas(n_steps: int = N_STEPS, s: float = COSINE_OFFSET, max_beta: float = MAX_BETA) -> Tensor:
    """(n_steps,) float64 betas of the cosine schedule:

        abar(u) = cos((u + s) / (1 + s) * pi / 2)^2,   beta_i = min(1 - abar((i+1)/n) / abar(i/n), max_beta)."""
    if not isinstance(n_steps, int) or n_steps < 1:
        raise ValueError(f"the schedule needs an int number of steps >= 1, got {n_steps!r}")

    def abar(u: float) -> float:
        return math.cos((u + s) / (1 + s) * math.pi / 2) ** 2

    return torch.tensor([min(1 - abar((i + 1) / n_steps) / abar(i / n_steps), max_beta) for i in range(n_steps)],
                        dtype=torch.float64)


def alphas_cumprod(betas: Tensor) -> Tensor:
    """abar_t = prod_{s <= t} (1 - beta_s), (n,) float64."""
    return torch.cumprod(1 - betas.double(), dim=0)


def respaced_timesteps(steps: int, n_steps: int = N_STEPS) -> Tensor:
    """(steps,) int64, increasing: `steps` evenly spaced timesteps of the n_steps schedule,
    round(i (n_steps - 1) / (steps - 1)), so the first is 0 and the last n_steps - 1
    (steps = 1: just the last, one prediction from pure noise)."""
    if not isinstance(steps, int) or isinstance(steps, bool) or not 1 <= steps <= n_steps:
        raise ValueError(f"the DDPM sampler takes an int number of steps in [1, {n_steps}], got {steps!r}")
    if steps == 1:
        return torch.tensor([n_steps - 1])
    return torch.tensor([round(i * (n_steps - 1) / (steps - 1)) for i in range(steps)])


def respaced_betas(alphas_cumprod_full: Tensor, timesteps: Tensor) -> Tensor:
    """Betas of the schedule that keeps only `timesteps`: beta_k = 1 - abar[t_k] / abar[t_{k-1}]
    (abar before the first is 1). With every timestep kept they are the original betas."""
    abar = alphas_cumprod_full.double()[timesteps]  # (K,)
    previous = torch.cat((torch.ones(1, dtype=torch.float64), abar[:-1]))
    return 1 - abar / previous


def _schedule(n_steps: int = N_STEPS) -> Tensor:
    return alphas_cumprod(cosine_betas(n_steps))


def _per_sample(values: Tensor, t: Tensor, x: Tensor) -> Tensor:
    """values[t] as (B, 1, 1) in x's dtype and device."""
    return values.to(x.device)[t.to(x.device).long()].to(x.dtype).reshape(-1, *([1] * (x.ndim - 1)))


def q_sample(x1: Tensor, t: Tensor, noise: Tensor, alphas_cumprod_full: Tensor | None = None) -> Tensor:
    """x_t = sqrt(abar_t) x1 + sqrt(1 - abar_t) noise; x1, noise (B, T, F), t (B,) int timesteps
    (default schedule: the 1000-step cosine one)."""
    abar = _schedule() if alphas_cumprod_full is None else alphas_cumprod_full
    return _per_sample(abar.sqrt(), t, x1) * x1 + _per_sample((1 - abar).sqrt(), t, x1) * noise


def ddpm_x0_loss(x1_pred: Tensor, x1: Tensor, predict_mask: Tensor, padding_mask: Tensor, eps: float = 1e-6) -> Tensor:
    """Eq. 1's form with x1 in place of the velocity, per sample, then the batch mean:

        L_b = sum_t w_t p_t ||x1_hat_t - x1_t||^2 / (F sum_t w_t p_t + eps),   L = mean_b L_b.

    x1_pred, x1: (B, T, F); predict_mask w and padding_mask p: (B, T) bool or 0/1."""
    weight = predict_mask.to(x1_pred.dtype) * padding_mask.to(x1_pred.dtype)  # (B, T) w_t p_t
    squared = (x1_pred - x1).square().sum(dim=-1)  # (B, T)
    per_sample = (weight * squared).sum(dim=1) / (x1_pred.shape[-1] * weight.sum(dim=1) + eps)  # (B,)
    return per_sample.mean()


def sample_ddpm(
    x0_fn: X0Fn, x_T: Tensor, steps: int,
    visible_mask: Tensor | None = None, visible_values: Tensor | None = None,
    generator: torch.Generator | None = None,
) -> Tensor:
    """Ancestral DDPM sampling from x_T (usually N(0, I) noise) on `steps` respaced timesteps.

    Each step k (from the noisiest) predicts x1_hat = x0_fn(x, t_k) at the original
    timestep t_k, then draws x from the posterior
        mean = beta_k sqrt(abar_{k-1}) / (1 - abar_k) x1_hat + (1 - abar_{k-1}) sqrt(1 - beta_k) / (1 - abar_k) x,
        var  = beta_k (1 - abar_{k-1}) / (1 - abar_k)
    (no noise at the last step, where the mean is x1_hat itself). Frames under
    visible_mask (B, T) are held at visible_values (B, T, F) at every step and in the
    result. generator: the noise of every step (CPU; None: torch's global one)."""
    timesteps = respaced_timesteps(steps)
    abar = _schedule()[timesteps]  # (K,) float64, abar of the respaced schedule
    abar_prev = torch.cat((torch.ones(1, dtype=torch.float64), abar[:-1]))
    betas = 1 - abar / abar_prev  # respaced_betas; at k = 0 exactly 1 - abar_0, so the last mean is x1_hat
    coef_x1 = betas * abar_prev.sqrt() / (1 - abar)
    coef_x = (1 - abar_prev) * (1 - betas).sqrt() / (1 - abar)
    variance = betas * (1 - abar_prev) / (1 - abar)

    B = x_T.shape[0]
    x = hold_visible(x_T, visible_mask, visible_values)
    for k in reversed(range(len(timesteps))):
        t = torch.full((B,), int(timesteps[k]), dtype=torch.long, device=x.device)
        x1_hat = hold_visible(x0_fn(x, t).to(x.dtype), visible_mask, visible_values)
        x = float(coef_x1[k]) * x1_hat + float(coef_x[k]) * x
        if k > 0:
            noise = torch.randn(x.shape, generator=generator, dtype=x.dtype).to(x.device)
            x = x + math.sqrt(float(variance[k])) * noise
        x = hold_visible(x, visible_mask, visible_values)
    return x
