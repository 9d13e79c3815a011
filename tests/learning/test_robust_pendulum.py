"""Robust RL on the nonlinear swing-up (sec. 5.4.2): the value-gradient control and disturbance
(5.32, 5.33) and reward (5.42) on a known critic, the disturbance torque in the pendulum, and
standard model-based RL learning the swing-up within a stated number of trials."""

from __future__ import annotations

import math

import numpy as np
import pytest

from standup.learning.actor_critic import ActorCriticParams
from standup.learning.ingnet import INGnet, INGnetParams
from standup.learning.pendulum import Pendulum, PendulumParams
from standup.learning.robust_pendulum import RobustSwingUpParams, RobustValueGradient, mass_scan, run_robust_trial, swings_up

CRITIC = ActorCriticParams(tau=1.0, kappa=0.1, alpha_c=0.05, alpha_a=0.0, dt=0.01, u_max=5.0, v1=0.0, tau_n=1.0)
NET = INGnetParams(mu=(2.0, 0.8))


def agent_with_value(params: RobustSwingUpParams, weights: tuple[float, float],
                     theta: float = 0.0) -> RobustValueGradient:
    """A learner whose critic has two units at (theta, -1 rad/s) and (theta, +1 rad/s): V
    rises with theta' when weights[1] > weights[0]."""
    agent = RobustValueGradient(params, CRITIC, NET)
    agent.critic.net = INGnet.from_arrays(NET, [[theta, -1.0], [theta, 1.0]], [[2.0, 0.8], [2.0, 0.8]],
                                          [[weights[0]], [weights[1]]])
    return agent


def v_omega(agent: RobustValueGradient, x: np.ndarray, h: float = 1e-6) -> float:
    f = agent.critic.value
    return (f(x + [0.0, h]) - f(x - [0.0, h])) / (2 * h)


def test_small_drives_are_5_32_and_5_33_and_large_ones_saturate():
    x = np.array([0.3, 0.0])
    p = RobustSwingUpParams(gamma=0.5, w_max=2.5)
    gentle = agent_with_value(p, (-0.01, 0.01))
    vo = v_omega(gentle, x)
    u, w = gentle.act(x)                                   # no rng: no exploration noise
    assert vo > 0
    assert u == pytest.approx(p.g * vo / (2 * p.R), rel=1e-3)             # eq. 5.32
    assert w == pytest.approx(-p.g * vo / (2 * p.gamma ** 2), rel=1e-3)   # eq. 5.33: against the control
    steep = agent_with_value(p, (-50.0, 50.0))
    u, w = steep.act(x)
    assert u == pytest.approx(5.0, abs=1e-6) and w == pytest.approx(-2.5, abs=1e-6)
    assert steep.act(x, disturb=False)[1] == 0.0
    assert agent_with_value(RobustSwingUpParams(gamma=math.inf), (-50.0, 50.0)).act(x)[1] == 0.0


def test_the_reward_is_5_42_and_the_disturbance_is_a_torque_after_the_clip():
    agent = RobustValueGradient(RobustSwingUpParams(gamma=0.5), CRITIC, NET)
    assert agent.reward(0.4, 2.0, -1.0) == pytest.approx(math.cos(0.4) - 1 - 0.04 * 4 + 0.25 * 1)
    standard = RobustValueGradient(RobustSwingUpParams(gamma=math.inf), CRITIC, NET)
    assert standard.reward(0.4, 2.0, 0.0) == pytest.approx(math.cos(0.4) - 1 - 0.04 * 4)
    env = Pendulum(PendulumParams())
    env.reset(np.random.default_rng(0))
    env.theta, env.omega = math.pi, 0.0
    env.step(100.0, disturbance=1.0)                       # 5 N m after the clip, plus 1
    assert env.omega == pytest.approx(6.0 * 0.01, rel=1e-2)


@pytest.mark.parametrize("kw,needle", [(dict(gamma=0.0), "gamma"), (dict(R=-1.0), "R"), (dict(w_max=-1.0), "w_max")])
def test_bad_parameters_are_refused(kw, needle):
    with pytest.raises(ValueError, match=needle):
        RobustSwingUpParams(**kw)


