"""Learning sessions on the simulated robot through the bus (daemon/sessions/session.py): the daemon's
own reset between trials, the lay-down from standing, the session's files, and checkpoints
that survive a write killed midway. Real parts: the loopback bus, the simulated robot's
nodes, weight files on disk."""

from __future__ import annotations

import json
import math
import os
import random
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from standup.config import default_path
from standup.daemon.controllers.learned import LearnerStore
from standup.daemon.runtime.config import LearningConfig
from standup.daemon.runtime.states import State
from standup.daemon.sessions.session import LearningSession, ResetController, prepare_session
from standup.daemon.sessions.trials import SessionRunner
from standup.drivers.kinematics import Kinematics
from standup.learning.hierarchy import HierarchicalAgent, HRLParams, agent_state, for_robot
from standup.learning.weights import WeightsError, read_weights, save_weights
from tests.daemon.conftest import request, run_ticks
from tests.learners import equal_generations
from tests.robot_constants import robot

D = math.pi / 180.0


def ready(spine):
    run_ticks(spine, 200, until=lambda s: s.state is State.IDLE)
    assert spine.sm.state is State.IDLE


def weights_file(tmp_path, params: HRLParams = robot(HRLParams(seconds_per_step=0.5))):
    """Fresh weights of this robot model (trials kept short: 0.5 s per sub-goal chosen)."""
    store = LearnerStore(default_path("robot.toml"))
    agent = HierarchicalAgent(params, np.random.default_rng(0))
    agent.trials = 37                         # as if trained: a new session counts from 0
    path = save_weights(tmp_path / "sim.npz", agent, store.fingerprint, {"seed": 0})
    return store, path


def test_the_daemon_refuses_weights_learned_with_another_l_or_u_max(tmp_path):
    store, good = weights_file(tmp_path)
    assert store.open(good)[0].agent.params.total_length == store.robot.total_length
    for l, u in ((0.8, store.robot.torque_limit), (store.robot.total_length, 20.0)):
        agent = HierarchicalAgent(for_robot(HRLParams(), l, u), np.random.default_rng(0))
        bad = save_weights(tmp_path / "other.npz", agent, store.fingerprint)
        with pytest.raises(WeightsError, match=f"learned with L = {l} m and u_max = {u} N m, this robot's are 0.7 m"):
            store.open(bad)


class TouchdownMeter:
    """Speed (m/s) of each contact point of the simulated robot in the tick it touches down,
    from the simulator's truth (the daemon cannot see it)."""

    def __init__(self, sim) -> None:
        self.ph = sim.robot.physics
        self.prev = self.ph.points()
        self.was = {n: c.active for n, c in self.ph.contacts.items()}
        self.touchdowns: list[tuple[str, float]] = []

    def __call__(self, _snap) -> None:
        pts = self.ph.points()
        for n, c in self.ph.contacts.items():
            if c.active and not self.was[n]:
                self.touchdowns.append((n, math.hypot(pts.x[n] - self.prev.x[n], pts.z[n] - self.prev.z[n]) / 1e-3))
            self.was[n] = c.active
        self.prev = pts

    def peak(self, name: str) -> float:
        return max((v for n, v in self.touchdowns if n == name), default=0.0)



def started_session(hil, tmp_path, recording=None, trials=None, **learning):
    """A learning session of fresh weights on the hil robot, armed and started (RESETTING
    first), of `trials` trials (None: the config's): (spine, sim, store, source, runner, cfg,
    session)."""
    spine, sim = hil()
    ready(spine)
    store, source = weights_file(tmp_path)
    store.load(source, spine.controller)
    runner = SessionRunner(spine)
    spine.on_tick.append(runner.on_tick)
    cfg = LearningConfig(sessions_dir=str(tmp_path / "sessions"), rest_time=0.3, **learning)
    session = LearningSession(prepare_session(store, cfg), store, cfg, trials=trials, recording=recording)
    request(spine, spine.arm)
    request(spine, lambda: (session.begin(spine.controller, spine.k, spine.last.readings.t), runner.start(session)))
    return spine, sim, store, source, runner, cfg, session

