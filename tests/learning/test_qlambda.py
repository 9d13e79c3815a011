"""Upper level (sec. 3.2.2, 3.3.1): grid and moves, Q(lambda) eqs. 3.1-3.6, Boltzmann 3.7 with
beta = 0.2 M(T) (the rewards 3.8-3.10: test_rewards.py)."""

import math

import numpy as np
import pytest

from standup.learning.qlambda import Grid, QLambda, QLambdaParams, TrialDepthCounter


def test_thesis_grid_has_32_postures_and_one_step_moves():
    g = Grid.thesis_standup()
    assert g.shape == (4, 4, 2)
    assert g.n_cells == 32 and g.n_actions == 26
    lying = g.cell(np.radians([90.0, 0.0, 0.0]))
    np.testing.assert_allclose(np.degrees(g.point(lying)), [90.0, 0.0, 0.0], atol=1e-12)
    # Nearest grid point, and clipping of postures beyond the ranges (settled lying pose).
    assert g.cell(np.radians([98.0, 10.0, -3.0])) == lying
    assert g.cell(np.radians([44.0, -76.0, 13.0])) == g.cell(np.radians([30.0, -100.0, 25.0]))
    # A corner has 2 x 2 x 2 - 1 = 7 moves, an inner (theta_m, theta1) point 3 x 3 x 2 - 1 = 17.
    assert g.valid[lying].sum() == 7
    inner = g.cell(np.radians([30.0, -50.0, 0.0]))
    assert g.valid[inner].sum() == 17
    for a in np.flatnonzero(g.valid[inner]):
        step = np.degrees(g.point(g.next_cell(inner, a)) - g.point(inner))
        moved = np.round(step / [30.0, 50.0, 25.0])
        assert np.all(np.abs(moved) <= 1) and np.any(moved != 0)
        np.testing.assert_allclose(step, moved * [30.0, 50.0, 25.0], atol=1e-9)
    with pytest.raises(ValueError, match="leaves the grid"):
        g.next_cell(lying, int(np.flatnonzero(~g.valid[lying])[0]))


def test_grid_refuses_steps_that_do_not_divide_the_range():
    with pytest.raises(ValueError, match="whole numbers"):
        Grid.from_degrees((0.0,), (90.0,), (40.0,))
    # sec. 3.3.2: Delta theta1 = 25 deg over 150 deg gives 7 points.
    assert Grid.from_degrees((0.0, -150.0), (90.0, 0.0), (30.0, 25.0)).shape == (4, 7)


def test_one_update_follows_eqs_3_1_to_3_6_in_order():
    p = QLambdaParams(gamma=0.5, lam=0.9, alpha=0.1)
    valid = np.array([[True, True], [True, True], [True, False]])
    q = QLambda(p, valid)
    q.q[:] = [[0.2, 0.6], [0.4, -0.1], [0.3, 9.0]]  # Q(2, 1) is not in A(2): never a max
    q.e[:] = [[1.0, 0.0], [0.0, 0.5], [0.0, 0.0]]
    before = q.q.copy()
    delta_prime = q.update(state=1, action=1, reward=0.25, next_state=2)
    target = 0.25 + 0.5 * 0.3  # R + gamma max_{A(2)} Q = 0.4
    delta = target - 0.4  # - V(X(T)) = max(0.4, -0.1)           (3.1)
    e = np.array([[1.0, 0.0], [0.0, 0.5], [0.0, 0.0]]) * 0.45  # (3.2)
    expected = before + 0.1 * delta * e  # (3.3)
    expected[1, 1] += 0.1 * (target - (-0.1))  # (3.4)-(3.5), with Q_T
    assert delta_prime == pytest.approx(target + 0.1)
    np.testing.assert_allclose(q.q, expected, rtol=1e-12)
    e[1, 1] += 1.0  # (3.6)
    np.testing.assert_allclose(q.e, e, rtol=1e-12)
    # A terminal next state has V = 0.
    q.update(state=0, action=0, reward=1.0, next_state=None)
    assert q.e[0, 0] == pytest.approx(0.45 * 0.45 + 1.0)
    q.start_trial()
    assert not q.e.any()


def _chain_q_star(gamma: float) -> np.ndarray:
    """Chain 0-1-2-3-4 (a 1-D grid, moves -1/+1, start 0), reward 1 on entering 4 (terminal),
    0 otherwise: Q*(s, +1) = gamma^(3 - s), Q*(s, -1) = gamma V*(s - 1) = gamma^(5 - s)."""
    q = np.zeros((4, 2))
    for s in range(4):
        q[s, 1] = gamma ** (3 - s)
        q[s, 0] = gamma ** (5 - s) if s > 0 else 0.0
    return q


