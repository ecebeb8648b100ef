"""The diffusion noise schedule and the DDIM timestep subsequences.

Arrays are indexed by the paper's step i ∈ {0, …, N}: index 0 is the clean data (β_0 = 0,
ᾱ_0 = 1, β̃_0 = 0), so `schedule.alpha_bars[i]` reads like ᾱ_i in the paper.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

_SCHEDULE_NAME = "cosine"
_TIMESTEP_KINDS = ("uniform", "quadratic")


@dataclass(frozen=True, eq=False)
class DiffusionSchedule:
    """β_i, α_i = 1 − β_i, ᾱ_i = ∏_{k≤i} α_k and β̃_i = (1 − ᾱ_{i−1}) / (1 − ᾱ_i) · β_i.

    Every array has shape (N + 1,), indexed by i ∈ {0, …, N}; the arrays are read-only.
    `s` and `max_beta` are the cosine parameters the arrays were built from (kept for metadata).
    """

    num_steps: int
    betas: np.ndarray
    alphas: np.ndarray
    alpha_bars: np.ndarray
    posterior_variances: np.ndarray
    s: float
    max_beta: float

    def __post_init__(self) -> None:
        n = self.num_steps
        for name in ("betas", "alphas", "alpha_bars", "posterior_variances"):
            arr = getattr(self, name)
            if arr.shape != (n + 1,):
                raise ValueError(f"{name} must have shape ({n + 1},), got {arr.shape}")
            arr.setflags(write=False)
        if self.betas[0] != 0.0 or self.alpha_bars[0] != 1.0 or self.posterior_variances[0] != 0:
            raise ValueError("index 0 must be the clean data: β_0 = 0, ᾱ_0 = 1, β̃_0 = 0")
        if not np.all((self.betas[1:] > 0.0) & (self.betas[1:] < 1.0)):
            raise ValueError("β_i must lie in (0, 1) for i ≥ 1")

    def to_metadata(self) -> dict[str, Any]:
        """Everything needed to rebuild this schedule (stored next to a trained model)."""
        return {
            "name": _SCHEDULE_NAME,
            "num_steps": int(self.num_steps),
            "s": float(self.s),
            "max_beta": float(self.max_beta),
        }

    @classmethod
    def from_metadata(cls, metadata: dict[str, Any]) -> DiffusionSchedule:
        """Rebuild a schedule written by `to_metadata`; ValueError on unknown or bad fields."""
        expected = {"name", "num_steps", "s", "max_beta"}
        if set(metadata) != expected:
            raise ValueError(
                f"schedule metadata must have keys {sorted(expected)}, got {sorted(metadata)}"
            )
        if metadata["name"] != _SCHEDULE_NAME:
            raise ValueError(f"unknown schedule {metadata['name']!r}; only 'cosine' exists")
        num_steps = metadata["num_steps"]
        if isinstance(num_steps, bool) or not isinstance(num_steps, int | np.integer):
            raise ValueError(f"num_steps must be an int, got {num_steps!r}")
        return cosine_schedule(int(num_steps), float(metadata["s"]), float(metadata["max_beta"]))


def cosine_schedule(
    num_steps: int = 100, s: float = 0.008, max_beta: float = 0.999
) -> DiffusionSchedule:
    """The cosine schedule of Nichol & Dhariwal (2021).

    ᾱ(i) = f(i) / f(0) with f(i) = cos²((i/N + s) / (1 + s) · π/2), β_i = min(1 − ᾱ(i)/ᾱ(i−1),
    max_beta); ᾱ_i is then the product of the clipped α's, so the arrays stay self-consistent.
    """
    if not isinstance(num_steps, int | np.integer) or num_steps < 1:
        raise ValueError(f"num_steps must be an int ≥ 1, got {num_steps!r}")
    if not s > 0.0:
        raise ValueError(f"s must be > 0, got {s}")
    if not 0.0 < max_beta < 1.0:
        raise ValueError(f"max_beta must lie in (0, 1), got {max_beta}")
    steps = np.arange(num_steps + 1, dtype=np.float64)
    f = np.cos((steps / num_steps + s) / (1.0 + s) * np.pi / 2.0) ** 2
    betas = np.zeros(num_steps + 1)
    betas[1:] = np.minimum(1.0 - f[1:] / f[:-1], max_beta)
    alphas = 1.0 - betas
    alpha_bars = np.cumprod(alphas)
    posterior_variances = np.zeros(num_steps + 1)
    posterior_variances[1:] = (1.0 - alpha_bars[:-1]) / (1.0 - alpha_bars[1:]) * betas[1:]
    return DiffusionSchedule(
        num_steps=int(num_steps),
        betas=betas,
        alphas=alphas,
        alpha_bars=alpha_bars,
        posterior_variances=posterior_variances,
        s=float(s),
        max_beta=float(max_beta),
    )


def _quadratic_start(num_steps: int, num_inference_steps: int) -> int:
    """The first step M of the quadratic DDIM subsequence: max(⌊0.8 N⌋ + 1, K).

    ⌊0.8 N⌋ + 1 is the top of Song et al.'s quadratic DDIM schedule (their code's
    `linspace(0, √(0.8 N), K)²`, whose steps count from 0). Starting below N matters: with β_N
    clipped, ᾱ_N ≈ 2.4e−7, and the first jump's `predict_start` multiplies the network's error
    by 1/√ᾱ_i: ≈ 2000 at i = N, 3.4 at i = 81 of N = 100. The prior sample then stands in for
    G_M. Measured on tests/train/test_toy_diffusion.py (η = 0, 10 trained models, 32000
    samples each): max relative mode-mass deviation 0.040–0.071 from 81, 0.068–0.160 from N.
    M is raised to K where K distinct steps would not fit below it (K = N visits every step).
    """
    return max(4 * num_steps // 5 + 1, num_inference_steps)


def ddim_timesteps(num_steps: int, num_inference_steps: int, kind: str = "uniform") -> np.ndarray:
    """The DDIM subsequence i_K > … > i_0 = 0, returned as (K + 1,) ints from i_K down to 0.

    "uniform": i_k = round(N·k/K), from i_K = N (whose jump needs `clip_t0`, see
    `gdn_core.diffusion.clip_start_translation`). "quadratic": i_k = round(M·(k/K)²) from
    M = `_quadratic_start(N, K)` (81 for N = 100, K = 10), denser near i = 0 where the samples
    get their detail; rounding collisions near 0 are pushed up to stay strictly increasing
    (always possible for K ≤ M because M·(k/K)² ≤ M − K + k).
    """
    k_total = num_inference_steps
    if not isinstance(k_total, int | np.integer) or not 1 <= k_total <= num_steps:
        raise ValueError(
            f"num_inference_steps must be an int in [1, {num_steps}], got {num_inference_steps!r}"
        )
    if kind not in _TIMESTEP_KINDS:
        raise ValueError(f"kind must be one of {_TIMESTEP_KINDS}, got {kind!r}")
    frac = np.arange(k_total + 1) / k_total
    if kind == "uniform":
        steps = np.round(num_steps * frac).astype(np.int64)
    else:
        steps = np.round(_quadratic_start(num_steps, k_total) * frac**2).astype(np.int64)
        k = np.arange(k_total + 1)
        steps = np.maximum.accumulate(steps - k) + k
    return steps[::-1].copy()
