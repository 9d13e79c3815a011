"""Continuous-time actor-critic TD(lambda) (sec. 3.2.3, eqs. 3.11-3.18; Appendix D, D.20-D.24)."""

import math

import numpy as np
import pytest

from standup.learning.actor_critic import (
    Action,
    ActorCritic,
    ActorCriticParams,
    TDCritic,
    h,
)
from standup.learning.ingnet import INGnet, INGnetParams

TAU, KAPPA, DT = 0.5, 0.1, 0.01


def test_h_has_unit_slope_and_saturates_at_one():
    assert float(h(0.0)) == 0.0
    assert (float(h(1e-6)) / 1e-6) == pytest.approx(1.0, rel=1e-9)
    assert float(h(1e9)) == pytest.approx(1.0, abs=1e-8)
    assert float(h(-1e9)) == pytest.approx(-1.0, abs=1e-8)
    assert np.all(np.abs(h(np.linspace(-100, 100, 101))) < 1.0)


def _critic_with_units() -> TDCritic:
    params = ActorCriticParams(tau=TAU, kappa=KAPPA, dt=DT, alpha_c=0.5)
    critic = TDCritic(params, INGnetParams(mu=(1.0,)))
    critic.net = INGnet.from_arrays(
        critic.net.params, [[0.0], [1.0]], [[1.0], [1.0]], [[0.2], [-0.4]]
    )
    return critic


def test_two_critic_steps_follow_d20_to_d24():
    critic = _critic_with_units()
    net = INGnet.from_arrays(critic.net.params, [[0.0], [1.0]], [[1.0], [1.0]], [[0.2], [-0.4]])
    x0, x1, x2, r1, r2 = [0.2], [0.3], [0.4], -0.7, -0.6
    critic.reset(x0)
    v_bar = float(net.output(x0)[0])  # Appendix D step 1: V_bar(0) = V(x(0))
    e = net.activations(x0) * DT  # D.20 from e = 0
    v1 = float(net.output(x1)[0])
    delta1 = r1 - v1 / TAU + (v1 - v_bar) / KAPPA  # D.21
    assert critic.update(x0, r1, x1) == pytest.approx(delta1, rel=1e-12)
    net.weights[:, 0] += 0.5 * delta1 * e  # D.22
    np.testing.assert_allclose(critic.net.weights, net.weights, rtol=1e-12)
    v_bar = (1 - DT / KAPPA) * v_bar + (DT / KAPPA) * v1  # D.24, with the V that entered D.21
    e = (1 - DT / KAPPA) * e + net.activations(x1) * DT
    v2 = float(net.output(x2)[0])
    delta2 = r2 - v2 / TAU + (v2 - v_bar) / KAPPA
    assert critic.update(x1, r2, x2) == pytest.approx(delta2, rel=1e-12)
    net.weights[:, 0] += 0.5 * delta2 * e
    np.testing.assert_allclose(critic.net.weights, net.weights, rtol=1e-12)
    assert critic.net.n_units == 2  # a_k(0.3), a_k(0.4) > a_min: nothing allocated


def test_terminal_reward_is_the_value_of_the_terminal_state():
    critic = _critic_with_units()
    x0, x1 = [0.2], [0.3]
    critic.reset(x0)
    v_bar = critic.value(x0)
    r_terminal = 1.0
    delta = critic.update(x0, 0.0, x1, terminal_value=r_terminal)
    assert delta == pytest.approx(0.0 - r_terminal / TAU + (r_terminal - v_bar) / KAPPA)
    with pytest.raises(RuntimeError, match="reset"):
        critic.update(x1, 0.0, [0.4])  # the trial ended with the terminal step


