"""Diffusion on SO(3) × R³ in NumPy: forward noising, DDPM and DDIM reverse steps, samplers.

Notation follows the paper (section "Grasp Diffusion Network"): a pose is (t, R) with t (..., 3)
and R (..., 3, 3); λ(γ, R) = Exp(γ Log R) is the geodesic interpolation from I; the noise vector
is ε = [ε_t, ε_R] (..., 6) with ε_R in the Lie algebra at the identity. Rotation noise is
left-multiplied everywhere: R_i = R · λ(√ᾱ_i, R_0) with R ~ IGSO(3)(I, √(1 − ᾱ_i)) and
ε_R = Log(R) / √(1 − ᾱ_i). With the IGSO(3) scale convention of `gdn_core.igso3`
(Log R ≈ N(0, 2ε² I) for small ε) the tangent-space variances are twice the translation ones,
which leaves every DDPM/DDIM mean coefficient unchanged (they are ratios of variances).

Measured limits of the method (tests/core/test_diffusion.py, tests/train/test_toy_diffusion.py):
- the single-step chain matches the one-shot marginal only where noise and R_0 nearly commute
  (to i ≈ 50 for R_0 = I, ≈ 10 for 150°, ≈ 2 for 180°); translation is exact everywhere;
- the tangent mean is biased to first order away from I (≈ 5° at 90° with the exact noise);
- both DDPM means drift mass toward I with noise (modes I and 90°: 0.61/0.39 with a perfect
  denoiser); DDIM, built from the marginals only, keeps it (η = 0, 10 quadratic steps from 81:
  0.46/0.54; from N: 0.48/0.52);
- ᾱ_N ≈ 2.4e−7, so t̂_0 and R̂_0 at i = N multiply the network's error by ≈ 2000: sample with
  `clip_t0` (translations are normalised into [−1, 1]); quadratic DDIM starts at ⌊0.8 N⌋ + 1
  instead (`gdn_core.schedule.ddim_timesteps`), since at η = 0 even the clipped first jump
  from N skews the mode masses (trained toy: max deviation 0.07–0.16 from N, 0.04–0.07 from 81).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from gdn_core.igso3 import sample_igso3_rotvec
from gdn_core.schedule import DiffusionSchedule, ddim_timesteps
from gdn_core.so3 import geodesic_interpolate, random_rotmat, rotmat_to_rotvec, rotvec_to_rotmat

Steps = np.ndarray | int
EpsFn = Callable[[np.ndarray, np.ndarray, int], np.ndarray]
Guide = Callable[[np.ndarray, np.ndarray, int, float], tuple[np.ndarray, np.ndarray]]

_MEANS = ("tangent", "start")


def _check_pose(t: np.ndarray, R: np.ndarray) -> tuple[int, ...]:
    """Validate t (..., 3) and R (..., 3, 3) with one batch shape; return that batch shape."""
    if t.ndim < 1 or t.shape[-1] != 3:
        raise ValueError(f"t must have shape (..., 3), got {t.shape}")
    if R.ndim < 2 or R.shape[-2:] != (3, 3) or R.shape[:-2] != t.shape[:-1]:
        raise ValueError(f"R must have shape {(*t.shape[:-1], 3, 3)} to match t, got {R.shape}")
    return t.shape[:-1]


def _check_eps(eps: np.ndarray, batch: tuple[int, ...]) -> None:
    if eps.shape != (*batch, 6):
        raise ValueError(f"eps must have shape {(*batch, 6)}, got {eps.shape}")


def _check_steps(i: Steps, schedule: DiffusionSchedule, low: int = 1) -> np.ndarray:
    """Integer steps in [low, N]; returned as an int array."""
    i = np.asarray(i)
    if not np.issubdtype(i.dtype, np.integer):
        raise ValueError(f"steps must be integers, got dtype {i.dtype}")
    if np.any(i < low) or np.any(i > schedule.num_steps):
        raise ValueError(f"steps must lie in [{low}, {schedule.num_steps}], got {i}")
    return i


def apply_forward_noise(
    t0: np.ndarray, R0: np.ndarray, eps: np.ndarray, i: Steps, schedule: DiffusionSchedule
) -> tuple[np.ndarray, np.ndarray]:
    """The marginal q(G_i | G_0) driven by a given noise vector.

    t_i = √ᾱ_i t_0 + √(1 − ᾱ_i) ε_t and R_i = Exp(√(1 − ᾱ_i) ε_R) · λ(√ᾱ_i, R_0).

    Args:
        t0: (..., 3). R0: (..., 3, 3). eps: (..., 6). i: int or (...) ints in [1, N].
    Returns:
        t_i (..., 3), R_i (..., 3, 3).
    """
    batch = _check_pose(t0, R0)
    _check_eps(eps, batch)
    i = np.broadcast_to(_check_steps(i, schedule), batch)
    sqrt_ab = np.sqrt(schedule.alpha_bars[i])[..., None]
    sqrt_1m_ab = np.sqrt(1.0 - schedule.alpha_bars[i])[..., None]
    t_i = sqrt_ab * t0 + sqrt_1m_ab * eps[..., :3]
    R_i = rotvec_to_rotmat(sqrt_1m_ab * eps[..., 3:]) @ geodesic_interpolate(sqrt_ab[..., 0], R0)
    return t_i, R_i


def draw_forward_noise(
    i: Steps, rng: np.random.Generator, schedule: DiffusionSchedule
) -> np.ndarray:
    """ε = [ε_t ~ N(0, I), ε_R = Log(R)/√(1 − ᾱ_i) with R ~ IGSO(3)(I, √(1 − ᾱ_i))]. → (..., 6)."""
    i = _check_steps(i, schedule)
    scale = np.sqrt(1.0 - schedule.alpha_bars[i])
    eps_t = rng.standard_normal((*i.shape, 3))
    eps_R = sample_igso3_rotvec(scale, rng) / scale[..., None]
    return np.concatenate([eps_t, eps_R], axis=-1)


def forward_noise(
    t0: np.ndarray,
    R0: np.ndarray,
    i: Steps,
    rng: np.random.Generator,
    schedule: DiffusionSchedule,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample G_i ~ q(G_i | G_0) in one shot (the training input) and return its noise.

    Args:
        t0: (..., 3). R0: (..., 3, 3). i: int or (...) ints in [1, N], broadcast to the batch.
    Returns:
        t_i (..., 3), R_i (..., 3, 3), eps (..., 6) = [ε_t, ε_R] (the regression target).
    """
    batch = _check_pose(t0, R0)
    i = np.broadcast_to(_check_steps(i, schedule), batch)
    eps = draw_forward_noise(i, rng, schedule)
    t_i, R_i = apply_forward_noise(t0, R0, eps, i, schedule)
    return t_i, R_i, eps


