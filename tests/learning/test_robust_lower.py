"""The robust lower level of sec. 5.5 (learning.robust_lower): the actor-disturber-critic's
update rules (5.15 with q of 5.11-5.12, 5.20, 5.21) on a known step, actor and disturber learning in turns on the
simulated robot, weight files, and a frozen agent whose disturber contributes nothing."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from standup.learning.actor_critic import ActorCriticParams, TDCritic
from standup.learning.episode import ServoCommand
from standup.learning.hierarchy import HierarchicalAgent, HRLParams
from standup.learning.ingnet import INGnet, INGnetParams
from standup.learning.robust_lower import ActorDisturberCritic, RobustLowerParams
from standup.learning.weights import WeightsError, load_weights, params_to_dict, read_weights, save_weights
from tests.robot_constants import U_MAX, robot

D = math.pi / 180
NET = INGnetParams(mu=(2.0,) * 3 + (0.5,) * 3)
AC = ActorCriticParams(u_max=U_MAX, alpha_c=0.05, alpha_a=0.04)
ROBUST = RobustLowerParams(w_max=10.0, gamma=0.1, alpha_w=0.03, sigma_w=0.4)
ROUTE = robot(HRLParams(route_deg=((10.6, -138.6, 5.5), (0.0, 0.0, 0.0)), lower="robust", robust=ROBUST,
                        upper="smdp", hold_learning=True))


def _net(centres, n_outputs, weights):
    c = np.asarray(centres, float)
    return INGnet.from_arrays(NET, c, np.tile(NET.mu, (len(c), 1)), np.asarray(weights, float).reshape(len(c), n_outputs))


def _module(x0):
    """A module whose three networks have units at x0 and nearby, so that the step below
    allocates nothing (the update is then exactly 5.18, 5.20, 5.21)."""
    m = ActorDisturberCritic(AC, ROBUST, NET, NET, 2)
    centres = [x0, x0 + 0.05]
    m.critic.net = _net(centres, 1, [0.3, -0.2])
    m.actor = _net(centres, 2, [[0.1, -0.1], [0.0, 0.2]])
    m.disturber = _net(centres, 2, [[0.05, 0.0], [-0.1, 0.1]])
    return m


def test_the_critic_learns_q_and_the_disturber_moves_against_the_actor():
    x0 = np.array([1.7, -0.1, 0.1, 0.0, 0.0, 0.0])
    x1 = x0 + 0.01
    m = _module(x0)
    rng = np.random.default_rng(4)
    m.reset(x0, rng)
    twin = TDCritic(AC, NET)                      # the same critic, fed q by hand
    twin.net = _net([x0, x0 + 0.05], 1, [0.3, -0.2])
    twin.reset(x0)
    a = m.act(x0, rng, sigma_s=0.5)
    d = m.disturb(x0, rng, explore=True)
    assert np.allclose(d.w, 10.0 * (2 / math.pi) * np.arctan(math.pi / 2 * (d.g + 0.4 * d.noise)))
    b = m.actor.activations(x0)
    actor0, disturber0 = m.actor.weights.copy(), m.disturber.weights.copy()
    r = -0.3
    q = r + 0.1 ** 2 * float(d.w @ d.w)                           # 5.11, 5.12
    delta = m.update(x0, a, r, x1)
    assert delta == twin.update(x0, q, x1)                         # 5.15 on q, exactly
    assert m.actor.n_units == m.disturber.n_units == 2
    np.testing.assert_allclose(m.actor.weights - actor0, AC.alpha_a * delta * np.outer(b, a.sigma * a.noise))   # 5.20
    np.testing.assert_allclose(m.disturber.weights - disturber0,
                               -ROBUST.alpha_w * delta * np.outer(b, 0.4 * d.noise))                           # 5.21
    # on the same exploration the two steps point opposite ways
    step_u = (m.actor.weights - actor0) / (AC.alpha_a * a.sigma * a.noise)
    step_w = (m.disturber.weights - disturber0) / (ROBUST.alpha_w * 0.4 * d.noise)
    np.testing.assert_allclose(step_w, -step_u)
    assert delta != 0.0


def test_an_unexplored_disturber_learns_nothing_and_omega_is_5_12():
    x0 = np.array([1.7, -0.1, 0.1, 0.0, 0.0, 0.0])
    m = _module(x0)
    rng = np.random.default_rng(5)
    m.reset(x0, rng)
    a = m.act(x0, rng, sigma_s=0.5)
    d = m.disturb(x0, rng, explore=False)
    assert np.allclose(d.w, 10.0 * (2 / math.pi) * np.arctan(math.pi / 2 * m.disturber.output(x0)))
    before = m.disturber.weights.copy()
    m.update(x0, a, -0.3, x0 + 0.01)
    np.testing.assert_array_equal(m.disturber.weights, before)
    assert m.omega([3.0, -4.0]) == pytest.approx(0.01 * 25.0)
    with pytest.raises(ValueError, match="turns"):
        RobustLowerParams(turns="sometimes")


def _trial_on_the_robot(agent, env):
    from standup.learning.trainer import run_trial

    return run_trial(agent, env)


def test_actor_and_disturber_learn_in_turns_on_the_simulated_robot():
    from standup.sim_bus.learning_env import SimLearningEnv

    env = SimLearningEnv(seed=1)
    agent = HierarchicalAgent(ROUTE, np.random.default_rng(1))
    agent.disturb = True
    _trial_on_the_robot(agent, env)                             # trial 1: the actor's
    first = agent.modules[0].ac
    n = first.disturber.n_units
    assert n > 0 and not first.disturber.weights.any()           # g stayed 0: unexplored, unlearned
    assert first.actor.weights.any()
    actor_before, dist_before = first.actor.weights.copy(), first.disturber.weights.copy()
    _trial_on_the_robot(agent, env)                             # trial 2: the disturber's
    np.testing.assert_array_equal(first.actor.weights[:len(actor_before)], actor_before)
    assert not np.array_equal(first.disturber.weights[:n], dist_before)


def _robust_agent_with_learned_disturbers():
    from standup.sim_bus.learning_env import SimLearningEnv

    env = SimLearningEnv(seed=2)
    agent = HierarchicalAgent(ROUTE, np.random.default_rng(2))
    agent.disturb = True
    for _ in range(2):
        _trial_on_the_robot(agent, env)
    return agent, env


def test_robust_weights_round_trip_and_are_refused_as_another_learner(tmp_path):
    agent, _ = _robust_agent_with_learned_disturbers()
    path = save_weights(tmp_path / "w.npz", agent, "robot-A")
    loaded, _ = load_weights(path, "robot-A", ROUTE)
    assert loaded.params == ROUTE
    rng = np.random.default_rng(9)
    for cell, m in agent.modules.items():
        lm = loaded.modules[cell].ac
        assert isinstance(lm, ActorDisturberCritic)
        for x in rng.normal(size=(10, 6)):
            np.testing.assert_array_equal(lm.disturber.output(x), m.ac.disturber.output(x))
            np.testing.assert_array_equal(lm.actor.output(x), m.ac.actor.output(x))
    plain = dataclasses.replace(ROUTE, lower="plain")
    with pytest.raises(WeightsError, match="other agent parameters"):
        load_weights(path, "robot-A", plain)
    meta, arrays = read_weights(path)
    del arrays["m0_disturber_weights"]
    from standup.learning.weights import save_state

    save_state(tmp_path / "torn.npz", ROUTE, meta["agent"], arrays, "robot-A")
    with pytest.raises(WeightsError, match="inconsistent contents"):
        load_weights(tmp_path / "torn.npz", "robot-A")
    # the plain lower level's header is as it was before the robust one existed
    assert "lower" not in params_to_dict(plain) and params_to_dict(ROUTE)["lower"] == "robust"


def test_frozen_or_in_the_daemon_the_disturber_contributes_nothing():
    agent, env = _robust_agent_with_learned_disturbers()
    assert any(m.ac.disturber.weights.any() for m in agent.modules.values())
    start = env.robot.snapshot()

    def commands(a):
        obs0 = env.reset(start=start)
        out, cmd = [], a.start_trial(obs0)
        while cmd is not None:
            out.append(cmd)
            cmd = a.step(env.advance(cmd))
        return out

    for disturb, frozen in ((True, True), (False, True), (False, False)):
        a = load_or_copy(agent)
        a.disturb, a.frozen = disturb, frozen
        cmds = commands(a)
        assert cmds and all(type(c) is ServoCommand for c in cmds)
    # frozen, the same trial as with every disturber zeroed: the actor's alone
    a, b = load_or_copy(agent), load_or_copy(agent)
    for m in b.modules.values():
        m.ac.disturber.weights[:] = 0.0
    for x in (a, b):
        x.disturb, x.frozen = True, True
    assert commands(a) == commands(b)


def load_or_copy(agent):
    from standup.learning.hierarchy import agent_state, restore_agent

    meta, arrays = agent_state(agent)
    return restore_agent(agent.params, meta, {k: v.copy() for k, v in arrays.items()})
