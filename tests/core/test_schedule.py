import dataclasses
import json
import math

import numpy as np
import pytest

from gdn_core.schedule import DiffusionSchedule, cosine_schedule, ddim_timesteps


def _nichol_betas(num_steps: int, s: float, max_beta: float) -> list[float]:
    """Naive loop transcription of Nichol & Dhariwal's `betas_for_alpha_bar`."""

    def alpha_bar(u: float) -> float:
        return math.cos((u + s) / (1 + s) * math.pi / 2) ** 2

    return [
        min(1 - alpha_bar((k + 1) / num_steps) / alpha_bar(k / num_steps), max_beta)
        for k in range(num_steps)
    ]


@pytest.mark.parametrize("num_steps", [1, 10, 100, 1000])
def test_cosine_matches_nichol_dhariwal(num_steps):
    sched = cosine_schedule(num_steps)
    betas = _nichol_betas(num_steps, 0.008, 0.999)
    np.testing.assert_allclose(sched.betas[1:], betas, rtol=1e-12, atol=1e-15)
    # ᾱ_i = f(i)/f(0) wherever β was not clipped (every step but the last).
    f = np.cos((np.arange(num_steps + 1) / num_steps + 0.008) / 1.008 * np.pi / 2) ** 2
    np.testing.assert_allclose(sched.alpha_bars[:-1], (f / f[0])[:-1], rtol=1e-12)
    assert sched.betas[-1] == 0.999  # f(N) = 0, so the last β is the clip value


def test_schedule_is_self_consistent():
    sched = cosine_schedule(100)
    assert sched.betas[0] == 0 and sched.alpha_bars[0] == 1 and sched.posterior_variances[0] == 0
    np.testing.assert_array_equal(sched.alphas, 1 - sched.betas)
    np.testing.assert_allclose(sched.alpha_bars, np.cumprod(sched.alphas), rtol=1e-14)
    assert np.all(np.diff(sched.alpha_bars) < 0)  # strictly decreasing
    assert 0 < sched.alpha_bars[-1] < 1e-6  # essentially pure noise at i = N
    for i in range(1, 101):
        ab, ab_prev, beta = sched.alpha_bars[i], sched.alpha_bars[i - 1], sched.betas[i]
        assert sched.posterior_variances[i] == pytest.approx((1 - ab_prev) / (1 - ab) * beta)
    assert sched.posterior_variances[1] == 0  # the last reverse step is deterministic
    assert np.all(sched.posterior_variances[1:] <= sched.betas[1:])


def test_schedule_is_immutable():
    sched = cosine_schedule(10)
    with pytest.raises(ValueError):
        sched.betas[3] = 0.5
    with pytest.raises(dataclasses.FrozenInstanceError):
        sched.num_steps = 5


def test_schedule_rejects_bad_parameters_and_arrays():
    for kwargs in ({"num_steps": 0}, {"s": 0.0}, {"max_beta": 1.0}, {"num_steps": 2.5}):
        with pytest.raises(ValueError):
            cosine_schedule(**kwargs)
    good = cosine_schedule(5)
    with pytest.raises(ValueError, match="shape"):
        dataclasses.replace(good, betas=good.betas[:-1].copy())
    bad = good.alpha_bars.copy()
    bad[0] = 0.9
    with pytest.raises(ValueError, match="index 0"):
        dataclasses.replace(good, alpha_bars=bad)


def test_metadata_round_trip():
    sched = cosine_schedule(37, s=0.01, max_beta=0.99)
    meta = json.loads(json.dumps(sched.to_metadata()))  # must survive JSON
    assert meta == {"name": "cosine", "num_steps": 37, "s": 0.01, "max_beta": 0.99}
    again = DiffusionSchedule.from_metadata(meta)
    for name in ("betas", "alphas", "alpha_bars", "posterior_variances"):
        np.testing.assert_array_equal(getattr(again, name), getattr(sched, name))