def forward_step(
    t_prev: np.ndarray,
    R_prev: np.ndarray,
    i: Steps,
    rng: np.random.Generator,
    schedule: DiffusionSchedule,
) -> tuple[np.ndarray, np.ndarray]:
    """One Markov step q(G_i | G_{i−1}).

    t_i = √(1 − β_i) t_{i−1} + √β_i z and R_i = R · λ(√(1 − β_i), R_{i−1}), R ~ IGSO(3)(I, √β_i).

    Args:
        t_prev: (..., 3). R_prev: (..., 3, 3). i: int or (...) ints in [1, N].
    Returns:
        t_i (..., 3), R_i (..., 3, 3).
    """
    batch = _check_pose(t_prev, R_prev)
    i = np.broadcast_to(_check_steps(i, schedule), batch)
    beta = schedule.betas[i]
    t_i = np.sqrt(1.0 - beta)[..., None] * t_prev + np.sqrt(beta)[..., None] * rng.standard_normal(
        (*batch, 3)
    )
    noise = rotvec_to_rotmat(sample_igso3_rotvec(np.sqrt(beta), rng))
    return t_i, noise @ geodesic_interpolate(np.sqrt(1.0 - beta), R_prev)


def predict_start(
    t_i: np.ndarray, R_i: np.ndarray, eps: np.ndarray, i: Steps, schedule: DiffusionSchedule
) -> tuple[np.ndarray, np.ndarray]:
    """Invert the marginal for G_0: t̂_0 = (t_i − √(1 − ᾱ_i) ε_t)/√ᾱ_i and
    R̂_0 = λ(1/√ᾱ_i, Exp(−√(1 − ᾱ_i) ε_R) · R_i).

    Args:
        t_i: (..., 3). R_i: (..., 3, 3). eps: (..., 6). i: int or (...) ints in [1, N].
    Returns:
        t̂_0 (..., 3), R̂_0 (..., 3, 3).
    """
    batch = _check_pose(t_i, R_i)
    _check_eps(eps, batch)
    i = np.broadcast_to(_check_steps(i, schedule), batch)
    sqrt_ab = np.sqrt(schedule.alpha_bars[i])[..., None]
    sqrt_1m_ab = np.sqrt(1.0 - schedule.alpha_bars[i])[..., None]
    t0_hat = (t_i - sqrt_1m_ab * eps[..., :3]) / sqrt_ab
    R_blend = rotvec_to_rotmat(-sqrt_1m_ab * eps[..., 3:]) @ R_i
    return t0_hat, geodesic_interpolate(1.0 / sqrt_ab[..., 0], R_blend)


