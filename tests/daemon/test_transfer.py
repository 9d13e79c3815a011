"""Transfer (sec. 3.4) as real `standup demo` processes: the controller learned offline stands
the nominal simulated robot up through the CAN path without learning, and learning sessions run
on the "real" robot of config/sim-real.toml in lockstep and in real time."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from standup.config import default_path
from standup.learning.weights import read_weights

STANDUP = [sys.executable, "-m", "standup.daemon.cli"]


def session_of(out: Path) -> tuple[Path, list[dict]]:
    [session] = list((out / "sessions").iterdir())
    return session, [json.loads(line) for line in (session / "trials.jsonl").read_text().splitlines()]


@pytest.mark.timeout(900)
def test_the_transferred_controller_stands_the_nominal_robot_up_without_learning(tmp_path):
    out = tmp_path / "frozen"
    p = subprocess.run([*STANDUP, "demo", "--frozen", "--schedule", "none", "--trials", "8", "--successes", "1",
                        "--out", str(out)], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    session, rows = session_of(out)
    assert rows[-1]["outcome"] == "stood", p.stdout           # ended at its first stand-up
    assert sum(r["outcome"] == "stood" for r in rows) == 1
    # nothing learned: the final checkpoint holds the bundled weights, array for array
    _, source = read_weights(default_path("demo-weights.npz"))
    header, final = read_weights(sorted(session.glob("checkpoint-*.npz"))[-1])
    assert header["agent"]["trials"] == len(rows) and final.keys() == source.keys()
    for k in source:
        np.testing.assert_array_equal(final[k], source[k], err_msg=k)


@pytest.mark.timeout(900)
@pytest.mark.parametrize("timing", ["lockstep", "realtime"])
def test_a_learning_session_runs_on_the_real_robot(tmp_path, timing):
    out = tmp_path / timing
    p = subprocess.run([*STANDUP, "demo", "--sim-config", str(default_path("sim-real.toml")), "--timing", timing,
                        "--trials", "1", "--successes", "0", "--out", str(out)],
                       cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    assert f"(sim-real.toml) on a private bus, {timing};" in p.stdout
    demo = json.loads((out / "demo.json").read_text())
    assert demo["sim_config"].endswith("sim-real.toml") and demo["timing"] == timing
    session, rows = session_of(out)
    assert len(rows) == 1 and rows[0]["outcome"] in ("stood", "fell", "jumped", "time limit")
    # the session learned: the networks' weights moved from the ones it started from
    _, source = read_weights(default_path("demo-weights.npz"))
    _, after = read_weights(sorted(session.glob("checkpoint-*.npz"))[-1])
    nets = [k for k in after if k.endswith("_weights")]
    assert nets and any(k not in source or not np.array_equal(after[k], source[k]) for k in nets)
    if timing == "realtime":
        wall = rows[0]["wall_s"]
        assert wall >= 0.9 * rows[0]["duration"]              # the robot's own clock, not faster
