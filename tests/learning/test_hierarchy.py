"""The hierarchical agent on hand-made observations, and weight files."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from standup.learning.episode import Observation
from standup.learning.hierarchy import HierarchicalAgent, HRLParams
from standup.learning.task import Outcome
from standup.learning.weights import WeightsError, load_weights, read_weights, save_weights
from tests.robot_constants import U_MAX, L, robot

D = math.pi / 180


def obs(t, theta_m_deg, hip_deg, knee_deg, rates=(0.0, 0.0, 0.0), head=0.0, pitch_deg=100.0, outcome=None):
    x = np.array([pitch_deg * D, hip_deg * D, knee_deg * D, *rates])
    return Observation(t, x, theta_m_deg * D, head, outcome)


def lying():
    return obs(0.0, 98.0, 6.0, 9.0)


def test_first_subgoal_is_a_neighbour_and_achieving_it_pays_r_sub():
    agent = HierarchicalAgent(robot(HRLParams()), np.random.default_rng(3))
    cmd = agent.start_trial(lying())
    start = agent.grid.cell(np.array([90, 0, 0]) * D)
    assert agent.cell == start and agent.grid.valid[start, agent.action]
    goal = agent.grid.point(agent.goal_cell)
    assert (cmd.hip_goal, cmd.knee_goal) == pytest.approx((goal[1], goal[2]))
    # one step away from the goal: eq. 3.19 reward, no upper-level update yet
    cmd = agent.step(obs(0.01, 98.0, 6.0, 9.0))
    assert cmd is not None and np.all(agent.q.q == 0.0)
    # at the sub-goal posture (within 10 deg), head 0.14 m up: R_sub = 0.25 (0.14 / 0.7 + 1)
    g = np.degrees(goal)
    cmd = agent.step(obs(0.02, g[0] + 3, g[1] - 3, g[2] + 2, head=0.14))
    r_sub = 0.25 * (0.14 / 0.70 + 1.0)
    assert agent.q.q[start, agent.path and agent.q.q[start].argmax()] == pytest.approx(0.1 * r_sub)
    assert agent.T == 2 and len(agent.achieved) == 1


def test_fall_gives_the_module_minus_1_5_and_the_upper_level_nothing():
    agent = HierarchicalAgent(robot(HRLParams()), np.random.default_rng(0))
    agent.start_trial(lying())
    agent.step(obs(0.01, 97.0, 0.0, 5.0))
    module = agent.current
    w_before = module.ac.critic.net.weights.copy()
    out = agent.step(obs(0.02, 60.0, -20.0, 5.0, outcome=Outcome.FELL))
    assert out is None and agent.record.outcome == "fell"
    assert np.all(agent.q.q == 0.0)                       # R = 0 on failure (3.9, 3.10)
    dw = module.ac.critic.net.weights - w_before
    assert np.all(dw <= 0.0) and dw.min() < 0.0           # the -1.5 terminal value (3.20) pulled V down


def test_time_limit_is_two_seconds_per_upper_level_step():
    agent = HierarchicalAgent(robot(HRLParams()), np.random.default_rng(1))
    agent.start_trial(lying())
    assert agent.step(obs(1.99, 98.0, 6.0, 9.0)) is not None
    assert agent.step(obs(2.0, 98.0, 6.0, 9.0)) is None          # 2 (T + 1) with T = 0 steps done
    assert agent.record.outcome == "time limit" and agent.record.subgoals == 1


def _trained(trials=6, seed=0):
    from standup.learning.trainer import train
    from standup.sim_bus.learning_env import SimLearningEnv

    agent = HierarchicalAgent(robot(HRLParams()), np.random.default_rng(seed))
    env = SimLearningEnv(seed=seed)
    records = train(agent, env, trials)
    return agent, env, records


def test_a_trial_never_reuses_a_subgoal():
    agent, _, records = _trained(10)
    for r in records:
        assert len(set(r.path)) == len(r.path), r.path


def test_weights_reload_to_identical_controller(tmp_path):
    agent, env, _ = _trained(5)
    path = save_weights(tmp_path / "w.npz", agent, "robot-A", {"seed": 0})
    loaded, meta = load_weights(path, "robot-A", agent.params)
    assert meta["extra"] == {"seed": 0} and loaded.trials == agent.trials
    np.testing.assert_array_equal(loaded.q.q, agent.q.q)
    rng = np.random.default_rng(9)
    for cell, m in agent.modules.items():
        lm = loaded.modules[cell]
        for x in rng.normal(size=(20, 6)):
            assert lm.ac.critic.value(x) == m.ac.critic.value(x)
            np.testing.assert_array_equal(lm.ac.actor.output(x), m.ac.actor.output(x))
    # and the same next trial, decision for decision (random state restored too)
    o = env.reset()
    c1, c2 = agent.start_trial(o), loaded.start_trial(o)
    assert (agent.goal_cell, c1) == (loaded.goal_cell, c2)


def _write_raw(path, meta, arrays):
    np.savez(path, __meta__=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays)


def test_bad_weight_files_are_refused_saying_why(tmp_path):
    agent, _, _ = _trained(2)
    good = save_weights(tmp_path / "good.npz", agent, "robot-A")
    original = good.read_bytes()
    with pytest.raises(WeightsError, match="another robot model"):
        load_weights(good, "robot-B")
    with pytest.raises(WeightsError, match="other agent parameters"):
        load_weights(good, "robot-A", robot(HRLParams(reach_deg=5.0)))
    meta, arrays = read_weights(good)
    bad = dict(arrays)
    bad["q"] = bad["q"] + 1.0
    _write_raw(tmp_path / "tampered.npz", meta, bad)
    with pytest.raises(WeightsError, match="bad checksum"):
        load_weights(tmp_path / "tampered.npz", "robot-A")
    _write_raw(tmp_path / "v99.npz", meta | {"version": 99}, arrays)
    with pytest.raises(WeightsError, match="version 99 is not supported"):
        load_weights(tmp_path / "v99.npz", "robot-A")
    (tmp_path / "short.npz").write_bytes(original[: len(original) // 2])
    with pytest.raises(WeightsError, match="truncated or corrupt"):
        load_weights(tmp_path / "short.npz", "robot-A")
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(WeightsError, match="not a weights file"):
        load_weights(tmp_path / "other.npz", "robot-A")
    assert good.read_bytes() == original                  # refusing never touches a file
    assert zipfile.is_zipfile(good)


def test_save_replaces_atomically(tmp_path):
    agent, _, _ = _trained(2)
    path = save_weights(tmp_path / "w.npz", agent, "robot-A")
    save_weights(path, agent, "robot-A", {"again": True})
    assert [p.name for p in tmp_path.iterdir()] == ["w.npz"]      # no temp file left behind
    assert read_weights(path)[0]["extra"] == {"again": True}


@pytest.mark.timeout(1200)     # liveness: several train processes; a busy host runs them slowly
def test_standup_train_end_to_end_and_resume(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "standup.daemon.cli", "train", "--out", str(out), "--seeds", "2",
           "--workers", "2", "--trials", "3", "--json"]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    summary = json.loads(p.stdout.strip().splitlines()[-1])
    assert summary["runs"] == 2 and [s["trials"] for s in summary["seeds"]] == [3, 3]
    for s in (0, 1):
        rows = [json.loads(l) for l in (out / f"seed_{s}" / "trials.jsonl").read_text().splitlines()]
        assert [r["trial"] for r in rows] == [1, 2, 3]
        assert {"outcome", "subgoals", "performance", "duration", "path"} <= set(rows[0])
        assert (out / f"seed_{s}" / "final.npz").exists()
    assert (out / "learning_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # started again with more trials, each seed resumes from its checkpoint
    cmd[cmd.index("3")] = "5"
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    rows = [json.loads(l) for l in (out / "seed_0" / "trials.jsonl").read_text().splitlines()]
    assert [r["trial"] for r in rows] == [1, 2, 3, 4, 5]
    # a bad --init file is refused before any work starts
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    p = subprocess.run([*cmd[:4], "--out", str(tmp_path / "other"), "--init", str(tmp_path / "bad.npz")],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "truncated or corrupt" in p.stderr
    assert not (tmp_path / "other").exists()


def test_with_learning_params_changes_rates_and_noise_schedule_keeping_what_was_learned(tmp_path):
    import dataclasses

    from standup.learning.hierarchy import agent_state, with_learning_params

    agent, _, _ = _trained(3)
    before = agent_state(agent)[1]
    ac = dataclasses.replace(agent.params.actor_critic, alpha_c=0.05, alpha_a=0.05)
    noise = dataclasses.replace(agent.params.noise, sigma1=0.3, sigma2=0.05, m1=0, m2=150)
    assert with_learning_params(agent, actor_critic=ac, noise=noise) is agent
    assert agent.params.actor_critic == ac and agent.params.noise == noise
    assert agent.params.qlambda == HRLParams().qlambda                 # the rest as it was
    for m in agent.modules.values():                                   # every existing module
        assert m.ac.params is ac and m.ac.critic.params is ac
    new = next(c for c in range(agent.grid._next.shape[0]) if c not in agent.modules)
    assert agent.module(new).ac.params is ac                           # and new ones
    after = agent_state(agent)[1]
    assert all(np.array_equal(before[k], after[k], equal_nan=True) for k in before)
    # eq. 3.21 with sec. 3.4's schedule: sigma1 at trial 0, halfway at 75, sigma2 from 150
    assert [noise.sigma_s(m, False) for m in (0, 75, 150)] == pytest.approx([0.3, 0.175, 0.05])
    # weight files carry the parameters in force
    save_weights(tmp_path / "w.npz", agent, "r")
    meta, _ = read_weights(tmp_path / "w.npz")
    assert meta["params"]["actor_critic"]["alpha_c"] == 0.05 and meta["params"]["noise"]["m2"] == 150
    agent.start_trial(lying())
    with pytest.raises(RuntimeError, match="between trials"):
        with_learning_params(agent, noise=noise)


def test_a_frozen_agent_learns_nothing():
    import dataclasses

    from standup.learning.hierarchy import agent_state, with_learning_params
    from standup.learning.trainer import train

    agent, env, _ = _trained(4, seed=2)
    _, before = agent_state(agent)
    agent.frozen = True
    records = train(agent, env, 3)                       # 3 more trials, frozen, with noise
    _, after = agent_state(agent)
    assert agent.trials == 7 and len(records) == 3
    assert before.keys() == after.keys()                 # no module made, no unit allocated
    for k in before:
        np.testing.assert_array_equal(before[k], after[k], err_msg=k)
    # with its schedule's noise at 0, the command is the servo plus the actor's f(x), no more
    with_learning_params(agent, noise=dataclasses.replace(agent.params.noise, sigma0=0.0, sigma1=0.0, sigma2=0.0))
    o = env.reset()
    cmd = agent.start_trial(o)
    f = agent.current.ac.actor.output(agent.lower_state(o))
    assert (cmd.hip_feedback, cmd.knee_feedback) == pytest.approx(tuple(f))
    agent.abort_trial()
    agent.frozen = False                                 # and learning again when thawed
    train(agent, env, 1)
    _, thawed = agent_state(agent)
    assert thawed["depth"].sum() == after["depth"].sum() + 1              # M(T) counts the trial
    assert any(not np.array_equal(after[k], thawed[k]) for k in after if k.endswith("_weights"))


@pytest.mark.parametrize("reach, achieved", [("ball", False), ("cell", True)])
def test_reach_ball_is_ten_degrees_and_cell_is_the_goals_grid_cell(reach, achieved):
    agent = HierarchicalAgent(robot(HRLParams(reach=reach)), np.random.default_rng(3))
    agent.start_trial(lying())
    g = np.degrees(agent.grid.point(agent.goal_cell))
    # 12 deg in theta_m and 12 deg in theta1 off the goal: 17 deg away, inside its cell
    # (half steps: 15 deg in theta_m, 25 deg in theta1, 12.5 deg in theta2)
    near = (g[0] - 12 if g[0] > 45 else g[0] + 12, g[1] + 12 if g[1] < -75 else g[1] - 12, g[2])
    assert agent.grid.cell(np.radians(near)) == agent.goal_cell
    agent.step(obs(0.01, *near))
    assert (len(agent.achieved) == 1) is achieved
    with pytest.raises(ValueError, match="reach"):
        HRLParams(reach="sphere")


def test_the_robots_l_and_u_max_come_from_whoever_builds_the_agent():
    from standup.config.loader import ConfigError
    from standup.daemon.training import train as traincmd

    with pytest.raises(ValueError, match="total_length and actor_critic.u_max"):
        HierarchicalAgent(HRLParams(), np.random.default_rng(0))        # not given: refused
    p = robot(HRLParams())
    assert (p.total_length, p.actor_critic.u_max) == (L, U_MAX) == (0.7, 24.0)
    with pytest.raises(ValueError, match="total_length: 0.8 is not the robot's"):
        robot(HRLParams(total_length=0.8))
    # the training config's loader gives both learners the robot model's
    cfg, _ = traincmd.load_train_config(None)
    for q in (cfg.agent, cfg.plain):
        assert (q.total_length, q.actor_critic.u_max) == (L, U_MAX)
    assert traincmd.load_train_config(None, {"agent.total_length": 0.70})[0] == cfg     # the robot's: allowed
    with pytest.raises(ConfigError, match=r"agent.actor_critic.u_max: 20.0 is not the robot's .*leave it out"):
        traincmd.load_train_config(None, {"agent.actor_critic.u_max": 20.0})


def test_standup_train_stops_at_once_on_sigterm_and_sigint(tmp_path):
    import signal
    import time

    for sig in (signal.SIGTERM, signal.SIGINT):
        out = tmp_path / sig.name
        p = subprocess.Popen([sys.executable, "-m", "standup.daemon.cli", "train", "--out", str(out), "--seeds", "4",
                              "--workers", "1", "--trials", "500"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        t_end = time.monotonic() + 120
        while not (out / "seed_0" / "trials.jsonl").exists() or not (out / "seed_0" / "trials.jsonl").read_text():
            assert time.monotonic() < t_end and p.poll() is None, p.communicate()
            time.sleep(0.1)
        p.send_signal(sig)
        _, err = p.communicate(timeout=120)       # a hang fails here; how fast is not the question
        assert p.returncode == 130, err
        assert "Traceback" not in err
        left = subprocess.run(["pgrep", "-f", str(out)], capture_output=True, text=True).stdout.split()
        assert left == []                                     # no seed process goes on training
        assert not (out / "seed_1").exists()                  # and no queued seed started