def posterior_mean_tangent(
    t_i: np.ndarray, R_i: np.ndarray, eps: np.ndarray, i: Steps, schedule: DiffusionSchedule
) -> tuple[np.ndarray, np.ndarray]:
    """The paper's posterior mean of p(G_{i−1} | G_i), computed from the noise.

    μ_t = (t_i − β_i/√(1 − ᾱ_i) ε_t)/√α_i, and in the tangent space
    Log μ_R = (Log R_i − β_i/√(1 − ᾱ_i) ε_R)/√α_i, μ_R = Exp(Log μ_R).

    Args:
        t_i: (..., 3). R_i: (..., 3, 3). eps: (..., 6). i: int or (...) ints in [1, N].
    Returns:
        μ_t (..., 3), μ_R (..., 3, 3).
    """
    batch = _check_pose(t_i, R_i)
    _check_eps(eps, batch)
    i = np.broadcast_to(_check_steps(i, schedule), batch)
    coef = (schedule.betas[i] / np.sqrt(1.0 - schedule.alpha_bars[i]))[..., None]
    inv_sqrt_a = (1.0 / np.sqrt(schedule.alphas[i]))[..., None]
    t_mean = inv_sqrt_a * (t_i - coef * eps[..., :3])
    log_mean = inv_sqrt_a * (rotmat_to_rotvec(R_i) - coef * eps[..., 3:])
    return t_mean, rotvec_to_rotmat(log_mean)


def posterior_mean_from_start(
    t_i: np.ndarray,
    R_i: np.ndarray,
    t0_hat: np.ndarray,
    R0_hat: np.ndarray,
    i: Steps,
    schedule: DiffusionSchedule,
) -> tuple[np.ndarray, np.ndarray]:
    """The posterior mean of q(G_{i−1} | G_i, Ĝ_0) built from a predicted start (Leach et al.).

    μ_t = c_0 t̂_0 + c_t t_i and μ_R = λ(c_0, R̂_0) · λ(c_t, R_i), with
    c_0 = √ᾱ_{i−1} β_i / (1 − ᾱ_i) and c_t = √α_i (1 − ᾱ_{i−1}) / (1 − ᾱ_i). The order (start
    term on the left) is the one of Leach et al.'s reference code (`q_posterior`: c_1 @ c_2).

    Args:
        t_i, t0_hat: (..., 3). R_i, R0_hat: (..., 3, 3). i: int or (...) ints in [1, N].
    Returns:
        μ_t (..., 3), μ_R (..., 3, 3).
    """
    batch = _check_pose(t_i, R_i)
    if _check_pose(t0_hat, R0_hat) != batch:
        raise ValueError(f"t0_hat/R0_hat batch {t0_hat.shape[:-1]} must match t_i's {batch}")
    i = np.broadcast_to(_check_steps(i, schedule), batch)
    c0, ct = _posterior_coefs(i, schedule)
    t_mean = c0[..., None] * t0_hat + ct[..., None] * t_i
    return t_mean, geodesic_interpolate(c0, R0_hat) @ geodesic_interpolate(ct, R_i)


def _posterior_coefs(i: np.ndarray, schedule: DiffusionSchedule) -> tuple[np.ndarray, np.ndarray]:
    ab, ab_prev = schedule.alpha_bars[i], schedule.alpha_bars[i - 1]
    c0 = np.sqrt(ab_prev) * schedule.betas[i] / (1.0 - ab)
    ct = np.sqrt(schedule.alphas[i]) * (1.0 - ab_prev) / (1.0 - ab)
    return c0, ct


