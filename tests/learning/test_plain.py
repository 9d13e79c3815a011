"""The plain actor-critic of sec. 3.3.3 (learning.plain): the agent's rules (reward 3.22:
test_rewards.py), and
short runs on the one-joint simulated robot."""

import dataclasses
import math

import numpy as np
import pytest

from standup.learning.episode import Observation, TorqueCommand
from standup.learning.plain import PlainAgent, PlainParams, plain_state, restore_plain
from standup.learning.task import Outcome
from standup.learning.trainer import train
from tests.robot_constants import robot

D = math.pi / 180


def obs(t, pitch_deg=95.0, hip_deg=0.0, rates=(0.0, 0.0), theta_m_deg=98.0, head=0.02, outcome=None):
    x = np.array([pitch_deg * D, hip_deg * D, 0.0, rates[0], rates[1], 0.0])
    return Observation(t, x, theta_m_deg * D, head, outcome)


def test_agent_commands_torque_in_range_and_learns_from_3_22_and_the_fall():
    agent = PlainAgent(robot(PlainParams()), np.random.default_rng(0))
    cmd = agent.start_trial(obs(0.0))
    assert isinstance(cmd, TorqueCommand) and abs(cmd.hip) < 24.0 and cmd.knee == 0.0
    assert cmd.hip_range == pytest.approx((-150 * D, 0.0))
    # trial 1 <= m1 = 1000: sigma_s = sigma_1 = 0.3; V = 0 so sigma = 0.3 min[1, V1 - V] = 0
    assert agent._last[1].sigma == 0.0
    agent.step(obs(0.01))          # allocates the first unit (weight V = 0) at x(0.01)
    agent.step(obs(0.02))
    # the critic learned from the running reward of eq. 3.22 (negative while lying)
    assert agent.ac.critic.net.n_units >= 1 and agent.ac.critic.value(agent.state(obs(0.01))) < 0.0
    v_before = agent.ac.critic.net.weights.copy()
    assert agent.step(obs(0.03, theta_m_deg=50, outcome=Outcome.FELL)) is None
    assert agent.record.outcome == "fell" and agent.successes == 0
    assert np.all(agent.ac.critic.net.weights[: len(v_before)] <= v_before)   # -1 pulled V down
    agent.start_trial(obs(0.0))
    assert agent.step(obs(0.01, outcome=Outcome.STOOD)) is None and agent.successes == 1
    agent.start_trial(obs(0.0))
    assert agent.step(obs(10.0)) is None and agent.record.outcome == "time limit"
    assert agent.trials == 3


def test_noise_follows_eq_3_21_with_m1_1000_m2_1500():
    n = PlainParams().noise
    assert n.sigma_s(1000, final_subgoal=False) == 0.3
    assert n.sigma_s(1250, final_subgoal=False) == pytest.approx(0.2)
    assert n.sigma_s(1500, final_subgoal=False) == pytest.approx(0.1)


def _run(seed: int, trials: int = 3):
    from standup.sim_bus.learning_env import SimLearningEnv

    params = robot(PlainParams(time_limit=0.6))
    agent = PlainAgent(params, np.random.default_rng(seed))
    env = SimLearningEnv(seed=seed, one_joint=True)
    return agent, train(agent, env, trials)


def test_short_run_end_to_end_is_reproducible_and_state_round_trips():
    agent, recs = _run(4)
    assert [r.trial for r in recs] == [1, 2, 3]
    assert all(r.outcome in ("time limit", "fell", "jumped", "stood") for r in recs)
    assert all(0.0 < r.duration <= 0.6 + 1e-9 for r in recs)
    assert agent.ac.critic.net.n_units > 0
    again, recs2 = _run(4)
    assert [dataclasses.asdict(r) for r in recs] == [dataclasses.asdict(r) for r in recs2]
    np.testing.assert_array_equal(agent.ac.actor.weights, again.ac.actor.weights)
    meta, arrays = plain_state(agent)
    back = restore_plain(agent.params, meta, arrays)
    x = agent.state(obs(0.0, pitch_deg=60, hip_deg=-40, rates=(1.0, -2.0)))
    assert back.ac.actor.output(x) == pytest.approx(agent.ac.actor.output(x), abs=0)
    assert back.ac.critic.value(x) == agent.ac.critic.value(x)
    assert back.trials == 3 and back.rng.random() == agent.rng.random()


def test_hip_range_stop_holds_a_full_push():
    from standup.sim_bus.learning_env import SimLearningEnv

    env = SimLearningEnv(seed=0, one_joint=True)
    hips = {}
    for rng in (None, (-150 * D, 0.0)):
        env.reset()
        for _ in range(50):
            o = env.advance(TorqueCommand(hip=24.0, hip_range=rng))
        hips[rng] = o.x[1]
    assert hips[None] > 20 * D                     # unlimited, the push bends the hip well past 0
    assert hips[(-150 * D, 0.0)] < 6 * D           # the stop: at most about 4.6 deg past 0


def test_standup_train_runs_the_plain_agent_and_resumes(tmp_path):
    import json

    from standup.daemon.training import train as traincmd
    from standup.learning.weights import WeightsError, load_weights, robot_fingerprint

    base, path = traincmd.load_train_config(None)
    cfg = dataclasses.replace(base, agent_kind="plain", trials=2, checkpoint_every=1,
                              plain=robot(PlainParams(time_limit=0.3)))
    out = tmp_path / "run"
    summary = traincmd.train_seeds(cfg, path, out, [0], workers=1)
    assert [s["trials"] for s in summary["seeds"]] == [2]
    cfg3 = dataclasses.replace(cfg, trials=3)
    traincmd.train_seeds(cfg3, path, out, [0], workers=1)
    rows = [json.loads(l) for l in (out / "seed_0" / "trials.jsonl").read_text().splitlines()]
    assert [r["trial"] for r in rows] == [1, 2, 3]
    toml = path.parent / cfg.robot
    from standup.sim_bus.config import load_robot_config
    fp = robot_fingerprint(load_robot_config(toml).model.path, toml)
    agent = traincmd.load_agent(out / "seed_0" / "final.npz", fp, cfg3, check_params=True)
    assert isinstance(agent, PlainAgent) and agent.trials == 3
    # the other kind's loader refuses a plain file with a clear message, and vice versa
    with pytest.raises(WeightsError, match="not a weights file"):
        load_weights(out / "seed_0" / "final.npz", fp)
    with pytest.raises(WeightsError, match="other agent parameters"):
        traincmd.load_agent(out / "seed_0" / "final.npz", fp,
                            dataclasses.replace(cfg3, plain=robot(PlainParams(time_limit=0.4))), check_params=True)
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(WeightsError, match="truncated or corrupt"):
        traincmd.train_seeds(cfg, path, tmp_path / "other", [0], workers=1, init=tmp_path / "bad.npz")
