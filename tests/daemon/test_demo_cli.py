"""`standup demo` end to end as a real process: the simulated robot, the daemon and the bundled
weights run learning trials; per-trial lines and a table printed, a readable .rrd and a session
directory written; SIGINT stops it cleanly; bad inputs stop it before anything runs."""

from __future__ import annotations

import json
import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import rerun as rr

from standup.config import default_path
from standup.learning.weights import read_weights
from tests.conftest import tcp_listeners

STANDUP = [sys.executable, "-m", "standup.daemon.cli"]


def run(*args: str, cwd: Path, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run([*STANDUP, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout)


def entity_rows(path: Path) -> dict[str, int]:
    """Rows per entity path in a recording, read back with Rerun's own reader."""
    rows: dict[str, int] = {}
    for chunk in rr.chunk.RrdReader(str(path)).stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    return rows


def test_demo_runs_learning_trials_with_the_bundled_weights(tmp_path):
    p = run("demo", "--trials", "2", "--successes", "0", "--out", str(tmp_path / "demo"), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    out = p.stdout
    # the bundled learner, trained offline by `standup train`
    header, _ = read_weights(default_path("demo-weights.npz"))
    assert header["agent"]["trials"] >= 100 and header["agent"]["successes"] >= 1
    assert "demo-weights.npz" in out and "two-joint" in out
    live = [line for line in out.splitlines() if re.match(r"trial +\d+:", line)]
    assert [line.split(":")[0] for line in live] == ["trial   1", "trial   2"]
    [session] = list((tmp_path / "demo" / "sessions").iterdir())
    rows = [json.loads(line) for line in (session / "trials.jsonl").read_text().splitlines()]
    assert [r["trial"] for r in rows] == [1, 2]
    assert all(r["outcome"] in ("stood", "fell", "jumped", "time limit") and r["subgoals"] >= 1 for r in rows)
    # the table: one row per trial, as recorded
    lines = out.splitlines()
    start = next(i for i, line in enumerate(lines) if line.split()[:2] == ["trial", "outcome"]) + 1
    end = next(i for i, line in enumerate(lines) if i > start and " stand-ups in " in line)
    table = [line.split() for line in lines[start:end]]
    assert [(int(t[0]), t[1]) for t in table] == [(r["trial"], r["outcome"].split()[0]) for r in rows]
    assert "session trials done: 2 trials" in out and sorted(session.glob("checkpoint-*.npz"))
    source = json.loads((session / "source.json").read_text())
    assert source["path"].endswith("demo-weights.npz")
    # the recording: every tick at 100 Hz, and the trials as events
    [rrd] = list((tmp_path / "demo").glob("standup-*.rrd"))
    entities = entity_rows(rrd)
    sim_s = sum(r["duration"] + (r.get("reset_s") or 0.0) for r in rows)
    assert entities["/state/hip"] >= 0.9 * sim_s * 100
    assert any(k.startswith("/events") or k.startswith("/trials") for k in entities), sorted(entities)
    assert f"standup view {rrd}" in out


@pytest.mark.timeout(600)
def test_ctrl_c_stops_the_demo_cleanly_with_the_trials_so_far(tmp_path):
    proc = subprocess.Popen([*STANDUP, "demo", "--trials", "50", "--successes", "0", "--out", str(tmp_path / "d")],
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(line) for line in proc.stdout], daemon=True).start()
    seen = []
    try:
        while not seen or not seen[-1].startswith("trial   1:"):
            seen.append(lines.get(timeout=240))           # the first trial's line, or the test fails
        time.sleep(1.0)                                  # into the next reset or trial
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
        err = proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
    time.sleep(0.5)
    rest = []
    while not lines.empty():
        rest.append(lines.get())
    lines_out = seen + rest
    assert proc.returncode == 0, err
    out = "".join(lines_out)
    assert "session shutdown: signal SIGINT" in out
    [session] = list((tmp_path / "d" / "sessions").iterdir())
    summary = json.loads((session / "summary.json").read_text())
    rows = [json.loads(line) for line in (session / "trials.jsonl").read_text().splitlines()]
    assert 1 <= len(rows) < 50 and summary["trials"] == len(rows)
    header, _ = read_weights(sorted(session.glob("checkpoint-*.npz"))[-1])
    assert header["agent"]["trials"] == len(rows)           # the final checkpoint holds every trial


def test_a_robot_on_its_back_is_turned_over_and_the_session_resumed(tmp_path):
    # These weights (an E2b run's final ones), frozen and without noise, throw the robot over
    # its foot onto its back in their first trial on this robot.
    weights = Path(__file__).parents[2] / "config" / "weights-E2b" / "seed_3" / "checkpoint.npz"
    p = run("demo", "--frozen", "--schedule", "none", "--weights", str(weights), "--trials", "3",
            "--successes", "0", "--out", str(tmp_path / "d"), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    demo = json.loads((tmp_path / "d" / "demo.json").read_text())
    assert demo["turnovers"] >= 1 and demo["trials"] == 3 and demo["end"]["outcome"] == "trials done"
    assert p.stdout.count("(the robot lay on its back: turned over by hand") == demo["turnovers"]
    [session] = list((tmp_path / "d" / "sessions").iterdir())
    runs = json.loads((session / "session.json").read_text())["runs"]
    assert len(runs) == demo["turnovers"] + 1                # each turn-over resumes: a new run
    rows = [json.loads(line) for line in (session / "trials.jsonl").read_text().splitlines()]
    assert [r["trial"] for r in rows] == [1, 2, 3]           # nothing lost, nothing twice


def test_bad_inputs_stop_the_demo_before_it_runs(tmp_path):
    sim = tmp_path / "sim.toml"
    sim.write_text(default_path("sim.toml").read_text().replace("status_period = 10", "status_period = 0")
                   .replace('robot = "robot.toml"', f'robot = "{default_path("robot.toml")}"'))
    p = run("demo", "--sim-config", str(sim), "--out", str(tmp_path / "a"), cwd=tmp_path, timeout=60)
    assert p.returncode == 2 and f"{sim}: nodes.status_period" in p.stderr
    bad = tmp_path / "bad.npz"
    data = default_path("demo-weights.npz").read_bytes()
    bad.write_bytes(data[: len(data) // 2])
    p = run("demo", "--weights", str(bad), "--out", str(tmp_path / "b"), cwd=tmp_path, timeout=60)
    assert p.returncode == 2 and "learning.weights" in p.stderr and str(bad) in p.stderr
    for d in ("a", "b"):
        assert not (tmp_path / d).exists()                 # nothing written
    p = run("demo", "--trials", "0", "--out", str(tmp_path / "c"), cwd=tmp_path, timeout=60)
    assert p.returncode == 2 and "--trials" in p.stderr and ">= 1" in p.stderr


# The calibration is about 41 simulated s (41,000 lockstep ticks): minutes on a busy machine.
@pytest.mark.timeout(1800)
def test_calibrate_first_removes_the_encoders_zero_offsets_then_runs_the_trials(tmp_path):
    from standup.daemon.cli.sim_config import load_sim_config
    robot = load_sim_config(default_path("sim-other.toml"))[0].robot.sensors
    cal = tmp_path / "cal" / "other.json"
    # no recording: the calibration is what is tested here, and the Rerun writer's process is the
    # slow part of a start on a loaded machine
    p = run("demo", "--no-recording", "--sim-config", str(default_path("sim-other.toml")), "--calibrate",
            "--calibration", str(cal),
            "--frozen", "--schedule", "none", "--trials", "1", "--successes", "0", "--out", str(tmp_path / "d"),
            cwd=tmp_path, timeout=1500)
    assert p.returncode == 0, p.stderr
    assert "calibrating (run 1)" in p.stdout and "calibrated: hip offset" in p.stdout
    stored = json.loads(cal.read_text())
    # within test_calibration.py's tolerances of what the robot file sets
    assert abs(stored["hip_offset_deg"] - robot.encoder.zero_offset_deg[0]) < 0.3
    assert abs(stored["knee_offset_deg"] - robot.encoder.zero_offset_deg[1]) < 0.3
    assert abs(stored["pitch_bias_deg"] - robot.inclinometer.pitch_bias_deg) < 0.2
    demo = json.loads((tmp_path / "d" / "demo.json").read_text())
    assert demo["calibration"]["state"] == "calibrated" and demo["calibration"]["file"] == str(cal)
    assert demo["trials"] == 1 and demo["end"]["outcome"] == "trials done"
    # the file loaded at start by the next run (as the benches do): in force, not measured again
    p = run("demo", "--no-recording", "--sim-config", str(default_path("sim-other.toml")), "--calibration", str(cal),
            "--frozen", "--schedule", "none", "--trials", "1", "--successes", "0", "--out", str(tmp_path / "e"),
            cwd=tmp_path, timeout=600)
    assert p.returncode == 0, p.stderr
    demo = json.loads((tmp_path / "e" / "demo.json").read_text())
    assert "calibrating" not in p.stdout and "last" not in demo["calibration"]
    assert demo["calibration"]["state"] == "calibrated" and demo["calibration"]["time"] == stored["time"]


@pytest.mark.timeout(600)
def test_a_calibration_the_safety_layer_stops_ends_the_demo_before_any_trial(tmp_path):
    # sim-real's robot with the hip's encoder reading 9 deg high: on its +150 deg stop it reads
    # past the hard limit (155, judged on the raw reading) and the daemon faults
    import shutil
    shutil.copy(default_path("robot.urdf"), tmp_path / "robot.urdf")
    shutil.copy(default_path("sim-real.toml"), tmp_path / "sim-real.toml")
    text, n = re.subn(r"^zero_offset_deg = \[[^]]*\]", "zero_offset_deg = [9.0, -2.5]",
                      default_path("robot-real.toml").read_text(), count=1, flags=re.M)
    assert n == 1
    (tmp_path / "robot-real.toml").write_text(text)
    cal = tmp_path / "cal.json"
    p = run("demo", "--no-recording", "--sim-config", str(tmp_path / "sim-real.toml"), "--calibrate",
            "--calibration", str(cal), "--out", str(tmp_path / "d"), cwd=tmp_path, timeout=500)
    assert p.returncode == 1, (p.stdout, p.stderr)
    assert "calibration: the daemon went to FAULT: aborted: hip angle" in p.stdout and "no trials run" in p.stdout
    demo = json.loads((tmp_path / "d" / "demo.json").read_text())
    assert demo["trials"] == 0 and demo["calibration"]["state"] == "uncalibrated" and not cal.exists()
    assert demo["calibration_failed"].startswith("the daemon went to FAULT")
    assert not (tmp_path / "d" / "sessions").exists()         # no session begun


@pytest.mark.parametrize("sub", ["demo", "view"])
def test_subcommands_have_help(sub, tmp_path):
    p = run(sub, "--help", cwd=tmp_path, timeout=60)
    assert p.returncode == 0 and "usage: standup " + sub in p.stdout


def _recording(path: Path, mtime: float) -> Path:
    """A small real .rrd at `path`, last modified at `mtime` (s since the epoch)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(f"standup-test-{path.stem}")
    rec.save(str(path))
    rec.log("x", rr.Scalars(1.0))
    rec.flush()
    rec.disconnect()
    os.utime(path, (mtime, mtime))
    return path


def test_view_finds_the_newest_recording_where_the_demo_and_the_daemon_write(tmp_path, monkeypatch):
    from standup.daemon.cli import view
    monkeypatch.chdir(tmp_path)
    folders = view.recording_folders(None)          # the bundled daemon.toml's [telemetry] dir
    assert folders == [Path("runs/demo"), Path("runs")]
    assert view.newest_recording(folders) is None
    demo = _recording(tmp_path / "runs/demo/standup-1.rrd", 1e9 + 2)
    daemon = _recording(tmp_path / "runs/standup-2.rrd", 1e9 + 1)
    assert view.newest_recording(folders) == Path("runs/demo/standup-1.rrd")
    os.utime(daemon, (1e9 + 3, 1e9 + 3))
    assert view.newest_recording(folders) == Path("runs/standup-2.rrd")
    other = tmp_path / "other.toml"
    other.write_text(default_path("daemon.toml").read_text().replace('dir = "runs"', 'dir = "elsewhere"'))
    assert view.recording_folders(str(other)) == [Path("runs/demo"), Path("elsewhere")]
    assert demo.is_file()


def _serve(tmp_path: Path, *args: str, env: dict[str, str] | None = None) -> tuple[subprocess.Popen, str, list[int]]:
    """`standup view` headless on two free ports; the process, its first line, the ports."""
    ports = []
    for _ in range(2):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            ports.append(s.getsockname()[1])
    env = {**{k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}, **(env or {})}
    p = subprocess.Popen([*STANDUP, "view", "--web-port", str(ports[0]), "--data-port", str(ports[1]), *args],
                         cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    return p, p.stdout.readline(), ports


def _stopped(p: subprocess.Popen, ports: list[int]) -> str:
    """SIGTERM to `standup view` alone: it exits 0 and its Rerun server goes with it."""
    p.send_signal(signal.SIGTERM)
    assert p.wait(30) == 0
    end = time.monotonic() + 60
    while any(tcp_listeners(port) for port in ports):
        assert time.monotonic() < end, "the Rerun server outlived standup view"
        time.sleep(0.1)
    return p.stderr.read()


def test_view_serves_the_newest_recording_on_loopback_and_says_where(tmp_path):
    import urllib.request
    _recording(tmp_path / "runs/demo/standup-old.rrd", 1e9)
    _recording(tmp_path / "runs/standup-new.rrd", 1e9 + 1)
    p, line, ports = _serve(tmp_path)
    try:
        # one line of its own, once both servers answer, naming the recording and the URL
        assert line.startswith("standup view: serving runs/standup-new.rrd; open ") and line.count("http") == 2, line
        assert (f"http://localhost:{ports[0]}/?url=rerun%2Bhttp%3A%2F%2Flocalhost%3A{ports[1]}%2Fproxy "
                "in a browser") in line, line
        assert tcp_listeners(ports[0]) == {"127.0.0.1"} and tcp_listeners(ports[1]) == {"127.0.0.1"}
        with urllib.request.urlopen(f"http://127.0.0.1:{ports[0]}/", timeout=30) as r:
            assert r.status == 200
    finally:
        err = _stopped(p, ports)
    assert "Hosting a web-viewer" not in err      # Rerun's own URL lines are left out


def test_view_serves_several_recordings_on_the_address_bound(tmp_path):
    a = _recording(tmp_path / "a.rrd", 1e9)
    b = _recording(tmp_path / "b.rrd", 1e9)
    p, line, ports = _serve(tmp_path, "--bind", "0.0.0.0", "a.rrd", "b.rrd", env={"RUST_LOG": "info"})
    try:
        assert line.startswith("standup view: serving a.rrd, b.rrd; open "), line
        assert f"http://{socket.gethostname()}:{ports[0]}/" in line, line
        assert tcp_listeners(ports[0]) == {"0.0.0.0"} and tcp_listeners(ports[1]) == {"0.0.0.0"}
    finally:
        err = _stopped(p, ports)
    assert f'Loading "{a.name}"' in err and f'Loading "{b.name}"' in err, err     # Rerun read both


def test_view_refuses_what_it_cannot_serve(tmp_path):
    q = run("view", "nowhere.rrd", cwd=tmp_path, timeout=60)
    assert q.returncode == 2 and "standup view: nowhere.rrd: no such file" in q.stderr
    q = run("view", cwd=tmp_path, timeout=60)
    assert q.returncode == 2 and "no .rrd in runs/demo/ or runs/" in q.stderr, q.stderr
    q = run("view", "--bind", "localhost:80", cwd=tmp_path, timeout=60)
    assert q.returncode == 2 and "argument --bind: expected an IP address" in q.stderr and "'localhost:80'" in q.stderr
    _recording(tmp_path / "a.rrd", 1e9)
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
        q = subprocess.run([*STANDUP, "view", "--web-port", str(port), "a.rrd"], cwd=tmp_path, env=env,
                           capture_output=True, text=True, timeout=60)
    assert q.returncode == 2 and f"--web-port {port}: 127.0.0.1:{port} is in use" in q.stderr, q.stderr
