"""A learning session in a real daemon process (`standup run`: the simulated robot and the
daemon at 1 kHz, Zenoh on loopback) stopped by SIGTERM in the middle of a trial and resumed
in a new process: it continues from its checkpoint, trial counter and weights identical."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import zenoh

from standup.config import default_path
from standup.daemon.controllers.learned import LearnerStore
from standup.daemon.remote.client import call, client_config
from standup.learning.hierarchy import HierarchicalAgent, HRLParams
from standup.learning.weights import read_weights, save_weights
from tests.daemon.test_process import edit_toml
from tests.remote.conftest import STANDUP, free_port
from tests.robot_constants import robot


class Daemon:
    """`standup run --config CONF` in real time (a trial lasts seconds of wall time, so the
    SIGTERM sent after a status reply says RUNNING lands inside it); a Zenoh client."""

    def __init__(self, tmp: Path, conf: Path, port: int, name: str) -> None:
        self.log = tmp / f"{name}.log"
        self.proc = subprocess.Popen([*STANDUP, "run", "--config", str(conf), "--timing", "realtime"], cwd=tmp,
                                     stdout=self.log.open("w"), stderr=subprocess.STDOUT)
        self.port = port
        self.client: zenoh.Session | None = None

    def call(self, name: str, payload=None) -> dict:
        if self.client is None:                     # the daemon listens once it has started
            self.client = zenoh.open(client_config([f"tcp/127.0.0.1:{self.port}"]))
        return call(self.client, "session", name, payload, timeout=5.0)

    def wait(self, pred, timeout: float = 60.0, what: str = "") -> dict:
        t_end = time.monotonic() + timeout
        while True:
            try:
                status = self.call("status")["status"]
                if pred(status):
                    return status
            except Exception:                       # not up yet
                pass
            assert time.monotonic() < t_end and self.proc.poll() is None, f"{what}: {self.log.read_text()[-3000:]}"
            time.sleep(0.05)

    def terminate(self) -> str:
        if self.client is not None:
            self.client.close()
        self.proc.send_signal(signal.SIGTERM)
        assert self.proc.wait(60) == 0, self.log.read_text()[-3000:]
        return self.log.read_text()

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)


def rows_of(d: Path) -> list[dict]:
    p = d / "trials.jsonl"
    return [json.loads(line) for line in p.read_text().splitlines()] if p.exists() else []


def test_a_session_stopped_by_sigterm_mid_trial_resumes_from_its_checkpoint(tmp_path):
    port = free_port()
    store = LearnerStore(default_path("robot.toml"))
    weights = save_weights(tmp_path / "sim.npz", HierarchicalAgent(robot(HRLParams()), np.random.default_rng(0)),
                           store.fingerprint, {"seed": 0})
    conf = tmp_path / "daemon.toml"
    conf.write_text(default_path("daemon.toml").read_text())
    edit_toml(conf, {"": {"robot_id": "session", "robot": str(default_path("robot.toml"))},
                     "zenoh": {"port": port, "config": str(default_path("zenoh.json5"))},
                     "telemetry": {"dir": str(tmp_path / "runs")},
                     "learning": {"weights": str(weights), "sessions_dir": str(tmp_path / "sessions"),
                                  "stop_after_successes": 0, "rest_time": 0.3}})
    procs: list[Daemon] = []

    def start(name: str) -> Daemon:
        d = Daemon(tmp_path, conf, port, name)
        procs.append(d)
        d.wait(lambda s: s["state"] == "IDLE", what=f"{name}: IDLE")
        assert d.call("arm")["state"] == "ARMED"
        return d

    try:
        # 1. a session from the simulation weights; SIGTERM in its second trial or later
        d = start("first")
        r = d.call("start", {"learning": True})
        assert r["ok"] and r["state"] == "RESETTING", r
        sdir = Path(r["session"]["dir"])
        # one status reply says both (the trial counter counts the trial in progress)
        d.wait(lambda s: s["session"]["phase"] == "RUNNING" and s["session"]["trial"] >= 2, what="trial 2")
        log = d.terminate()
        assert "learning session" in log and "ended (shutdown" in log
        rows = rows_of(sdir)
        assert rows[-1]["outcome"] == "aborted" and "shutdown" in rows[-1]["reason"], (rows, log[-4000:])  # cut mid-trial
        ckpts = sorted(sdir.glob("checkpoint-*.npz"))
        meta, arrays = read_weights(ckpts[-1])
        n = meta["agent"]["trials"]
        assert n == len(rows) and [r["trial"] for r in rows] == list(range(1, n + 1))
        summary = json.loads((sdir / "summary.json").read_text())
        assert summary["end"]["outcome"] == "shutdown" and summary["trials"] == n
        assert Path(summary["runs"][0]["rrd"]).exists()                 # the run's recording, referenced

        # 2. resumed in a new process: the learner is the checkpoint's, exactly
        d = start("second")
        r = d.call("start", {"resume": "latest"})
        assert r["ok"], r
        assert r["resumed"]["checkpoint"] == str(ckpts[-1]) and r["resumed"]["trials"] == n
        assert r["resumed"]["checksum"] == meta["checksum"]
        assert r["session"]["dir"] == str(sdir) and r["session"]["trial"] == n
        d.terminate()                                  # during the first reset: no trial ran
        meta2, arrays2 = read_weights(sorted(sdir.glob("checkpoint-*.npz"))[-1])
        assert meta2["agent"]["trials"] == n and meta2["agent"]["rng"] == meta["agent"]["rng"]
        assert arrays2.keys() == arrays.keys()
        assert all(np.array_equal(arrays[k], arrays2[k], equal_nan=True) for k in arrays)
        assert rows_of(sdir) == rows

        # 3. resumed again, it goes on counting from the checkpoint
        d = start("third")
        r = d.call("start", {"resume": str(sdir)})
        assert r["ok"] and r["resumed"]["trials"] == n, r
        d.wait(lambda s: len(rows_of(sdir)) >= n + 1, what="the next trial")
        d.terminate()
        after = rows_of(sdir)
        assert after[:n] == rows and after[n]["trial"] == n + 1
        print(f"SIGTERM at trial {n} ({[r['outcome'] for r in rows]}); resumed at trial {n}, checksum "
              f"{meta['checksum'][:12]}; next trial {after[n]['trial']}: {after[n]['outcome']}")
        session = json.loads((sdir / "session.json").read_text())
        assert [run["trial_at_start"] for run in session["runs"]] == [0, n, n]
        assert all(run["rrd"] for run in session["runs"])
    finally:
        for p in procs:
            p.kill()
