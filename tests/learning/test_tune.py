"""learning.tune: the linear term widened without changing the controller, CEM over common drawn
robots, exactly repeatable."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from standup.config import default_path
from standup.daemon.training import train as traincmd
from standup.learning.hierarchy import HierarchicalAgent
from standup.learning.tune import TuneParams, score_trials, tune, widen
from standup.learning.weights import load_weights, read_weights
from standup.sim_bus.learning_env import SimLearningEnv

WEIGHTS = default_path("demo-weights.npz")


def bundled():
    header, _ = read_weights(WEIGHTS)
    return load_weights(WEIGHTS, header["robot_fingerprint"])[0]


def drawn_env(seed: int = 0) -> SimLearningEnv:
    cfg, _ = traincmd.load_train_config(default_path("train-route.toml"))
    return SimLearningEnv(seed=seed, randomization=cfg.randomize)


def test_widening_keeps_every_module_s_output():
    # the route learner as train-route.toml makes it (the pitch features), its modules' linear
    # terms set to arbitrary gains
    cfg, _ = traincmd.load_train_config(default_path("train-route.toml"))
    agent = HierarchicalAgent(cfg.agent, np.random.default_rng(0))
    assert agent.params.actor_critic.linear_inputs == "pitch"
    rng = np.random.default_rng(3)
    for cell in (0, agent.final_cell):
        agent.module(cell).ac.linear[:] = rng.normal(0.0, 0.3, (2, 3))
    xs = rng.normal(0.0, 1.0, (50, 6))
    before = {c: np.array([m.ac.output(x) for x in xs]) for c, m in agent.modules.items()}
    widen(agent)
    assert agent.params.actor_critic.linear_inputs == "all"
    for c, m in agent.modules.items():
        assert m.ac.linear.shape == (2, 7)
        np.testing.assert_allclose([m.ac.output(x) for x in xs], before[c], rtol=0, atol=1e-15)
    # what the pitch features had is where the wider term reads it; the new columns are 0
    final = agent.modules[agent.final_cell].ac.linear
    assert not final[:, [1, 2, 4, 5]].any() and final[:, [0, 3, 6]].any()


def test_tuning_is_exactly_repeatable_and_keeps_the_agent_s_schedule():
    p = TuneParams(generations=2, population=3, elite=2, robots=1, sigma=0.1, seed=5)
    runs = []
    for _ in range(2):
        agent = bundled()
        widen(agent)
        noise, trials = agent.params.noise, agent.trials
        start = agent.modules[agent.final_cell].ac.linear.copy()
        seen = []
        state = tune(agent, drawn_env(), agent.final_cell, p, on_generation=lambda s, seen=seen: seen.append(s.generation))
        assert seen == [1, 2] and state.generation == 2 and len(state.history) == 2
        assert agent.params.noise == noise and agent.trials == trials and not agent.frozen
        linear = agent.modules[agent.final_cell].ac.linear
        np.testing.assert_array_equal(linear, state.mean)
        assert not np.array_equal(linear, start)              # the CEM moved the mean
        assert np.all(state.spread >= p.sigma_min)
        runs.append((state.mean.copy(), state.history))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    assert runs[0][1] == runs[1][1]


def test_the_same_seeds_draw_the_same_robots_for_every_candidate():
    agent = bundled()
    env = drawn_env()
    a = score_trials(agent, env, [11, 12])
    score_trials(agent, env, [99])                              # another robot in between
    assert score_trials(agent, env, [11, 12]) == a


@pytest.mark.parametrize("bad", [dict(elite=0), dict(elite=30), dict(generations=0), dict(robots=0),
                                 dict(keep=1.0), dict(sigma=-0.1)])
def test_bad_tuning_parameters_are_refused(bad):
    with pytest.raises(ValueError, match="TuneParams"):
        dataclasses.replace(TuneParams(), **bad)
