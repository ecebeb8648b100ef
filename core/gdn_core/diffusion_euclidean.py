"""Euclidean DDPM / DDIM in R^d: the GDN-Euclidean baseline (6D rotation + translation, d = 9).

The same schedule and formulas as the translation part of `gdn_core.diffusion`, for any width:
x_i = √ᾱ_i x_0 + √(1 − ᾱ_i) ε, the "start" posterior mean from x̂_0, and DDIM's jump. The
baseline diffuses [t (3), 6D rotation (6)] (`gdn_core.grasp_codec`); its rotation is recovered
by Gram–Schmidt only at the end.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable

import numpy as np

from gdn_core.schedule import DiffusionSchedule, ddim_timesteps

EuclideanEpsFn = Callable[[np.ndarray, int], np.ndarray]


def _check(x: np.ndarray, eps: np.ndarray, i: int, schedule: DiffusionSchedule) -> None:
    if x.ndim != 2 or eps.shape != x.shape:
        raise ValueError(f"x and eps must both be (B, d); got {x.shape} and {eps.shape}")
    if not 1 <= i <= schedule.num_steps:
        raise ValueError(f"i must lie in [1, {schedule.num_steps}], got {i}")


def predict_start(
    x_i: np.ndarray, eps: np.ndarray, i: int, schedule: DiffusionSchedule
) -> np.ndarray:
    """x̂_0 = (x_i − √(1 − ᾱ_i) ε)/√ᾱ_i. (B, d) → (B, d)."""
    _check(x_i, eps, i, schedule)
    ab = schedule.alpha_bars[i]
    return (x_i - np.sqrt(1.0 - ab) * eps) / np.sqrt(ab)


def ddpm_step(
    x_i: np.ndarray,
    eps: np.ndarray,
    i: int,
    rng: np.random.Generator,
    schedule: DiffusionSchedule,
    temperature: float = 1.0,
    clip_x0: float | np.ndarray | None = None,
) -> np.ndarray:
    """x_{i−1} ~ N(c_0 x̂_0 + c_t x_i, α·β̃_i I); x̂_0 optionally clipped to ±clip_x0 (a float
    or a (d,) bound per dimension)."""
    if not 0.0 <= temperature <= 1.0:
        raise ValueError(f"temperature must lie in [0, 1], got {temperature}")
    # 1. predicted start, clipped like `gdn_core.diffusion.clip_start_translation`
    x0 = predict_start(x_i, eps, i, schedule)
    if clip_x0 is not None:
        x0 = np.clip(x0, -clip_x0, clip_x0)
    # 2. posterior mean and noise
    ab, ab_prev = schedule.alpha_bars[i], schedule.alpha_bars[i - 1]
    c0 = np.sqrt(ab_prev) * schedule.betas[i] / (1.0 - ab)
    ct = np.sqrt(schedule.alphas[i]) * (1.0 - ab_prev) / (1.0 - ab)
    std = np.sqrt(temperature * schedule.posterior_variances[i])
    return c0 * x0 + ct * x_i + std * rng.standard_normal(x_i.shape)


def ddim_step(
    x_i: np.ndarray,
    eps: np.ndarray,
    i: int,
    i_prev: int,
    schedule: DiffusionSchedule,
    clip_x0: float | np.ndarray | None = None,
) -> np.ndarray:
    """Deterministic DDIM (η = 0) jump from i to i_prev: √ᾱ_prev x̂_0 + √(1 − ᾱ_prev) ε̂."""
    if not 0 <= i_prev < i:
        raise ValueError(f"i_prev must lie in [0, {i}), got {i_prev}")
    x0 = predict_start(x_i, eps, i, schedule)
    if clip_x0 is not None:
        x0 = np.clip(x0, -clip_x0, clip_x0)
        eps = (x_i - np.sqrt(schedule.alpha_bars[i]) * x0) / np.sqrt(1.0 - schedule.alpha_bars[i])
    ab_prev = schedule.alpha_bars[i_prev]
    return np.sqrt(ab_prev) * x0 + np.sqrt(1.0 - ab_prev) * eps


def sample_ddpm(
    eps_fn: EuclideanEpsFn,
    x_N: np.ndarray,
    rng: np.random.Generator,
    schedule: DiffusionSchedule,
    temperature: float = 1.0,
    clip_x0: float | np.ndarray | None = None,
) -> np.ndarray:
    """Ancestral sampling over all N steps; eps_fn(x (B, d), i) -> (B, d)."""
    x = x_N
    for i in range(schedule.num_steps, 0, -1):
        x = ddpm_step(x, eps_fn(x, i), i, rng, schedule, temperature, clip_x0)
    return x


def sample_ddim(
    eps_fn: EuclideanEpsFn,
    x_N: np.ndarray,
    schedule: DiffusionSchedule,
    num_inference_steps: int = 10,
    kind: str = "quadratic",
    clip_x0: float | np.ndarray | None = None,
) -> np.ndarray:
    """Deterministic DDIM over `ddim_timesteps(N, num_inference_steps, kind)`."""
    x = x_N
    steps = ddim_timesteps(schedule.num_steps, num_inference_steps, kind)
    for i, i_prev in itertools.pairwise(steps):
        x = ddim_step(x, eps_fn(x, int(i)), int(i), int(i_prev), schedule, clip_x0)
    return x