def test_lay_down_from_upright_ends_lying_at_rest_without_a_hard_impact(hil):
    spine, sim = hil()
    sim.robot.set_state([0.0, 5e-4, 0.0, 0.0, 0.0])       # standing straight, feet on the floor
    ready(spine)
    request(spine, spine.arm)
    run_ticks(spine, 300)                                  # the default damping: it stays up
    assert abs(sim.robot.truth().theta_m) < 10 * D
    reset = ResetController(LearningConfig(), Kinematics())
    request(spine, lambda: spine.switch(reset))
    assert reset.phase == "lay_down"
    meter = TouchdownMeter(sim)
    spine.on_tick.append(meter)
    n, _ = run_ticks(spine, 40_000, until=lambda s: reset.done or reset.failed)
    assert reset.done, reset.describe()
    truth = sim.robot.truth()
    assert truth.theta_m > 70 * D and 80 * D < truth.pitch < 115 * D          # lying on its front
    assert max(abs(truth.pitch_rate), abs(truth.hip_rate), abs(truth.knee_rate)) < 0.05
    head = meter.peak("head")
    worst = max(v for _, v in meter.touchdowns)
    print(f"lay-down: {n / 1000:.1f} s, head touchdown {head:.2f} m/s, worst touchdown "
          f"{worst:.2f} m/s ({sorted(set(meter.touchdowns), key=lambda x: -x[1])[:3]})")
    # A rigid 0.7 m body toppling from upright hits at about sqrt(3 g L) = 4.5 m/s.
    assert 0.0 < head < 0.5 and worst < 0.5
    assert spine.sm.state is State.ARMED and spine.safety.soft_limit_hits == 0


def test_learning_session_runs_trials_with_the_daemons_resets_records_and_checkpoints(hil, tmp_path):
    spine, sim, store, source, runner, cfg, session = started_session(
        hil, tmp_path, trials=2, keep_checkpoints=1, recording=tmp_path / "run.rrd")
    assert spine.sm.state is State.RESETTING and store.session is not None
    # sec. 3.4's parameters on the loaded agent, counting from 0
    a = store.controller.agent
    assert (a.params.actor_critic.alpha_c, a.params.actor_critic.alpha_a) == (0.05, 0.05)
    assert (a.params.noise.sigma1, a.params.noise.sigma2, a.params.noise.m1, a.params.noise.m2) == (0.3, 0.05, 0, 150)
    assert a.trials == 0
    # while the session holds the learner, cmd/load and cmd/save are refused even between trials
    with pytest.raises(ValueError, match="driving the robot"):
        store.save(tmp_path / "x.npz", spine.controller)
    starts, states = [], []

    def watch(snap):
        if not states or states[-1] is not snap.state:
            states.append(snap.state)
            if snap.state is State.RUNNING:
                t = sim.robot.truth()
                starts.append((t.theta_m, max(abs(t.pitch_rate), abs(t.hip_rate), abs(t.knee_rate))))
    spine.on_tick.append(watch)
    rig_resets = []
    sim.reset = lambda: rig_resets.append(1)           # the rig's reset must never be used
    n, _ = run_ticks(spine, 60_000, until=lambda s: runner.session is None)
    assert runner.session is None and spine.sm.state is State.ARMED, session.describe()
    assert session.writer.join(10.0) and not session.writer.errors
    print(f"session: {n} ticks, states {[s.value for s in states]}, trial starts (theta_m deg, max rate rad/s) "
          f"{[(round(m / D, 1), round(r, 3)) for m, r in starts]}, snapshot ms {session.snapshot_ms}")
    assert not rig_resets
    # reset (the robot starts lying: straighten, rest), trial 1, reset by the daemon, trial 2
    assert states == [State.RESETTING, State.RUNNING, State.RESETTING, State.RUNNING]
    assert len(starts) == 2 and all(m > 70 * D and r < 0.2 for m, r in starts)   # each trial from lying at rest
    d = session.directory
    rows = [json.loads(l) for l in (d / "trials.jsonl").read_text().splitlines()]
    assert [r["trial"] for r in rows] == [1, 2] and a.trials == 2
    for r in rows:
        assert {"outcome", "subgoals", "achieved", "performance", "duration", "path", "successes",
                "wall_time", "wall_s", "tick_start", "tick_end", "reset_s"} <= set(r)
        assert r["tick_end"] > r["tick_start"] and r["reset_s"] >= 0.3
    [ckpt] = sorted(d.glob("checkpoint-*.npz"))                          # keep_checkpoints = 1
    meta, arrays = read_weights(ckpt)
    assert ckpt.name == "checkpoint-000002.npz" and meta["agent"]["trials"] == 2
    assert meta["params"]["actor_critic"]["alpha_c"] == 0.05 and meta["params"]["noise"]["m2"] == 150
    src = json.loads((d / "source.json").read_text())
    header, _ = read_weights(source)
    assert src["path"] == str(source.resolve()) and src["checksum"] == header["checksum"]
    assert src["robot_fingerprint"] == store.fingerprint and src["trials"] == 37
    summary = json.loads((d / "summary.json").read_text())
    assert summary["trials"] == 2 and summary["end"]["outcome"] == "trials done"
    assert summary["runs"][0]["rrd"] == str((tmp_path / "run.rrd").resolve())
    assert summary["runs"][0]["tick_end"] > summary["runs"][0]["tick_start"]
    assert store.session is None
    # The control thread only copies the learner (a few ms at most); writing the .npz (compressed,
    # checksummed) is the writer thread's and would take far longer. A loose bound: no timing test.
    assert max(session.snapshot_ms) < 50.0


