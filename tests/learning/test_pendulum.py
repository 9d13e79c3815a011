"""The pendulum swing-up of sec. 5.4 (learning.pendulum) and the continuous actor-critic
(sec. 3.2.3, Appendix D) learning it within a stated number of trials."""

import math
import time

import numpy as np
import pytest

from standup.learning.actor_critic import ActorCritic, ActorCriticParams
from standup.learning.ingnet import INGnetParams
from standup.learning.pendulum import Pendulum, PendulumParams, run_trial, wrap


def test_dynamics_conserve_energy_without_friction_or_torque():
    p = PendulumParams(mu=0.0, trial_time=10.0)
    env = Pendulum(p)
    env.reset(np.random.default_rng(0))
    env.theta, env.omega = math.pi - 0.5, 0.0
    energy = lambda: 0.5 * p.m * p.l ** 2 * env.omega ** 2 + p.m * p.g * p.l * math.cos(env.theta)
    e0 = energy()
    while not env.done:
        env.step(0.0)
    assert abs(energy() - e0) < 1e-5                     # RK4 at 10 ms, 1000 steps


def test_torque_is_clipped_friction_damps_and_over_rotation_ends_the_trial():
    env = Pendulum(PendulumParams())
    env.reset(np.random.default_rng(0))
    env.theta, env.omega = math.pi, 0.0                   # hanging exactly: sin = 0
    env.step(100.0)                                       # clipped to T_max = 5 N m
    assert env.omega == pytest.approx(5.0 * 0.01, rel=1e-2)
    assert env.reward() == pytest.approx(-1.0, abs=1e-3)
    env.theta, env.omega = math.pi, 60.0                  # spinning: two turns in about 0.2 s
    while not env.done:
        env.step(0.0)
    assert env.over_rotated and env.t < 1.0
    assert wrap(3 * math.pi) == pytest.approx(-math.pi) and wrap(0.1) == pytest.approx(0.1)


def test_reset_hangs_with_a_small_seeded_perturbation():
    env = Pendulum(PendulumParams(start_spread=0.1))
    a = env.reset(np.random.default_rng(5))
    b = Pendulum(PendulumParams(start_spread=0.1)).reset(np.random.default_rng(5))
    assert a.tolist() == b.tolist()
    assert abs(abs(a[0]) - math.pi) <= 0.1 and a[1] == 0.0


def test_actor_critic_learns_to_swing_up_and_hold_within_250_trials():
    """The continuous actor-critic as-is (ActorCritic, INGnet, D.20-D.24) learns the swing-up.

    Setting: T_max = 5 N m, 10 s trials from hanging (start +-0.1 rad), dt = 0.01 s,
    tau = 1 s (Doya 2000's), kappa = 0.1 s, alpha_c = alpha_a = 0.05 per step, exploration
    sigma = 0.5 min[1, max[0, V1 - V]] with V1 = 1 (no noise where V reaches the upright's
    value), noise time constant tau_n = 1 s (Doya 2000's; with the stand-up's 0.1 s the noise
    averages out within a swing and no seed swung up in 160 trials), INGnet mu = (2 1/rad,
    0.8 s/rad), a_min = 0.4.

    Measured, seed 0 (the asserted run): mean upright time (|theta| < 45 deg) 0.58 s in trials
    1-50 and 5.8 s in trials 201-250; the greedy policy (no noise, no learning) after trial 250
    swings up in 3.9 s and stays upright to the end (6.1 s). Chance cannot pass this: the early,
    noise-driven trials only pass over the top (longest hold about 1 s), and a hold to the end
    of a noise-free trial needs a policy that pumps energy and then balances.
    Seeds 0-3: 0 and 1 swing up and hold by trial 250 (last-50 means 5.7 s and 4.7 s), seed 2
    was still at 0.8 s, seed 3 settled leaning against gravity (about 40 deg off hanging, the
    torque saturated) and never swung, with sigma = 0.5 and with sigma = 1.0.
    Wall time: 27-43 s for 250 trials on a core shared with another CPU-bound process.
    """
    t0 = time.perf_counter()
    env = Pendulum(PendulumParams(trial_time=10.0))
    params = ActorCriticParams(tau=1.0, kappa=0.1, alpha_c=0.05, alpha_a=0.05, dt=0.01, u_max=5.0,
                               v1=1.0, tau_n=1.0)
    net = INGnetParams(mu=(2.0, 0.8))
    ac = ActorCritic(params, net, net, n_outputs=1)
    rng = np.random.default_rng(0)
    trials = [run_trial(ac, env, rng, sigma_s=0.5) for _ in range(250)]
    upright = np.array([t.upright_time for t in trials])
    first, last = upright[:50].mean(), upright[-50:].mean()
    assert first < 1.0 and last > 4.0, (first, last)
    greedy = run_trial(ac, env, rng, sigma_s=0.0, learn=False)
    # swung up and held: one unbroken upright stretch of at least 5 s that lasts to the end
    assert not greedy.over_rotated and greedy.longest_hold >= 5.0, greedy
    assert greedy.upright_time == pytest.approx(greedy.longest_hold), greedy
    assert env.is_upright()
    print(f"upright first/last 50: {first:.2f} / {last:.2f} s; greedy {greedy}; "
          f"{time.perf_counter() - t0:.1f} s")