def clip_start_translation(
    t_i: np.ndarray, eps: np.ndarray, i: int, schedule: DiffusionSchedule, bound: float
) -> np.ndarray:
    """Clip the predicted start translation t̂_0 to [−bound, bound] and re-derive ε_t from it.

    Near i = N, t̂_0 = (t_i − √(1 − ᾱ_i) ε_t)/√ᾱ_i multiplies the network's error by 1/√ᾱ_N
    (≈ 2000 for the cosine schedule); translations are normalised into [−1, 1], so t̂_0 outside
    the box is only error (the standard `clip_denoised` of DDPM implementations). ε_t is
    re-derived so that the noise and t̂_0 stay consistent and every mean formula sees the clip.

    Args:
        t_i: (B, 3). eps: (B, 6). i: step in [1, N]. bound: > 0.
    Returns:
        (B, 6) eps with its translation part replaced; the rotation part is unchanged.
    """
    if not bound > 0.0:
        raise ValueError(f"bound must be > 0, got {bound}")
    sqrt_ab, sqrt_1m_ab = np.sqrt(schedule.alpha_bars[i]), np.sqrt(1.0 - schedule.alpha_bars[i])
    t0_hat = np.clip((t_i - sqrt_1m_ab * eps[..., :3]) / sqrt_ab, -bound, bound)
    eps_t = (t_i - sqrt_ab * t0_hat) / sqrt_1m_ab
    return np.concatenate([eps_t, eps[..., 3:]], axis=-1)


def draw_step_noise(
    std: float | np.ndarray, batch: tuple[int, ...], rng: np.random.Generator
) -> np.ndarray:
    """Noise of one reverse step of standard deviation `std`: [std·z, ω] with z ~ N(0, I) and
    ω = Log R, R ~ IGSO(3)(I, std). std = 0 gives zeros. → (*batch, 6)."""
    std = np.broadcast_to(np.asarray(std, dtype=np.float64), batch)
    dt = std[..., None] * rng.standard_normal((*batch, 3))
    return np.concatenate([dt, sample_igso3_rotvec(std, rng)], axis=-1)