def test_stop_mid_trial_records_the_cut_trial_and_a_final_checkpoint(hil, tmp_path):
    spine, sim, store, source, runner, cfg, session = started_session(hil, tmp_path)
    run_ticks(spine, 20_000, until=lambda s: s.state is State.RUNNING)
    run_ticks(spine, 100)
    result = request(spine, runner.stop)
    assert result["outcome"] == "aborted" and result["reason"].startswith("stopped")
    assert session.writer.join(10.0)
    d = session.directory
    rows = [json.loads(l) for l in (d / "trials.jsonl").read_text().splitlines()]
    meta, _ = read_weights(d / "checkpoint-000001.npz")
    assert [r["outcome"] for r in rows] == ["aborted"] and meta["agent"]["trials"] == 1
    assert json.loads((d / "summary.json").read_text())["end"]["outcome"] == "stopped"
    assert spine.sm.state is State.ARMED and store.session is None
    # now it may be saved again, and resumed
    store.save(tmp_path / "after.npz", spine.controller)
    again = prepare_session(store, cfg, "latest")
    assert again.directory == d and again.learned.agent.trials == 1 and len(again.rows) == 1


CHILD = textwrap.dedent("""
    import os, sys, time, numpy as np
    # A slow disk: each fsync takes 0.1 s more, so a kill lands inside a write often.
    _fsync = os.fsync
    os.fsync = lambda fd: (time.sleep(0.1), _fsync(fd))[1]
    from standup.learning.hierarchy import HierarchicalAgent, HRLParams, agent_state, for_robot
    from standup.learning.ingnet import INGnet
    from standup.learning.weights import save_weights
    from standup.model.robot import load_robot_model
    path, base = sys.argv[1], sys.argv[2]
    robot = load_robot_model()
    agent = HierarchicalAgent(for_robot(HRLParams(), robot.total_length, robot.torque_limit), np.random.default_rng(0))
    rng = np.random.default_rng(1)
    for cell in np.flatnonzero(agent.grid.valid.any(axis=1))[:12]:
        m = agent.module(int(cell))
        for name in ("critic", "actor"):
            k, outs = 8000, (1 if name == "critic" else 2)
            net = INGnet.from_arrays(agent.net_params, rng.normal(size=(k, 6)), rng.uniform(0.5, 2, size=(k, 6)),
                                     rng.normal(size=(k, outs)))
            if name == "critic":
                m.ac.critic.net = net
            else:
                m.ac.actor = net
    save_weights(base, agent, "fp", {"version": -1})
    print("ready", flush=True)
    v = 0
    while True:
        agent.q.q[:] = v
        save_weights(path, agent, "fp", {"version": v})
        print(v, flush=True)
        v += 1
""")