def test_actor_step_follows_d23_and_allocates_at_new_states():
    params = ActorCriticParams(tau=TAU, kappa=KAPPA, dt=DT, alpha_c=0.0, alpha_a=0.3, u_max=2.0)
    net = INGnetParams(mu=(1.0,))
    ac = ActorCritic(params, net, net, n_outputs=2)
    ac.critic.net = INGnet.from_arrays(net, [[0.0]], [[1.0]], [[-0.5]])
    ac.actor = INGnet.from_arrays(net, [[0.0], [1.0]], [[1.0], [1.0]], [[0.1, 0.0], [0.3, -0.2]])
    x, x_next = [0.2], [0.21]
    ac.reset(x, np.random.default_rng(0))
    b_a = ac.actor.activations(x)
    w0 = ac.actor.weights.copy()
    f = ac.actor.output(x)
    noise = np.array([0.4, -1.0])
    action = Action(u=2.0 * h(f + 0.25 * noise), f=f, noise=noise, sigma=0.25, value=-0.5)
    delta = ac.update(x, action, -1.0, x_next)
    np.testing.assert_allclose(ac.actor.weights, w0 + 0.3 * delta * np.outer(b_a, 0.25 * noise))
    assert ac.actor.n_units == 2
    # Far from every unit, with a TD error: a new actor unit at x(t) with w = f(x), and a new
    # critic unit at x(t + dt) with w = V(x(t + dt)): the functions do not jump there.
    far, far_next = [5.0], [5.01]
    ac.reset(far, np.random.default_rng(0))
    f_far = ac.actor.output(far)
    action = Action(u=f_far, f=f_far, noise=noise, sigma=0.25, value=-0.5)
    delta = ac.update(far, action, -2.0, far_next)
    assert delta == pytest.approx(-2.0 + 0.5 / TAU)
    assert ac.actor.n_units == 3
    np.testing.assert_allclose(ac.actor.weights[2], f_far)
    np.testing.assert_allclose(ac.actor.centres[2], far)
    assert ac.critic.net.n_units == 2
    assert ac.critic.net.weights[1, 0] == pytest.approx(-0.5)
    np.testing.assert_allclose(ac.critic.net.centres[1], far_next)


def test_act_uses_value_dependent_noise_size_and_saturates():
    params = ActorCriticParams(u_max=24.0, v1=0.5)
    net = INGnetParams(mu=(1.0,))
    ac = ActorCritic(params, net, net, n_outputs=1)
    ac.critic.net = INGnet.from_arrays(net, [[0.0]], [[1.0]], [[0.25]])
    ac.actor = INGnet.from_arrays(net, [[0.0]], [[1.0]], [[50.0]])
    rng = np.random.default_rng(1)
    ac.reset([0.0], rng)
    a = ac.act([0.0], rng, sigma_s=0.4)
    assert a.value == pytest.approx(0.25)
    assert a.sigma == pytest.approx(0.4 * 0.25)  # sigma_s min[1, max[0, V1 - V]]
    assert a.u[0] == pytest.approx(24.0 * float(h(50.0 + a.sigma * a.noise[0])))
    assert 23.0 < a.u[0] < 24.0


def _ring_state(theta: float) -> np.ndarray:
    return np.array([math.cos(theta), math.sin(theta)])


def test_critic_converges_to_the_analytic_value_of_a_continuing_drift():
    """theta' = omega on a circle (input (cos, sin)), reward r = cos(theta), no terminal state.

    V*(theta) = int_0^inf e^{-s/tau} cos(theta + omega s) ds
              = Re[tau e^{i theta} / (1 - i omega tau)]  (amplitude 0.447 for omega = 1 rad/s).
    Appendix D estimates dV/dt by the lagging V_bar; for this reward its fixed point delta = 0
    is V_D = Re[tau (1 + i omega kappa) e^{i theta}
    / (1 - i omega (tau - kappa))], 0.021 away from V*. Thesis rates (alpha_c = 0.02), 300 s.
    """
    omega = 1.0
    critic = TDCritic(ActorCriticParams(), INGnetParams(mu=(3.0, 3.0)))
    rng = np.random.default_rng(0)
    for _ in range(100):
        theta = rng.uniform(0.0, 2 * math.pi)
        critic.reset(_ring_state(theta))
        for _ in range(300):  # 3 s trials, ended by a time limit: no final update (sec. 3.2.3)
            theta_next = theta + omega * DT
            critic.update(_ring_state(theta), math.cos(theta_next), _ring_state(theta_next))
            theta = theta_next
    thetas = np.linspace(0.0, 2 * math.pi, 72, endpoint=False)
    learned = np.array([critic.value(_ring_state(t)) for t in thetas])
    v_star = (TAU * np.exp(1j * thetas) / (1 - 1j * omega * TAU)).real
    gain_d = TAU * (1 + 1j * omega * KAPPA) / (1 - 1j * omega * (TAU - KAPPA))
    v_d = (gain_d * np.exp(1j * thetas)).real
    assert np.abs(learned - v_star).max() < 0.06
    assert np.abs(learned - v_d).max() < 0.04
    assert np.abs(learned - v_star).mean() < 0.03


