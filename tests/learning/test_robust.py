"""Robust RL in the linear-quadratic case (sec. 5.3.4, 5.4.1): the Riccati solution of eq. 5.35
and its saddle point, and the two learners converging to it."""

from __future__ import annotations

import numpy as np
import pytest

from standup.learning.robust import (
    ActorDisturberCritic,
    LinearPlant,
    LinearQuadratic,
    ValueGradientRRL,
    linear_pendulum,
    p_matrix,
    quadratic_features,
    riccati,
    riccati_residual,
    run_trials,
    saddle_gains,
)

P0 = np.array([[100.0, 20.0], [20.0, 5.0]])      # a stabilising start: u = -20 x1 - 5 x2


def policy_value(lq: LinearQuadratic, Ku: np.ndarray, Kw: np.ndarray) -> np.ndarray:
    """P with V = -x'Px for u = Ku x, w = Kw x, from the Lyapunov equation of that closed loop
    (an independent route to the value: no Riccati, no learning)."""
    n = lq.A.shape[0]
    Ac = lq.A + lq.B2 @ Ku + lq.B1 @ Kw - np.eye(n) / (2 * lq.tau)
    C = lq.Q + Ku.T @ lq.R @ Ku - lq.gamma ** 2 * Kw.T @ Kw
    # Ac'P + P Ac + C = 0, by Kronecker products
    L = np.kron(np.eye(n), Ac.T) + np.kron(Ac.T, np.eye(n))
    return np.linalg.solve(L, -C.reshape(-1)).reshape(n, n)


@pytest.mark.parametrize("tau", [1.0, 0.5])
def test_riccati_solves_5_35_and_its_gains_are_the_saddle_point(tau):
    lq = linear_pendulum(tau=tau)
    P = riccati(lq)
    assert np.max(np.abs(riccati_residual(lq, P))) < 1e-9
    assert np.all(np.linalg.eigvalsh(P) > 0)                       # V = -x'Px <= 0: q is a cost mostly
    Ku, Kw = saddle_gains(lq, P)
    assert np.all(np.linalg.eigvals(lq.A + lq.B2 @ Ku + lq.B1 @ Kw).real < 0)
    assert np.allclose(policy_value(lq, Ku, Kw), P, rtol=1e-9)    # P is the value of its own saddle pair
    # Saddle: any other control does worse (V lower: P larger), any other disturbance does less
    # harm (V higher: P smaller), for every state.
    rng = np.random.default_rng(0)
    for _ in range(20):
        d = rng.normal(0, 1.0, (1, 2))
        worse_u = policy_value(lq, Ku + d, Kw) - P
        kinder_w = P - policy_value(lq, Ku, Kw + 0.3 * d)
        assert np.all(np.linalg.eigvalsh(worse_u) > 0) and np.all(np.linalg.eigvalsh(kinder_w) > 0)


def test_without_disturbance_riccati_is_the_discounted_lqr_of_policy_iteration():
    # gamma -> infinity: the disturber is priced out; Kleinman's policy iteration (Lyapunov
    # solves only) must reach the same P
    lq = linear_pendulum(gamma=1e8)
    Ku = np.array([[-20.0, -5.0]])
    zero = np.zeros((1, 2))
    for _ in range(30):
        P = policy_value(lq, Ku, zero)
        Ku = -np.linalg.solve(lq.R, lq.B2.T @ P)
    assert np.allclose(riccati(lq), P, rtol=1e-7)


@pytest.mark.parametrize("m,gamma", [(1.0, 1.0), (1.0, 0.9), (1.0, 0.5), (2.0, 1.5), (2.0, 0.3)])
def test_a_gamma_below_the_h_infinity_bound_is_refused(m, gamma):
    # For the pendulum the bound is gamma = m l^2 (the disturbance must cost more than the
    # control can answer); below it 5.35's stabilising solution is indefinite, not a value
    with pytest.raises(ValueError, match=f"gamma = {gamma}"):
        riccati(linear_pendulum(gamma=gamma, m=m))


def test_above_the_bound_a_smaller_gamma_is_a_more_cautious_value():
    Ps = [riccati(linear_pendulum(gamma=g)) for g in (1.05, 1.5, 3.0, 1e6)]
    assert all(np.all(np.linalg.eigvalsh(a - b) > 0) for a, b in zip(Ps, Ps[1:]))
    assert np.all(np.linalg.eigvalsh(riccati(linear_pendulum(gamma=2.1, m=2.0))) > 0)


