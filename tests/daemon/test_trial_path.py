"""One trial path: the same frozen weights give the same trials offline (sim_bus.learning_env)
and through the bus (the daemon's learned controller on the simulated robot's CAN nodes, in
lockstep, each trial from the daemon's own reset). Real parts: the loopback bus, the simulated
robot's nodes, the daemon's spine, session and weights file."""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest

from standup.config import default_path
from standup.daemon.controllers.learned import LearnerStore
from standup.daemon.runtime.config import LearningConfig
from standup.daemon.runtime.states import State
from standup.daemon.sessions.session import LearningSession, prepare_session
from standup.daemon.sessions.trials import SessionRunner
from standup.learning.trainer import run_trial
from standup.learning.weights import read_weights
from standup.sim_bus.learning_env import SimLearningEnv
from tests.daemon.conftest import QUICK_RESET, request, run_ticks

TRIALS = 10
#: deg: how far the joints of the two paths may part, sampled every 10 ms over a trial. They
#: differ by what the bus adds: the frames' resolution (0.01 deg pitch, 0.05 deg/s rate), the
#: estimator's history before the trial, one inclinometer sample's noise.
TOLERANCE_DEG = 3.0


@pytest.mark.timeout(600)
def test_frozen_weights_give_the_same_trials_offline_and_through_the_bus(hil, tmp_path):
    spine, sim = hil()
    run_ticks(spine, 200, until=lambda s: s.state is State.IDLE)
    store = LearnerStore(default_path("robot.toml"))
    store.load(default_path("demo-weights.npz"), spine.controller)
    cfg = LearningConfig(sessions_dir=str(tmp_path / "sessions"), learn=False, sigma1=0.0, sigma2=0.0,
                         m1=0, m2=1, stop_after_successes=0, **QUICK_RESET)
    session = LearningSession(prepare_session(store, cfg), store, cfg, trials=TRIALS)
    runner = SessionRunner(spine)
    spine.on_tick.append(runner.on_tick)
    request(spine, spine.arm)
    request(spine, lambda: (session.begin(spine.controller, spine.k, spine.last.readings.t), runner.start(session)))
    assert spine.sm.state is State.RESETTING               # the first trial starts after the reset
    agent = store.controller.agent
    sigma0 = read_weights(default_path("demo-weights.npz"))[0]["params"]["noise"]["sigma0"]
    assert sigma0 > 0.0 and agent.params.noise.sigma0 == 0.0      # frozen: no noise, the final sub-goal's neither
    offline_agent = copy.deepcopy(agent)          # the same frozen learner (as begun), for the offline path
    # Through the bus: each trial's start (the simulated robot as the daemon's first observation
    # of the trial saw it) and its observations every 10 ms.
    starts: list = []
    bus_paths = record_observations(agent, on_start=lambda: starts.append(sim.robot.snapshot()))
    run_ticks(spine, 2_000_000, until=lambda s: runner.session is None)
    assert runner.session is None and session.writer.join(10.0)
    assert agent.params.noise.sigma0 == sigma0                     # given back when the session ends
    rows = [json.loads(line) for line in (session.directory / "trials.jsonl").read_text().splitlines()]
    bus = [(r["outcome"], [tuple(p) for p in r["path"]]) for r in rows]
    assert len(bus) == TRIALS and len(starts) == TRIALS

    # Offline: the same agent from each of those starts, on the same robot model.
    env = SimLearningEnv(seed=2)
    offline = []
    paths = record_observations(offline_agent)

    class FromBusStart:
        learning_dt = env.learning_dt

        def __init__(self, snap):
            self.snap = snap

        def reset(self):
            return env.reset(start=self.snap)

        def advance(self, cmd):
            return env.advance(cmd)

    durations = []
    for snap in starts:
        rec = run_trial(offline_agent, FromBusStart(snap))
        offline.append((rec.outcome, rec.path))
        durations.append(rec.duration)
    print("bus:", bus)
    print("offline:", offline)
    assert offline == bus                                   # outcomes and sub-goal sequences
    assert sum(o == "stood" for o, _ in bus) >= 1
    assert np.allclose(durations, [r["duration"] for r in rows], atol=0.011)   # within a learning step
    worst = 0.0
    for a, b in zip(bus_paths, paths):
        n = min(len(a), len(b))
        assert abs(len(a) - len(b)) <= 1                    # the same trial length, 10 ms steps
        worst = max(worst, math.degrees(float(np.abs(np.array(a[:n]) - np.array(b[:n])).max())))
    print(f"largest joint difference {worst:.3f} deg")
    assert worst < TOLERANCE_DEG



def record_observations(agent, on_start=lambda: None) -> list[list[np.ndarray]]:
    """Wrap `agent`'s trial calls to keep each trial's joint angles every 10 ms (rad); returns
    the list they go to. `on_start` runs as each trial starts."""
    paths: list[list[np.ndarray]] = []
    start_trial, step = agent.start_trial, agent.step

    def start(obs):
        on_start()
        paths.append([obs.x[1:3].copy()])
        return start_trial(obs)

    def stepped(obs):
        paths[-1].append(obs.x[1:3].copy())
        return step(obs)

    agent.start_trial, agent.step = start, stepped
    return paths