def _linear_value_run(terminal_value_of_goal: float, n_trials: int = 150) -> TDCritic:
    """x' = c = 0.5 on [0, 1], terminal at x >= 1. With r(x) = x / tau - c the value with
    terminal reward V(1) = 1 is V*(x) = x exactly (V = tau (r + dV/dt), eq. 2.6); for a reward
    linear in time the lag of V_bar cancels, so V* is also the fixed point of Appendix D."""
    c = 0.5
    critic = TDCritic(ActorCriticParams(), INGnetParams(mu=(5.0,)))
    rng = np.random.default_rng(0)
    for _ in range(n_trials):
        x = rng.uniform(0.0, 0.9)
        critic.reset([x])
        while True:
            x_next = x + c * DT
            r = x_next / TAU - c
            if x_next >= 1.0:
                critic.update([x], r, [x_next], terminal_value=terminal_value_of_goal)
                break
            critic.update([x], r, [x_next])
            x = x_next
    return critic


def test_critic_with_terminal_reward_converges_to_the_analytic_value():
    critic = _linear_value_run(terminal_value_of_goal=1.0)
    xs = np.linspace(0.0, 0.9, 19)
    error = np.array([critic.value([x]) for x in xs]) - xs
    assert np.abs(error).max() < 0.07
    assert np.abs(error).mean() < 0.04
    # The terminal reward is what ties V down near the goal: with V(goal) = 0 instead the
    # analytic value x - exp(-(1 - x) / (c tau)) is 0.23 at x = 0.9, and the same run learns
    # a value well below the right one there (0.57 against 0.87).
    wrong = _linear_value_run(terminal_value_of_goal=0.0)
    assert critic.value([0.9]) - wrong.value([0.9]) > 0.2


def _point_to_target(ac: ActorCritic, rng: np.random.Generator, sigma_s: float, learn: bool):
    """p' = u, |u| < 1; start at p = 0; reach |p - 1| < 0.05 (terminal reward +1, as 3.20) within
    3 s; leaving |p| < 2 is a fall (terminal reward -1.5, as 3.20). Running reward shaped as 3.19:
    r = exp(-(p - 1)^2 / 0.5^2) - 1. Returns the time to the target, or None."""
    x = np.array([0.0])
    ac.reset(x, rng)
    for k in range(300):
        a = ac.act(x, rng, sigma_s)
        x_next = x + a.u * DT
        if abs(x_next[0] - 1.0) < 0.05:
            if learn:
                ac.update(x, a, 0.0, x_next, terminal_value=1.0)
            return (k + 1) * DT
        if abs(x_next[0]) > 2.0:
            if learn:
                ac.update(x, a, -1.0, x_next, terminal_value=-1.5)
            return None
        if learn:
            ac.update(x, a, math.exp(-(((x_next[0] - 1.0) / 0.5) ** 2)) - 1.0, x_next)
        x = x_next
    return None


def _point_learner() -> ActorCritic:
    net = INGnetParams(mu=(5.0,))
    return ActorCritic(ActorCriticParams(u_max=1.0), net, net, n_outputs=1)


def test_actor_critic_learns_to_reach_a_target_within_80_trials():
    """Thesis rates and time constants; seeds 0-5 all reach the target greedily in < 1.8 s after
    80 trials (the fastest possible is 0.95 s; f = 0 never reaches it without noise)."""
    ac = _point_learner()
    rng = np.random.default_rng(0)
    assert _point_to_target(ac, rng, sigma_s=0.0, learn=False) is None
    for _ in range(80):
        _point_to_target(ac, rng, sigma_s=0.5, learn=True)
    t_greedy = _point_to_target(ac, rng, sigma_s=0.0, learn=False)
    assert t_greedy is not None and t_greedy < 1.8
    assert ac.actor.output([0.5])[0] > 0.5  # learned to push toward the target


def test_same_seed_gives_the_same_weights():
    runs = []
    for _ in range(2):
        ac = _point_learner()
        rng = np.random.default_rng(42)
        for _ in range(5):
            _point_to_target(ac, rng, sigma_s=0.5, learn=True)
        runs.append(ac)
    a, b = runs
    assert a.actor.n_units == b.actor.n_units > 0
    assert np.array_equal(a.actor.weights, b.actor.weights)
    assert np.array_equal(a.critic.net.weights, b.critic.net.weights)
    assert np.array_equal(a.critic.net.centres, b.critic.net.centres)


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="kappa"):
        ActorCriticParams(dt=0.2, kappa=0.1)
    with pytest.raises(ValueError, match="dimensions"):
        ActorCritic(ActorCriticParams(), INGnetParams(mu=(1.0,)), INGnetParams(mu=(1.0, 1.0)), 1)