def _run_chain(params: QLambdaParams, n_trials: int, seed: int) -> tuple[QLambda, list[int]]:
    g = Grid((0.0,), (4.0,), (1.0,))
    assert g.moves.tolist() == [[-1], [1]]
    learner = QLambda(params, g.valid)
    depth = TrialDepthCounter(params.beta_per_trial)
    rng = np.random.default_rng(seed)
    lengths = []
    for _ in range(n_trials):
        learner.start_trial()
        state, t = 0, 0
        while True:
            t += 1
            action = learner.select(state, depth.beta(t), rng)
            nxt = g.next_cell(state, action)
            if nxt == 4:
                learner.update(state, action, 1.0, None)
                break
            learner.update(state, action, 0.0, nxt)
            state = nxt
        depth.record_trial(t)
        lengths.append(t)
    return learner, lengths


def test_q_lambda_with_thesis_parameters_reaches_v_star_on_a_chain():
    """gamma = 0.5, lambda = 0.9, alpha = 0.1, beta = 0.2 M(T). Peng's Q(lambda) bootstraps
    through max Q, so with exploration the non-greedy values sit between Q* and the behaviour's
    values; as beta grows the behaviour turns greedy and V = max Q converges to V*."""
    learner, lengths = _run_chain(QLambdaParams(), n_trials=300, seed=0)
    q_star = _chain_q_star(0.5)
    v = np.array([learner.value(s) for s in range(4)])
    np.testing.assert_allclose(v, q_star.max(axis=1), atol=1e-3)  # 0.125, 0.25, 0.5, 1
    np.testing.assert_allclose(learner.q[:4, 1], q_star[:, 1], atol=1e-3)
    assert np.all(learner.q[1:4, 0] <= q_star[1:, 0] + 1e-9)
    assert lengths[-50:] == [4] * 50  # the optimal path, every time


def test_with_lambda_zero_it_is_q_learning_and_reaches_q_star_for_every_pair():
    """lambda = 0 empties the traces before (3.3), leaving one-step Q-learning (3.4-3.5), which
    is off-policy: uniform exploration (beta = 0) still gives Q* for every pair."""
    learner, _ = _run_chain(QLambdaParams(lam=0.0, beta_per_trial=0.0), n_trials=400, seed=1)
    q_star = _chain_q_star(0.5)
    np.testing.assert_allclose(learner.q[1:4], q_star[1:], atol=5e-3)
    assert learner.q[0, 1] == pytest.approx(q_star[0, 1], abs=5e-3)


def test_same_seed_same_q():
    a, la = _run_chain(QLambdaParams(), n_trials=30, seed=5)
    b, lb = _run_chain(QLambdaParams(), n_trials=30, seed=5)
    assert la == lb and np.array_equal(a.q, b.q)


def test_boltzmann_probabilities_eq_3_7_over_the_valid_actions():
    q = QLambda(QLambdaParams(), [[True, True, False]])
    q.q[0] = [1.0, 0.0, 50.0]
    p = q.probabilities(0, beta=2.0)
    assert p[2] == 0.0
    assert p[0] / p[1] == pytest.approx(math.exp(2.0))
    assert p.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(q.probabilities(0, beta=0.0), [0.5, 0.5, 0.0])
    huge = q.probabilities(0, beta=1e6)  # no overflow
    np.testing.assert_allclose(huge, [1.0, 0.0, 0.0])
    rng = np.random.default_rng(0)
    draws = np.array([q.select(0, 1.0, rng) for _ in range(4000)])
    assert not np.any(draws == 2)
    assert np.mean(draws == 0) == pytest.approx(math.e / (1 + math.e), abs=0.025)


def test_beta_is_0_2_times_the_number_of_trials_at_least_t_steps_long():
    c = TrialDepthCounter()
    assert c.beta(1) == 0.0  # nothing recorded: uniform choice
    for n in (1, 3, 3, 5, 20):
        c.record_trial(n)
    assert [c.m(t) for t in (1, 2, 3, 4, 5, 6, 20, 21)] == [5, 4, 4, 2, 2, 1, 1, 0]
    assert c.beta(3) == pytest.approx(0.2 * 4)
    with pytest.raises(ValueError, match="T >= 1"):
        c.m(0)
