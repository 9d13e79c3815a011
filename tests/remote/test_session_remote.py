"""`start` / `stop` of a learning session over Zenoh (the daemon in this process, lockstep):
the payload forms and their refusals, a session started and stopped cleanly."""

from __future__ import annotations

import json

import numpy as np

from standup.config import default_path
from standup.daemon.runtime.config import LearningConfig
from standup.daemon.runtime.states import State
from standup.learning.hierarchy import HierarchicalAgent, HRLParams
from standup.learning.weights import read_weights, robot_fingerprint, save_weights
from standup.sim_bus.config import load_robot_config
from tests.remote.conftest import ctl
from tests.remote.test_remote import raw_client
from tests.robot_constants import robot


def test_learning_start_payloads_and_a_session_stopped_cleanly(served, tmp_path):
    s = served(telemetry=False, learning=LearningConfig(sessions_dir=str(tmp_path / "sessions"), rest_time=0.3,
                                                              weights_dir=str(tmp_path)))
    toml = default_path("robot.toml")
    fp = robot_fingerprint(load_robot_config(toml).model.path, toml)
    weights = save_weights(tmp_path / "w.npz", HierarchicalAgent(robot(HRLParams()), np.random.default_rng(0)), fp)
    assert ctl(s, "arm")[0] == 0
    bad = [({"learning": True, "sequence_deg": [[0, 0]]}, "unknown payload key(s) 'sequence_deg'"),
           ({"learning": False}, "'learning': expected true"),
           ({"learning": True, "trials": 0}, "'trials': 0 is out of range"),
           ({"learning": True, "bogus": 1}, "unknown payload key(s) 'bogus'"),
           ({"learning": True}, "no learner loaded"),
           ({"resume": str(tmp_path / "nowhere")}, "not a session directory"),
           ({"resume": "latest"}, "no session with a checkpoint")]
    replies = raw_client(s, [("start", json.dumps(p)) for p, _ in bad])
    for (p, why), r in zip(bad, replies):
        assert not r["ok"] and why in r["error"], (p, r)
    assert s.spine.sm.state is State.ARMED and not (tmp_path / "sessions").exists()     # nothing changed
    [r] = raw_client(s, [("load", json.dumps({"name": weights.name}))])
    assert r["ok"], r
    code, r = ctl(s, "start", "--learning", "--trials", "3")
    assert code == 0 and r["state"] == "RESETTING" and r["session"]["trials_max"] == 3, r
    s.wait(lambda: s.spine.sm.state is State.RUNNING)
    code, r = ctl(s, "save", "busy.npz")                             # the session holds the learner
    assert code == 1 and "driving the robot" in r["error"]
    code, r = ctl(s, "stop")
    # a trial in progress is cut short ("aborted"); one that ended while the commands travelled
    # leaves the session between trials ("stopped"): lockstep runs faster than the clients
    assert code == 0 and r["state"] == "ARMED" and r["result"]["outcome"] in ("aborted", "stopped"), r
    session = s.services.remote.runner
    assert session.session is None
    d = next((tmp_path / "sessions").iterdir())
    s.wait(lambda: (d / "summary.json").exists())
    summary = json.loads((d / "summary.json").read_text())
    meta, _ = read_weights(sorted(d.glob("checkpoint-*.npz"))[-1])
    assert meta["agent"]["trials"] == summary["trials"] >= 1 and summary["end"]["outcome"] == "stopped"
    # the posture-trial form still works
    code, r = ctl(s, "start")
    assert code == 0 and r["state"] == "RUNNING" and r["session"]["name"] == "posture_trial"
