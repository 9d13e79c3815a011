"""Exploration noise (sec. 3.2.3) and its size schedule (sec. 3.3.1, eq. 3.21)."""

import math

import numpy as np
import pytest

from standup.learning.noise import LowPassNoise, NoiseSchedule, exploration_sigma


def _run(noise: LowPassNoise, n_steps: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    noise.reset(rng)
    return np.array([noise.step(rng) for _ in range(n_steps)])


def test_stationary_std_and_autocorrelation_time_match_tau_n():
    dt, tau_n = 0.01, 0.1
    n = _run(LowPassNoise(2, tau_n=tau_n, dt=dt), 200_000, seed=3)  # 2,000 s, 20,000 tau_n
    assert n.mean(axis=0) == pytest.approx([0.0, 0.0], abs=0.03)
    # Over 20,000 tau_n the sample std and the autocorrelations scatter by about 0.005 (seeds 0-5).
    assert n.std(axis=0) == pytest.approx([1.0, 1.0], abs=0.03)
    x = n[:, 0] - n[:, 0].mean()
    for lag_steps in (5, 10, 20):
        rho = float(x[:-lag_steps] @ x[lag_steps:]) / float(x @ x)
        assert rho == pytest.approx(math.exp(-lag_steps * dt / tau_n), abs=0.02)
    # Integrated autocorrelation time: sum_k rho_k dt ~ tau_n - dt/2 for an exponential.
    rhos = [float(x[:-k] @ x[k:]) / float(x @ x) for k in range(1, 60)]
    assert dt * (0.5 + sum(rhos)) == pytest.approx(tau_n, rel=0.1)
    # Channels are independent.
    assert abs(np.corrcoef(n[:, 0], n[:, 1])[0, 1]) < 0.02


def test_statistics_do_not_depend_on_the_step():
    fine = _run(LowPassNoise(1, tau_n=0.1, dt=0.002), 200_000, seed=4)[:, 0]
    assert fine.std() == pytest.approx(1.0, abs=0.04)
    lag = 50  # 0.1 s
    x = fine - fine.mean()
    assert float(x[:-lag] @ x[lag:]) / float(x @ x) == pytest.approx(math.exp(-1.0), abs=0.04)


def test_same_seed_same_noise():
    a = _run(LowPassNoise(2), 50, seed=7)
    b = _run(LowPassNoise(2), 50, seed=7)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, _run(LowPassNoise(2), 50, seed=8))


def test_schedule_eq_3_21_at_m1_m2_and_between():
    s = NoiseSchedule()  # m1 = 300, m2 = 600, sigma1 = 0.5, sigma2 = 0.1, sigma0 = 0.01
    assert s.sigma_s(0, final_subgoal=False) == 0.5
    assert s.sigma_s(300, final_subgoal=False) == 0.5
    assert s.sigma_s(450, final_subgoal=False) == pytest.approx(0.3)
    assert s.sigma_s(375, final_subgoal=False) == pytest.approx(0.4)
    assert s.sigma_s(600, final_subgoal=False) == pytest.approx(0.1)
    assert s.sigma_s(1000, final_subgoal=False) == 0.1
    for m in (0, 300, 450, 600, 1000):
        assert s.sigma_s(m, final_subgoal=True) == 0.01
    # Continuous at both ends of the ramp.
    assert s.sigma_s(301, False) == pytest.approx(0.5 - 0.4 / 300)
    assert s.sigma_s(599, False) == pytest.approx(0.1 + 0.4 / 300)


def test_noise_size_is_clipped_by_the_value():
    # sigma = sigma_s min[1, max[0, V1 - V]], V1 = 0.5
    assert exploration_sigma(0.5, 0.5, -2.0) == 0.5
    assert exploration_sigma(0.5, 0.5, -0.5) == 0.5
    assert exploration_sigma(0.5, 0.5, 0.25) == pytest.approx(0.125)
    assert exploration_sigma(0.5, 0.5, 0.5) == 0.0
    assert exploration_sigma(0.5, 0.5, 3.0) == 0.0


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="m1"):
        NoiseSchedule(m1=600, m2=300)
    with pytest.raises(ValueError, match="tau_n"):
        LowPassNoise(1, tau_n=0.0)