@pytest.mark.timeout(1200)     # 5-15 child processes, each importing numpy and writing > 5 MB
def test_a_checkpoint_write_killed_midway_leaves_the_previous_checkpoint_intact(tmp_path):
    path, base = tmp_path / "checkpoint-000001.npz", tmp_path / "base.npz"
    _, base_arrays = read_weights(base) if base.exists() else (None, None)
    rnd = random.Random(7)
    seen_versions = []
    # Kill after a random delay, again and again: at least 5 times and until 2 kills landed
    # inside a write (a temp file left behind), at most 15.
    while len(seen_versions) < 5 or sum(1 for _, n in seen_versions if n) < 2:
        assert len(seen_versions) < 15, seen_versions
        p = subprocess.Popen([sys.executable, "-c", CHILD, str(path), str(base)], stdout=subprocess.PIPE, text=True)
        try:
            assert p.stdout.readline().strip() == "ready"
            if base_arrays is None:
                _, base_arrays = read_weights(base)
            first = p.stdout.readline()                # at least one complete version before the kill
            assert first.strip().isdigit()
            time.sleep(rnd.uniform(0.0, 0.3))
            os.kill(p.pid, signal.SIGKILL)
            done = [int(first)] + [int(l) for l in p.stdout.read().split()]
        finally:
            p.kill()
            p.wait()
        meta, arrays = read_weights(path)              # complete and checksummed
        v = meta["extra"]["version"]
        # the last version reported complete, or the one whose rename landed just before the kill
        assert v in (done[-1], done[-1] + 1), (v, done)
        assert (arrays["q"] == v).all()
        assert arrays.keys() == base_arrays.keys()
        assert all(np.array_equal(arrays[k], base_arrays[k], equal_nan=True) for k in arrays if k != "q")
        leftovers = sorted(f.name for f in tmp_path.iterdir() if f.name not in (path.name, base.name))
        assert all(f.startswith(f".{path.name}.") and f.endswith(".tmp") for f in leftovers), leftovers
        seen_versions.append((v, len(leftovers)))
        for f in tmp_path.glob(f".{path.name}.*.tmp"):
            f.unlink()                       # as a session does when it opens its directory
    size = path.stat().st_size / 1e6
    print(f"checkpoint {size:.0f} MB; (version found, temp files left) after each kill: {seen_versions}")
    assert size > 5


def test_an_estop_mid_trial_ends_the_session_with_a_checkpoint_it_resumes_from(hil, tmp_path):
    spine, sim, store, source, runner, cfg, session = started_session(hil, tmp_path)
    run_ticks(spine, 20_000, until=lambda s: s.state is State.RUNNING and session.agent.trials == 2)
    run_ticks(spine, 50)
    spine.estop("test e-stop")
    run_ticks(spine, 3)
    assert spine.sm.state is State.FAULT and runner.session is None and store.session is None
    assert session.writer.join(10.0) and not session.writer.errors
    d = session.directory
    rows = [json.loads(l) for l in (d / "trials.jsonl").read_text().splitlines()]
    assert [r["trial"] for r in rows] == [1, 2] and rows[-1]["outcome"] == "aborted"
    assert "test e-stop" in rows[-1]["reason"]
    meta, arrays = read_weights(d / "checkpoint-000002.npz")
    again = prepare_session(store, cfg, str(d))
    resumed = agent_state(again.learned.agent)[1]
    assert again.learned.agent.trials == 2 and len(again.rows) == 2
    assert all(np.array_equal(arrays[k], resumed[k], equal_nan=True) for k in arrays)


def test_a_resumed_session_keeps_the_trial_count_it_was_asked_for(hil, tmp_path):
    spine, sim, store, source, runner, cfg, session = started_session(hil, tmp_path, trials=500)
    run_ticks(spine, 20_000, until=lambda s: s.state is State.RUNNING and session.agent.trials == 1)
    spine.estop("test")
    run_ticks(spine, 3)
    assert session.writer.join(10.0)
    again = prepare_session(store, cfg, "latest")
    assert again.trials_max == 500 and cfg.trials == 200
    assert LearningSession(again, store, cfg).max_trials == 500              # not the default 200
    assert LearningSession(again, store, cfg, trials=9).max_trials == 9      # unless told another


def test_the_robots_spread_cap_holds_for_the_final_options_own_spread_too():
    """daemon.toml's [learning] linear_spread caps the linear term's exploration on the robot;
    the final option's own spread (HRLParams.final_linear_sigma) is capped with the others: its
    floor too, so CEM steps cannot raise it back above the cap."""
    from standup.daemon.sessions.session import apply_learning_config
    from standup.learning.actor_critic import ActorCriticParams

    ac = ActorCriticParams(u_max=24.0, alpha_l=1.0, linear_inputs="all", linear_sigma=0.3, linear_sigma_min=0.05)
    route = ((10.0, -140.0, 5.0), (0.0, 0.0, 0.0))
    for cap in (0.0, 0.1):
        agent = HierarchicalAgent(robot(HRLParams(route_deg=route, actor_critic=ac, linear_modules="all",
                                                   final_linear_sigma=(0.5, 0.15))), np.random.default_rng(0))
        first, final = agent.module(0), agent.module(agent.final_cell)   # learned in simulation
        apply_learning_config(agent, LearningConfig(linear_spread=cap))
        assert max(agent.params.final_linear_sigma) <= cap
        for m in (first, final):
            assert m.ac.params.linear_sigma_min <= cap and np.all(m.ac.linear_spread <= cap)
            equal_generations(m.ac, agent.rng, 3)
            assert np.all(m.ac.linear_spread <= cap)                   # before: the final's rose to 0.15
