"""Robust weights (sec. 5.5, learning.robust_lower) in the daemon: loaded by the daemon's
learner store from a file checked like any other, and driving the simulated robot through the
daemon's learned controller with plain servo commands, no disturbance, learning or not."""

from __future__ import annotations

import numpy as np

from standup.config import default_path
from standup.daemon.controllers.learned import LearnerStore
from standup.learning.episode import ServoCommand
from standup.learning.hierarchy import HierarchicalAgent, HRLParams
from standup.learning.robust_lower import ActorDisturberCritic
from standup.learning.trainer import run_trial
from standup.learning.weights import save_weights
from standup.sim_bus.learning_env import SimLearningEnv
from tests.robot_constants import robot

ROBUST = robot(HRLParams(route_deg=((10.6, -138.6, 5.5), (0.0, 0.0, 0.0)), lower="robust", upper="smdp",
                         hold_learning=True))


def test_the_daemon_drives_robust_weights_without_a_disturbance(tmp_path):
    env = SimLearningEnv(seed=3)
    agent = HierarchicalAgent(ROBUST, np.random.default_rng(3))
    agent.disturb = True                                  # as the offline trainer
    for _ in range(2):                                    # the actor's trial, then the disturber's
        run_trial(agent, env)
    store = LearnerStore(default_path("robot.toml"))
    path = save_weights(tmp_path / "robust.npz", agent, store.fingerprint)
    info = store.load(path, active=None)
    ctl = store.controller
    assert info["modules"] == 2 and not ctl.agent.disturb
    assert all(isinstance(m.ac, ActorDisturberCritic) and m.ac.disturber.weights.any()
               for m in ctl.agent.modules.values())
    env.reset()
    commands = []
    for _ in range(1500):                                 # 1.5 s of 1-ms ticks, or to the trial's end
        est = env._estimate()
        env._step(*ctl.compute(est, env.robot.physics.t))
        commands.append(ctl.cmd)
        if ctl.done:
            break
    assert len(commands) > 100 and all(type(c) is ServoCommand for c in commands)