def test_the_model_gain_scales_both_drives():
    # g = 1 / (m l^2) of the model: a model twice as heavy halves both small drives
    x = np.array([0.3, 0.0])
    light = agent_with_value(RobustSwingUpParams(gamma=0.5, g=1.0), (-0.01, 0.01)).act(x)
    heavy = agent_with_value(RobustSwingUpParams(gamma=0.5, g=0.5), (-0.01, 0.01)).act(x)
    assert heavy[0] == pytest.approx(0.5 * light[0], rel=1e-3) and heavy[1] == pytest.approx(0.5 * light[1], rel=1e-3)


def test_a_trial_drives_the_pendulum_with_the_disturber_and_evaluation_leaves_it_out():
    # A critic whose V rises with theta': the control pushes +5 N m, the disturber -2.5 N m.
    # While learning the pendulum gets both; the frozen evaluation gets the control alone.
    # units at the hanging posture (wrapped theta = -pi), where the trial starts exactly
    base = PendulumParams(trial_time=0.05, start_spread=0.0)
    params = RobustSwingUpParams(gamma=0.5, w_max=2.5, sigma_s=0.0)
    env = Pendulum(base)
    run_robust_trial(agent_with_value(params, (-50.0, 50.0), -math.pi), env, np.random.default_rng(0), learn=True)
    assert env.omega == pytest.approx((5.0 - 2.5) * 0.05, rel=0.02)      # hanging: gravity ~0 nearby
    run_robust_trial(agent_with_value(params, (-50.0, 50.0), -math.pi), env, np.random.default_rng(0),
                     learn=False, disturb=False)
    assert env.omega == pytest.approx(5.0 * 0.05, rel=0.02)


def test_standard_model_based_rl_learns_the_swing_up_within_100_trials():
    """gamma = inf (no disturber), seed 0: untrained it does not swing up; within 100 trials
    from random starts the frozen controller swings up from hanging and holds the last 5 s of
    20 s (bench/runs/E9/gamma_inf: the first trial upright for 15 s of 20 comes at trial
    21-97 of the five seeds, 54 for seed 0)."""
    base = PendulumParams(trial_time=20.0)
    agent = RobustValueGradient(RobustSwingUpParams(gamma=math.inf), CRITIC, NET)
    assert not swings_up(agent, 1.0, 0.01, base)
    assert mass_scan(agent, base, np.array([1.0, 1.1]))["max_m_contiguous"] == 0.0
    env, rng = Pendulum(base), np.random.default_rng(0)
    for _ in range(100):
        run_robust_trial(agent, env, rng, random_start=True)
    assert swings_up(agent, 1.0, 0.01, base)
    scan = mass_scan(agent, base, np.array([1.0, 1.1, 5.0]))
    assert scan["swings_up"][0] and not scan["swings_up"][2]         # 5 kg: gravity's torque is 49 N m
    assert scan["max_m_contiguous"] >= 1.0 and scan["max_m_any"] >= scan["max_m_contiguous"]
    # with each pendulum's own input gain: at the 1 kg learned on it is the same controller;
    # the agent itself keeps the gain it learned with
    true = mass_scan(agent, base, np.array([1.0, 1.1, 5.0]), true_gain=True)
    assert true["swings_up"][0] and not true["swings_up"][2] and agent.params.g == 1.0


def test_a_robust_learner_learns_with_its_disturber():
    """gamma = 0.6, W_max = 2.5 N m, seed 0: within 150 trials against the disturber the frozen
    controller swings up the 1-kg pendulum (bench/runs/E9/gamma_0.6: the first trial upright
    for 15 s of 20 at trial 33-116, 51 for seed 0)."""
    base = PendulumParams(trial_time=20.0)
    agent = RobustValueGradient(RobustSwingUpParams(gamma=0.6), CRITIC, NET)
    env, rng = Pendulum(base), np.random.default_rng(0)
    for _ in range(150):
        run_robust_trial(agent, env, rng, random_start=True)
    assert swings_up(agent, 1.0, 0.01, base)