@pytest.mark.parametrize(
    "meta",
    [
        {"name": "linear", "num_steps": 10, "s": 0.008, "max_beta": 0.999},
        {"name": "cosine", "num_steps": 10, "s": 0.008},
        {"name": "cosine", "num_steps": 10, "s": 0.008, "max_beta": 0.999, "extra": 1},
        {"name": "cosine", "num_steps": 10.0, "s": 0.008, "max_beta": 0.999},
        {"name": "cosine", "num_steps": 10, "s": 0.008, "max_beta": 1.5},
    ],
)
def test_from_metadata_rejects_bad_metadata(meta):
    with pytest.raises(ValueError):
        DiffusionSchedule.from_metadata(meta)


def _quadratic_naive(num_steps: int, k: int) -> list[int]:
    """Loop transcription: start M = max(⌊0.8 N⌋ + 1, K), i_j = round(M (j/K)²), each step pushed
    above the one before it, listed from i_K down to 0."""
    top = max(int(0.8 * num_steps) + 1, k)
    steps = [0]
    for j in range(1, k + 1):
        steps.append(max(round(top * (j / k) ** 2), steps[-1] + 1))
    return steps[::-1]


@pytest.mark.parametrize("kind", ["uniform", "quadratic"])
@pytest.mark.parametrize(
    "num_steps,k", [(100, 10), (100, 1), (100, 100), (100, 50), (100, 81), (100, 90), (7, 3)]
)
def test_ddim_timesteps_properties(kind, num_steps, k):
    steps = ddim_timesteps(num_steps, k, kind)
    assert steps.shape == (k + 1,)
    assert np.issubdtype(steps.dtype, np.integer)
    top = num_steps if kind == "uniform" else max(int(0.8 * num_steps) + 1, k)
    assert steps[0] == top and steps[-1] == 0
    assert np.all(np.diff(steps) < 0)
    if kind == "quadratic":
        np.testing.assert_array_equal(steps, _quadratic_naive(num_steps, k))


def test_ddim_timesteps_values_and_density():
    np.testing.assert_array_equal(ddim_timesteps(100, 10, "uniform"), np.arange(100, -1, -10))
    quad = ddim_timesteps(100, 10, "quadratic")
    np.testing.assert_array_equal(quad, [81, 66, 52, 40, 29, 20, 13, 7, 3, 1, 0])
    # Quadratic is denser near 0: gaps grow with i, and more of its steps lie below N/4.
    gaps = -np.diff(quad)
    assert np.all(np.diff(gaps) <= 0)
    for k in (5, 10, 20, 50):
        uni, quad = ddim_timesteps(100, k, "uniform"), ddim_timesteps(100, k, "quadratic")
        assert np.sum(quad <= 25) > np.sum(uni <= 25)
    # K = N leaves no freedom: every step is visited.
    np.testing.assert_array_equal(ddim_timesteps(30, 30, "quadratic"), np.arange(30, -1, -1))
    np.testing.assert_array_equal(ddim_timesteps(7, 3, "quadratic"), [6, 3, 1, 0])


def test_ddim_quadratic_starts_where_predict_start_is_well_conditioned():
    """The first jump's predict_start scales the network's error by 1/√ᾱ at the first step:
    ≈ 2000 at N (β_N is clipped), 3.4 at the quadratic start ⌊0.8 N⌋ + 1 = 81."""
    sched = cosine_schedule(100)
    first = ddim_timesteps(100, 10, "quadratic")[0]
    assert 1 / np.sqrt(sched.alpha_bars[100]) > 2000
    assert 3 < 1 / np.sqrt(sched.alpha_bars[first]) < 4


@pytest.mark.parametrize(
    "args", [(100, 0, "uniform"), (100, 101, "uniform"), (100, 10, "cubic"), (100, 2.0, "uniform")]
)
def test_ddim_timesteps_rejects_bad_arguments(args):
    with pytest.raises(ValueError):
        ddim_timesteps(*args)
