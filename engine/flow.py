"""Flow matching (eq. 1 of the paper) and its samplers, as pure functions.

The path runs from noise at tau = 0 to motion at tau = 1:

    x_tau = (1 - tau) x0 + tau x1,   u = x1 - x0,   x0 ~ N(0, I),   tau ~ U(0, 1).

Visible frames. Frames given as conditions (forecasting's first 2 s) are held at
their clean values along the whole path: the samplers overwrite them before every
velocity evaluation and at the end, and the trainer feeds the network the same
thing, `hold_visible(interpolate(x0, x1, tau), visible, x1)`, so training and
sampling see identical inputs. They are also excluded from the loss (w_t = 0).

A velocity function here is any `velocity_fn(x, tau) -> v` with x, v (B, T, F)
and tau (B,); bind the network and its conditions with a lambda or
`guided_velocity`.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

VelocityFn = Callable[[Tensor, Tensor], Tensor]  # (x (B, T, F), tau (B,)) -> v (B, T, F)


def _per_sample(tau: Tensor | float, x: Tensor) -> Tensor:
    """tau as (B, 1, 1) (or a scalar tensor) broadcasting against x (B, T, F)."""
    tau = torch.as_tensor(tau, dtype=x.dtype, device=x.device)
    return tau.reshape(-1, *([1] * (x.ndim - 1))) if tau.ndim == 1 else tau


def interpolate(x0: Tensor, x1: Tensor, tau: Tensor | float) -> Tensor:
    """x_tau = (1 - tau) x0 + tau x1; x0, x1 (B, T, F), tau (B,) or a scalar."""
    tau = _per_sample(tau, x0)
    return (1 - tau) * x0 + tau * x1


def hold_visible(x: Tensor, visible_mask: Tensor | None, visible_values: Tensor | None) -> Tensor:
    """x (B, T, F) with the frames where visible_mask (B, T) is True set to visible_values (B, T, F)."""
    if visible_mask is None:
        return x
    if visible_values is None:
        raise ValueError("visible_mask was given without visible_values: pass the clean frames to hold")
    return torch.where(visible_mask.bool()[..., None], visible_values.to(x), x)


def _predicted_frames(predict_mask: Tensor, padding_mask: Tensor, dtype: torch.dtype) -> Tensor:
    """w_t p_t (B, T) as numbers: the frames a loss counts (predicted and not padding)."""
    return predict_mask.to(dtype) * padding_mask.to(dtype)


def flow_matching_loss(
    v_pred: Tensor, x0: Tensor, x1: Tensor, predict_mask: Tensor, padding_mask: Tensor, eps: float = 1e-6
) -> Tensor:
    """Eq. 1, per sample, then the batch mean:

        L_b = sum_t w_t p_t ||v_t - (x1_t - x0_t)||^2 / (F sum_t w_t p_t + eps),   L = mean_b L_b.

    v_pred, x0, x1: (B, T, F); predict_mask w and padding_mask p: (B, T) bool or 0/1.
    Each sample weighs the same whatever its number of predicted frames; a sample
    with none predicted contributes 0.
    """
    weight = _predicted_frames(predict_mask, padding_mask, v_pred.dtype)  # (B, T) w_t p_t
    squared = (v_pred - (x1 - x0)).square().sum(dim=-1)  # (B, T) ||v_t - u_t||^2
    n_features = v_pred.shape[-1]
    per_sample = (weight * squared).sum(dim=1) / (n_features * weight.sum(dim=1) + eps)  # (B,)
    return per_sample.mean()


def frame_difference_loss(
    v_pred: Tensor, x0: Tensor, x1: Tensor, predict_mask: Tensor, padding_mask: Tensor, eps: float = 1e-6
) -> Tensor:
    """An optional term beside eq. 1 (engine.train's `frame_difference_weight`, 0 by default):
    the error's change from frame to frame, e_t = v_t - (x1_t - x0_t),

        D_b = sum_t m_t m_t+1 ||e_t+1 - e_t||^2 / (F sum_t m_t m_t+1 + eps),   D = mean_b D_b,

    with m_t = w_t p_t (pairs of consecutive predicted frames). It has eq. 1's minimiser
    (the conditional mean of x1 - x0 makes both smallest), but weighs the part of the
    error that changes from one frame to the next, which the sampler integrates into
    motion that shakes. Shapes as flow_matching_loss."""
    weight = _predicted_frames(predict_mask, padding_mask, v_pred.dtype)  # (B, T) m_t
    pairs = weight[:, 1:] * weight[:, :-1]  # (B, T-1)
    error = v_pred - (x1 - x0)  # (B, T, F)
    squared = (error[:, 1:] - error[:, :-1]).square().sum(dim=-1)  # (B, T-1)
    per_sample = (pairs * squared).sum(dim=1) / (v_pred.shape[-1] * pairs.sum(dim=1) + eps)  # (B,)
    return per_sample.mean()


def guided_velocity(velocity_fn: Callable, cond, uncond, scale: float) -> VelocityFn:
    """Classifier-free guidance: v = v(x, tau, uncond) + scale (v(x, tau, cond) - v(x, tau, uncond)).

    velocity_fn(x, tau, conditions) -> v. scale = 1 is the conditional model alone
    (the unconditional branch is then skipped); scale = 0 the unconditional one.
    Both branches run as one batch of 2B (cond, then uncond: `Conditions.cat`)."""
    if scale == 1.0:
        return lambda x, tau: velocity_fn(x, tau, cond)
    both = type(cond).cat([cond, uncond])

    def guided(x: Tensor, tau: Tensor) -> Tensor:
        v_cond, v_uncond = velocity_fn(torch.cat([x, x]), torch.cat([tau, tau]), both).chunk(2)  # (B, T, F) each
        return v_uncond + scale * (v_cond - v_uncond)

    return guided


def _check_steps(steps: int) -> None:
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"the sampler needs an int number of steps >= 1, got {steps!r}")


def sample_euler(
    velocity_fn: VelocityFn, x_init: Tensor, steps: int,
    visible_mask: Tensor | None = None, visible_values: Tensor | None = None,
) -> Tensor:
    """Integrate dx/dtau = v from tau = 0 (x_init, usually noise) to 1 with `steps`
    uniform Euler steps (one velocity evaluation each). Frames under visible_mask
    (B, T) are held at visible_values (B, T, F) at every step and in the result."""
    _check_steps(steps)
    B = x_init.shape[0]
    dt = 1.0 / steps
    x = hold_visible(x_init, visible_mask, visible_values)
    for i in range(steps):
        tau = torch.full((B,), i * dt, dtype=x.dtype, device=x.device)
        x = hold_visible(x + dt * velocity_fn(x, tau), visible_mask, visible_values)
    return x


def sample_heun(
    velocity_fn: VelocityFn, x_init: Tensor, steps: int,
    visible_mask: Tensor | None = None, visible_values: Tensor | None = None,
) -> Tensor:
    """Like sample_euler but second order: each of the `steps` uniform steps averages
    the velocity at its start and at an Euler predictor's end (two evaluations)."""
    _check_steps(steps)
    B = x_init.shape[0]
    dt = 1.0 / steps
    x = hold_visible(x_init, visible_mask, visible_values)
    for i in range(steps):
        tau = torch.full((B,), i * dt, dtype=x.dtype, device=x.device)
        v_start = velocity_fn(x, tau)
        x_end = hold_visible(x + dt * v_start, visible_mask, visible_values)
        v_end = velocity_fn(x_end, tau + dt)
        x = hold_visible(x + 0.5 * dt * (v_start + v_end), visible_mask, visible_values)
    return x