def apply_step_noise(
    t_mean: np.ndarray, R_mean: np.ndarray, noise: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """t = μ_t + noise_t and R = Exp(noise_R) · μ_R (left-multiplied, like the forward)."""
    _check_eps(noise, _check_pose(t_mean, R_mean))
    return t_mean + noise[..., :3], rotvec_to_rotmat(noise[..., 3:]) @ R_mean


def ddim_jump_variance(schedule: DiffusionSchedule, i: int, i_prev: int) -> float:
    """The posterior variance of the DDIM jump i → i_prev at η = 1 (σ = η √ of it):
    (1 − ᾱ_prev) / (1 − ᾱ_i) · (1 − ᾱ_i / ᾱ_prev)."""
    ab, ab_prev = schedule.alpha_bars[i], schedule.alpha_bars[i_prev]
    return float((1.0 - ab_prev) / (1.0 - ab) * (1.0 - ab / ab_prev))


def sample_prior(batch: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The starting point of sampling: t_N ~ N(0, I) (batch, 3), R_N uniform (batch, 3, 3)."""
    return rng.standard_normal((batch, 3)), random_rotmat(batch, rng)


def _call_eps(eps_fn: EpsFn, t: np.ndarray, R: np.ndarray, i: int) -> np.ndarray:
    eps = np.asarray(eps_fn(t, R, i), dtype=np.float64)
    _check_eps(eps, t.shape[:-1])
    return eps


def _check_temperature(temperature: float) -> None:
    if not 0.0 <= temperature <= 1.0:
        raise ValueError(f"temperature must lie in [0, 1], got {temperature}")


@dataclass(frozen=True)
class DDPMScheduler:
    """Ancestral DDPM over all N steps of `schedule`, configured once; `step` takes the data.

    temperature: the low-temperature factor α ∈ [0, 1] scaling the posterior covariance.
    mean: "start" (Leach et al.'s, from R̂_0; the default: the paper found it slightly better,
        and the tangent formula is biased ≈ 5° at 90°) or "tangent" (the paper's).
    clip_t0: optional bound of the normalised translation; see `clip_start_translation`.
    """

    schedule: DiffusionSchedule
    temperature: float = 1.0
    mean: str = "start"
    clip_t0: float | None = None

    def __post_init__(self) -> None:
        if self.mean not in _MEANS:
            raise ValueError(f"mean must be one of {_MEANS}, got {self.mean!r}")
        _check_temperature(self.temperature)

    @property
    def timesteps(self) -> np.ndarray:
        """The steps the sampler visits, N … 1 (each the step the batch is at)."""
        return np.arange(self.schedule.num_steps, 0, -1)

    @property
    def jumps(self) -> int:
        """How many steps `sample` takes (each calls the guide once): N."""
        return self.schedule.num_steps

    def step(
        self,
        t_i: np.ndarray,
        R_i: np.ndarray,
        eps: np.ndarray,
        i: int,
        rng: np.random.Generator,
        guide: Guide | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Sample G_{i−1} ~ IGSO(3)×R³(μ_θ(G_i, i), α·β̃_i) for a batch that is at step i.

        Args:
            t_i: (B, 3). R_i: (B, 3, 3). eps: (B, 6), the predicted noise ε_θ(G_i, i).
            i: the current step in [1, N].
            guide: optional `guide(μ_t, μ_R, i, β̃_i) -> (μ_t, μ_R)` that shifts the mean
                before the noise is added (cost guidance); β̃_i is the unscaled posterior
                variance.
        Returns:
            t_{i−1} (B, 3), R_{i−1} (B, 3, 3).
        """
        schedule = self.schedule
        i = int(_check_steps(i, schedule))
        _check_eps(eps, _check_pose(t_i, R_i))
        if self.clip_t0 is not None:
            eps = clip_start_translation(t_i, eps, i, schedule, self.clip_t0)
        # 1. posterior mean from the predicted noise
        if self.mean == "tangent":
            t_mean, R_mean = posterior_mean_tangent(t_i, R_i, eps, i, schedule)
        else:
            t0_hat, R0_hat = predict_start(t_i, R_i, eps, i, schedule)
            t_mean, R_mean = posterior_mean_from_start(t_i, R_i, t0_hat, R0_hat, i, schedule)
        variance = float(schedule.posterior_variances[i])
        # 2. optional guidance shifts the mean
        if guide is not None:
            t_mean, R_mean = guide(t_mean, R_mean, i, variance)
        # 3. add noise of covariance α·β̃_i (β̃_1 = 0: the last step is the mean)
        noise = draw_step_noise(np.sqrt(self.temperature * variance), t_mean.shape[:-1], rng)
        return apply_step_noise(t_mean, R_mean, noise)

    def sample(
        self,
        eps_fn: EpsFn,
        t_N: np.ndarray,
        R_N: np.ndarray,
        rng: np.random.Generator,
        guide: Guide | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """From G_N (t_N (B, 3), R_N (B, 3, 3), e.g. `sample_prior`) to G_0 over all N steps;
        eps_fn: `eps_fn(t (B, 3), R (B, 3, 3), i) -> (B, 6)`, the trained noise predictor."""
        _check_pose(t_N, R_N)
        t, R = t_N, R_N
        for i in self.timesteps:
            # 1. predict the noise of the current sample
            eps = _call_eps(eps_fn, t, R, int(i))
            # 2. step to i − 1: posterior mean, guidance, noise
            t, R = self.step(t, R, eps, int(i), rng, guide)
        return t, R


@dataclass(frozen=True)
class DDIMScheduler:
    """DDIM (Song et al.) over the subsequence `ddim_timesteps(N, num_inference_steps, kind)`,
    group-consistent on SO(3), configured once; `step` takes the data.

    The prior sample is taken as G at the subsequence's first step: N for "uniform",
    ⌊0.8 N⌋ + 1 for "quadratic" (Song et al.'s; see `ddim_timesteps`).

    eta: η ≥ 0; 0 is deterministic, 1 matches the DDPM posterior variance of a jump.
    temperature: α ∈ [0, 1] scaling the fresh noise's covariance (no effect at η = 0).
    clip_t0: optional bound of the normalised translation; see `clip_start_translation`.
    """

    schedule: DiffusionSchedule
    num_inference_steps: int = 10
    kind: str = "quadratic"
    eta: float = 0.0
    temperature: float = 1.0
    clip_t0: float | None = None

    def __post_init__(self) -> None:
        if self.eta < 0.0:
            raise ValueError(f"eta must be ≥ 0, got {self.eta}")
        _check_temperature(self.temperature)

    @property
    def timesteps(self) -> np.ndarray:
        """The subsequence i_K > … > i_0 = 0 (`ddim_timesteps`)."""
        return ddim_timesteps(self.schedule.num_steps, self.num_inference_steps, self.kind)

    @property
    def jumps(self) -> int:
        """How many steps `sample` takes (each calls the guide once): one per pair of
        timesteps."""
        return len(self.timesteps) - 1

    def step(
        self,
        t_i: np.ndarray,
        R_i: np.ndarray,
        eps: np.ndarray,
        i: int,
        i_prev: int,
        rng: np.random.Generator | None = None,
        guide: Guide | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """One DDIM jump from step i to i_prev < i.

        σ = η √((1 − ᾱ_prev)/(1 − ᾱ_i)) √(1 − ᾱ_i/ᾱ_prev); with Ĝ_0 = predict_start(G_i, ε):
        t_prev = √ᾱ_prev t̂_0 + √(1 − ᾱ_prev − σ²) ε_t + √α σ z and
        R_prev = IGSO(3)(I, √α σ) · Exp(√(1 − ᾱ_prev − σ²) ε_R) · λ(√ᾱ_prev, R̂_0),
        i.e. the forward marginal at i_prev re-applied to R̂_0 with the same noise direction;
        α is the paper's low temperature, scaling the jump's covariance σ² as in
        `DDPMScheduler.step` (at η = 1 a jump of one step is DDPM's, at any α).

        Args:
            t_i: (B, 3). R_i: (B, 3, 3). eps: (B, 6). i: in [1, N]. i_prev: in [0, i).
            rng: needed when eta > 0 (None is fine for the deterministic η = 0).
            guide: optional `guide(μ_t, μ_R, i, v) -> (μ_t, μ_R)` applied before the noise,
                with v the jump's posterior variance at η = 1, so guidance does not vanish at
                η = 0.
        Returns:
            t_prev (B, 3), R_prev (B, 3, 3).
        """
        schedule = self.schedule
        i = int(_check_steps(i, schedule))
        if not 0 <= i_prev < i:
            raise ValueError(f"i_prev must lie in [0, {i}), got {i_prev}")
        if self.eta > 0.0 and rng is None:
            raise ValueError("rng is required when eta > 0")
        # 1. the jump's noise level
        ab_prev = schedule.alpha_bars[i_prev]
        variance = ddim_jump_variance(schedule, i, i_prev)
        sigma = self.eta * np.sqrt(variance)
        direction = np.sqrt(max(1.0 - ab_prev - sigma**2, 0.0))
        # 2. predicted start
        _check_eps(eps, _check_pose(t_i, R_i))
        if self.clip_t0 is not None:
            eps = clip_start_translation(t_i, eps, i, schedule, self.clip_t0)
        t0_hat, R0_hat = predict_start(t_i, R_i, eps, i, schedule)
        # 3. re-noise the prediction to i_prev along the predicted noise direction
        t_mean = np.sqrt(ab_prev) * t0_hat + direction * eps[..., :3]
        R_mean = rotvec_to_rotmat(direction * eps[..., 3:]) @ geodesic_interpolate(
            np.sqrt(ab_prev), R0_hat
        )
        # 4. optional guidance shifts the mean
        if guide is not None:
            t_mean, R_mean = guide(t_mean, R_mean, i, variance)
        if sigma == 0.0 or self.temperature == 0.0:
            return t_mean, R_mean
        # 5. fresh noise of covariance α σ²
        noise = draw_step_noise(np.sqrt(self.temperature) * sigma, t_mean.shape[:-1], rng)
        return apply_step_noise(t_mean, R_mean, noise)

    def sample(
        self,
        eps_fn: EpsFn,
        t_N: np.ndarray,
        R_N: np.ndarray,
        rng: np.random.Generator | None = None,
        guide: Guide | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """From the prior (t_N (B, 3), R_N (B, 3, 3), e.g. `sample_prior`) to G_0 over
        `timesteps`; eps_fn: `eps_fn(t (B, 3), R (B, 3, 3), i) -> (B, 6)`."""
        _check_pose(t_N, R_N)
        t, R = t_N, R_N
        for i, i_prev in itertools.pairwise(self.timesteps):
            # 1. predict the noise of the current sample
            eps = _call_eps(eps_fn, t, R, int(i))
            # 2. jump to i_prev
            t, R = self.step(t, R, eps, int(i), int(i_prev), rng, guide)
        return t, R