def test_the_plant_step_is_runge_kutta_4():
    # against the exact solution of x' = A x + b (u, w held): the one-step error is fifth
    # order in dt, so halving dt makes it 32x smaller
    lq = linear_pendulum()
    x0, u, w = np.array([0.3, -0.5]), np.array([0.7]), np.array([-0.2])
    b = lq.B2 @ u + lq.B1 @ w
    vals, V = np.linalg.eig(lq.A)

    def exact(t):
        e = V @ np.diag(np.exp(vals * t)) @ np.linalg.inv(V)
        return np.real(e @ x0 + (e - np.eye(2)) @ np.linalg.solve(lq.A, b))

    errs = [np.max(np.abs(LinearPlant(lq, h).step(x0, u, w) - exact(h))) for h in (0.02, 0.01)]
    assert errs[0] < 1e-7 and 28 < errs[0] / errs[1] < 36


@pytest.mark.parametrize("change,needle", [(dict(A=np.eye(3)), "n x n"), (dict(R=np.eye(2)), "m x m"),
                                           (dict(gamma=0.0), "gamma and tau"), (dict(tau=-1.0), "gamma and tau")])
def test_bad_problems_are_refused_naming_what_is_wrong(change, needle):
    base = linear_pendulum()
    fields = dict(A=base.A, B1=base.B1, B2=base.B2, Q=base.Q, R=base.R, gamma=base.gamma, tau=base.tau) | change
    with pytest.raises(ValueError, match=needle):
        LinearQuadratic(**fields)


def test_quadratic_features_carry_the_upper_triangle():
    rng = np.random.default_rng(2)
    for n in (2, 3):
        M = rng.normal(size=(n, n))
        P = M + M.T
        x = rng.normal(size=n)
        p = P[np.triu_indices(n)]
        assert x @ P @ x == pytest.approx(p @ quadratic_features(x))
        assert np.array_equal(p_matrix(p, n), P)


@pytest.mark.parametrize("tau", [1.0, 0.5])
def test_value_gradient_rrl_converges_to_the_riccati_solution(tau):
    # Fig. 5.4(a): p = (p11, p12, p22) converges to 5.35's solution. The remaining error is the
    # TD error's discretisation, a midpoint rule: second order in dt (x4 smaller for half the
    # step).
    lq = linear_pendulum(tau=tau)
    target = riccati(lq)[np.triu_indices(2)]
    Ku, Kw = saddle_gains(lq, riccati(lq))
    errors = []
    for dt in (0.01, 0.005):
        agent = ValueGradientRRL(lq, dt, P0)
        out = run_trials(agent, lq, np.random.default_rng(0), trials=12, dt=dt)
        errors.append(np.max(np.abs(out["p"][-1] / target - 1.0)))
        assert np.allclose(out["Ku"][-1], Ku.ravel(), rtol=1e-3) and np.allclose(out["Kw"][-1], Kw.ravel(), rtol=1e-3)
    assert errors[0] < 5e-4
    assert 3.7 < errors[0] / errors[1] < 4.3, errors
    assert np.max(np.abs(P0[np.triu_indices(2)] / target - 1.0)) > 0.2      # it did not start there


def test_actor_disturber_critic_gains_come_close_to_5_36_and_5_37():
    # Fig. 5.4(b): "converged to the values close to those of the policies in (5.36) and (5.37)"
    lq = linear_pendulum()
    Ku_star, Kw_star = (k.ravel() for k in saddle_gains(lq, riccati(lq)))
    Ku0, Kw0 = saddle_gains(lq, P0)
    rng = np.random.default_rng(0)
    # nearly white exploration (tau_n = 0.01 s): with sec. 3.2.3's 0.1 s the disturber's gains
    # wandered by a third around 5.37's in one seed (bench/RESULTS.md, E8)
    agent = ActorDisturberCritic(lq, 0.01, P0, Ku0, Kw0, rng, eta_u=0.5, eta_w=0.5, tau_n=0.01)
    out = run_trials(agent, lq, rng, trials=150, record_every=200)
    start_u = np.max(np.abs(Ku0.ravel() / Ku_star - 1.0))
    start_w = np.max(np.abs(Kw0.ravel() / Kw_star - 1.0))
    end_u = np.max(np.abs(out["Ku"][-20:].mean(0) / Ku_star - 1.0))
    end_w = np.max(np.abs(out["Kw"][-20:].mean(0) / Kw_star - 1.0))
    assert start_u > 0.25 and start_w > 0.25
    assert end_u < 0.5 * start_u and end_w < 0.5 * start_w, (end_u, end_w)
