"""`standup daemon` and `standup sim` as real processes on a udp_multicast bus: real signals,
a real NOTIFY_SOCKET, a third bus listener in this process recording what the daemon sends.

Each test gets its own multicast group and a temporary copy of the bundled configs, so runs
never hear each other; every child process is killed at the end whatever happens.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import can
import pytest
import rerun as rr

from standup.drivers.listener import CommandLog
from tests.drivers.conftest import unique_group
from tests.remote.conftest import free_port

CONFIG = Path(__file__).resolve().parents[2] / "config"
EXE = Path(sys.executable).with_name("standup")
STANDUP = [str(EXE)] if EXE.exists() else [sys.executable, "-m", "standup.daemon.cli"]
HOLD = {"initial": "pd_hold", "hold_hip_deg": -60.0, "hold_knee_deg": 20.0, "arm_on_start": True}


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    return repr(v)


def edit_toml(path: Path, changes: dict[str, dict[str, object]]) -> None:
    """Set `key = value` in `[section]` of a TOML file in place, keeping its comments. A key
    that is not already in the section is appended to it (use that for bad keys)."""
    lines = path.read_text().splitlines()
    out, section, todo = [], "", {s: dict(kv) for s, kv in changes.items()}

    def flush(sec):
        for k, v in todo.pop(sec, {}).items():
            out.append(f"{k} = {toml_value(v)}")

    for line in lines:
        m = re.match(r"\s*\[([^\]]+)\]", line)
        if m:
            flush(section)
            section = m.group(1).strip()
        else:
            m = re.match(r"\s*([A-Za-z0-9_]+)\s*=\s*([^#]*?)(\s*#.*)?$", line)
            if m and m.group(1) in todo.get(section, {}):
                v = todo[section].pop(m.group(1))
                line = f"{m.group(1)} = {toml_value(v)}{m.group(3) or ''}"
        out.append(line)
    flush(section)
    assert not todo, f"sections not in {path}: {sorted(todo)}"
    path.write_text("\n".join(out) + "\n")


@dataclass
class Setup:
    dir: Path
    group: str
    port: int
    daemon_toml: Path
    sim_toml: Path


def make_setup(tmp_path: Path, daemon: dict | None = None, sim: dict | None = None) -> Setup:
    """Copies of daemon.toml, sim.toml, robot.toml and robot.urdf on a fresh multicast group:
    the daemon in lockstep, holding a posture far from lying (non-zero torques), armed at once."""
    group, port = unique_group()
    for name in ("daemon.toml", "sim.toml", "robot.toml", "robot.urdf", *(f.name for f in CONFIG.glob("*.json5"))):
        shutil.copy(CONFIG / name, tmp_path / name)
    bus = {"interface": "udp_multicast", "channel": group, "port": port}
    d = {"bus": bus, "loop": {"timing": "lockstep", "ready_timeout": 20.0}, "controller": HOLD,
         "systemd": {"status_period": 0.1}}
    # These tests are about the loop, signals and systemd: no remote interface (a fixed port)
    # and no recordings, where the config has them.
    text = (tmp_path / "daemon.toml").read_text()
    for section in ("zenoh", "telemetry"):
        if f"[{section}]" in text:
            d[section] = {"enabled": False}
    for sec, kv in (daemon or {}).items():
        d[sec] = {**d.get(sec, {}), **kv}
    edit_toml(tmp_path / "daemon.toml", d)
    edit_toml(tmp_path / "sim.toml", {"bus": bus, **(sim or {})})
    return Setup(tmp_path, group, port, tmp_path / "daemon.toml", tmp_path / "sim.toml")


class Children:
    """Child processes of one test; `close()` kills whatever is still running."""

    def __init__(self, dir: Path) -> None:
        self.dir = dir
        self.procs: list[subprocess.Popen] = []

    def start(self, name: str, *args: str, env: dict[str, str] | None = None) -> subprocess.Popen:
        out = open(self.dir / f"{name}.out", "w")
        err = open(self.dir / f"{name}.err", "w")
        full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        for k in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"):
            if env is None or k not in env:
                full_env.pop(k, None)
        p = subprocess.Popen([*STANDUP, *args], stdout=out, stderr=err, env=full_env,
                             start_new_session=True)
        p.name, p.err_path = name, self.dir / f"{name}.err"
        out.close()
        err.close()
        self.procs.append(p)
        return p

    def sim(self, s: Setup) -> subprocess.Popen:
        return self.start("sim", "sim", "--config", str(s.sim_toml))

    def daemon(self, s: Setup, env: dict[str, str] | None = None) -> subprocess.Popen:
        return self.start("daemon", "daemon", "--config", str(s.daemon_toml), env=env)

    @staticmethod
    def stderr(p: subprocess.Popen) -> str:
        return p.err_path.read_text()

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                try:
                    os.kill(p.pid, signal.SIGCONT)
                    p.kill()
                except ProcessLookupError:
                    pass
                p.wait(5)


@pytest.fixture
def children(tmp_path):
    c = Children(tmp_path)
    try:
        yield c
    finally:
        c.close()


class Listener(CommandLog):
    """A third node on the group: records every TORQUE_CMD (decoded) and counts SYNCs."""

    def __init__(self, group: str, port: int) -> None:
        super().__init__(can.Bus(interface="udp_multicast", channel=group, port=port, fd=False))

    def wait_for(self, pred, timeout: float, what: str) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if pred(self):
                return
            time.sleep(0.02)
        raise AssertionError(f"timed out after {timeout} s waiting for {what}")

    def driving(self) -> bool:
        return any(c.enable and (c.hip != 0.0 or c.knee != 0.0) for c in self.commands[-50:])


@pytest.fixture
def listen():
    made = []

    def factory(s: Setup) -> Listener:
        lst = Listener(s.group, s.port)
        made.append(lst)
        return lst

    yield factory
    for lst in made:
        lst.close()


def wait_exit(p: subprocess.Popen, timeout: float = 10.0) -> int:
    try:
        return p.wait(timeout)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"{p.name} did not exit within {timeout} s") from None


def wait_log(children: Children, p: subprocess.Popen, pattern: str, timeout: float, after: int = 0) -> int:
    """Wait for `pattern` in p's stderr past offset `after`; returns the offset after the match."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        text = children.stderr(p)
        m = re.search(pattern, text[after:])
        if m:
            return after + m.end()
        if p.poll() is not None:
            break
        time.sleep(0.05)
    raise AssertionError(f"{pattern!r} not in {p.name}'s log:\n{children.stderr(p)}")


# ---------------------------------------------------------------------------------- signals

@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_stop_signal_leaves_zero_torque_on_the_bus_and_exits_0(tmp_path, children, listen, sig):
    s = make_setup(tmp_path)
    lst = listen(s)
    sim = children.sim(s)
    daemon = children.daemon(s)
    lst.wait_for(Listener.driving, 15.0, "the daemon driving the motors (non-zero torque, enabled)")
    time.sleep(0.2)
    driving = sum(c.enable and (c.hip, c.knee) != (0.0, 0.0) for c in lst.commands)
    os.kill(daemon.pid, sig)
    assert wait_exit(daemon) == 0, children.stderr(daemon)
    # the last frames reach the listener, however far behind a busy host has left its thread
    # (a hang bound only: a daemon that never sent them fails here)
    def stopped(lst: Listener) -> bool:
        return len(lst.commands) >= 3 and all(c.hip == 0.0 and c.knee == 0.0 and c.enable is False
                                              for c in lst.commands[-3:])
    lst.wait_for(stopped, 120.0, "zero torque, disabled, as the daemon's last three commands")
    assert driving > 100 and lst.bad == 0
    assert "SHUTDOWN at tick" in children.stderr(daemon) and sig.name in children.stderr(daemon)
    sim.send_signal(signal.SIGTERM)
    assert wait_exit(sim) == 0


def test_channel_and_port_flags_put_both_processes_on_another_group(tmp_path, children, listen):
    """--interface/--channel/--port override the configs' [bus] for `standup sim` and
    `standup daemon` alike: on the flags' group and port the daemon drives the robot."""
    s = make_setup(tmp_path)
    group, port = unique_group()
    flags = ("--interface", "udp_multicast", "--channel", group, "--port", str(port))
    lst = listen(Setup(s.dir, group, port, s.daemon_toml, s.sim_toml))
    sim = children.start("sim", "sim", "--config", str(s.sim_toml), *flags)
    daemon = children.start("daemon", "daemon", "--config", str(s.daemon_toml), *flags)
    lst.wait_for(Listener.driving, 30.0, "the daemon driving the motors on the flags' group and port")
    assert f"serving udp_multicast:{group} port {port}" in (tmp_path / "sim.out").read_text()
    for p in (daemon, sim):
        p.send_signal(signal.SIGTERM)
        assert wait_exit(p) == 0, children.stderr(p)


def test_sigterm_ends_a_long_lockstep_wait_and_names_the_recording_it_closes(tmp_path, children):
    """No robot on the bus and a lockstep deadline of 60 s: each tick would sit out the whole
    minute waiting for frames; the stop ends the wait, the recording is closed and named."""
    rec = tmp_path / "rec"
    s = make_setup(tmp_path, daemon={"loop": {"lockstep_deadline": 60.0, "ready_timeout": 60.0},
                                     "telemetry": {"enabled": True, "dir": str(rec)}})
    daemon = children.daemon(s)
    wait_log(children, daemon, r"telemetry: \S+\.rrd", 60.0)
    time.sleep(0.2)                          # into the first tick's wait
    daemon.send_signal(signal.SIGTERM)
    assert wait_exit(daemon, 30.0) == 0, children.stderr(daemon)
    [path] = rec.glob("*.rrd")
    err = children.stderr(daemon)
    assert f"closing the recording {path}" in err and f"recording {path} closed (0 rows)" in err, err
    assert list(rr.chunk.RrdReader(str(path)).stream())      # a complete file Rerun reads


def test_run_says_what_comes_next_and_sigterm_closes_its_recording(tmp_path, children):
    """`standup run` tells, once the robot answers, the commands that come next; the first
    of them, run as printed, arms the daemon; SIGTERM names the recording it closes."""
    rec = tmp_path / "rec"
    port = free_port()
    s = make_setup(tmp_path, daemon={"controller": {"arm_on_start": False},
                                     "zenoh": {"enabled": True, "port": port},
                                     "telemetry": {"enabled": True, "dir": str(rec)},
                                     "learning": {"sessions_dir": str(tmp_path / "sessions"),
                                                  "weights_dir": str(tmp_path / "weights")}})
    run = children.start("run", "run", "--config", str(s.daemon_toml))
    out = tmp_path / "run.out"
    end = time.monotonic() + 60.0
    while "Next" not in out.read_text():
        assert run.poll() is None and time.monotonic() < end, children.stderr(run)
        time.sleep(0.05)
    [line] = [x for x in out.read_text().splitlines() if "Next" in x]
    assert "the daemon is IDLE" in line and "standup ctl start --learning" in line, line
    arm = re.search(r"`standup (ctl arm[^`]*)`", line).group(1).split()
    assert arm == ["ctl", "arm", "--config", str(s.daemon_toml)], line
    p = subprocess.run([*STANDUP, *arm, "--json"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and json.loads(p.stdout)["state"] == "ARMED", p.stdout + p.stderr
    wait_log(children, run, r"IDLE -> ARMED", 30.0)
    run.send_signal(signal.SIGTERM)
    assert wait_exit(run, 30.0) == 0, children.stderr(run)
    [path] = rec.glob("*.rrd")
    err = children.stderr(run)
    assert f"closing the recording {path}" in err, err
    rows = int(re.search(rf"recording {re.escape(str(path))} closed \((\d+) rows\)", err).group(1))
    assert rows > 0 and sum(c.num_rows for c in rr.chunk.RrdReader(str(path)).stream()) >= rows


# ---------------------------------------------------------------------------------- sd_notify

class NotifySocket:
    """What systemd would be: an AF_UNIX datagram socket, each message with its arrival time."""

    def __init__(self) -> None:
        self.dir = tempfile.mkdtemp(prefix="standup-notify-")      # short: sun_path is 108 bytes
        self.path = os.path.join(self.dir, "notify.sock")
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(self.path)
        self.sock.settimeout(0.05)
        self.messages: list[tuple[float, list[str]]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except socket.timeout:
                continue
            except OSError:
                return
            self.messages.append((time.monotonic(), data.decode().split("\n")))

    def times(self, field: str, t0: float = 0.0, t1: float = float("inf")) -> list[float]:
        return [t for t, fields in list(self.messages) if field in fields and t0 <= t < t1]

    def statuses(self, t0: float = 0.0) -> list[str]:
        return [f[7:] for t, fields in list(self.messages) if t >= t0 for f in fields if f.startswith("STATUS=")]

    def wait_for(self, pred, timeout: float, what: str):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            got = pred()
            if got:
                return got
            time.sleep(0.01)
        raise AssertionError(f"timed out after {timeout} s waiting for {what}; got {self.messages[-5:]}")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()
        shutil.rmtree(self.dir, ignore_errors=True)


@pytest.fixture
def notify_socket():
    ns = NotifySocket()
    try:
        yield ns
    finally:
        ns.close()


def test_notify_ready_watchdog_status_and_stopping(tmp_path, children, listen, notify_socket):
    ns = notify_socket
    # a short lockstep wait: here a robot that goes silent is to trip within a second
    s = make_setup(tmp_path, daemon={"loop": {"lockstep_deadline": 0.05}})
    lst = listen(s)
    env = {"NOTIFY_SOCKET": ns.path, "WATCHDOG_USEC": "200000"}       # WATCHDOG=1 every 0.1 s
    daemon = children.daemon(s, env=env)

    # The loop runs (SYNC on the bus) but no robot answers yet: no READY, no WATCHDOG.
    lst.wait_for(lambda l: l.syncs >= 5, 15.0, "the daemon's SYNC")
    time.sleep(0.3)
    assert ns.messages == []
    t_sim = time.monotonic()
    sim = children.sim(s)
    t_ready = ns.wait_for(lambda: ns.times("READY=1"), 15.0, "READY=1")[0]
    assert t_ready > t_sim and len(ns.times("READY=1")) == 1

    # Healthy: WATCHDOG=1 every 0.1 s of wall time, STATUS= lines with the state.
    time.sleep(0.3)
    t0 = time.monotonic()
    time.sleep(1.0)
    n = len(ns.times("WATCHDOG=1", t0, t0 + 1.0))
    assert 6 <= n <= 13, n
    assert any(st.startswith("ARMED controller=pd_hold") for st in ns.statuses(t0))

    # The robot goes silent (its process stopped): the loop keeps ticking, but WATCHDOG=1 stops
    # and the stale sensors trip FAULT, which the STATUS lines say.
    os.kill(sim.pid, signal.SIGSTOP)
    t_stop = time.monotonic()
    syncs = lst.syncs
    time.sleep(0.3)
    t1 = time.monotonic()
    time.sleep(0.6)
    assert ns.times("WATCHDOG=1", t1, t1 + 0.6) == []
    assert daemon.poll() is None and lst.syncs > syncs + 5          # still ticking
    faults = [st for st in ns.statuses(t_stop) if st.startswith("FAULT")]
    assert faults and "stale" in faults[-1], ns.statuses(t_stop)
    os.kill(sim.pid, signal.SIGCONT)
    t_cont = time.monotonic()
    ns.wait_for(lambda: ns.times("WATCHDOG=1", t_cont), 5.0, "WATCHDOG=1 once the robot answers again")

    # A stalled loop (the daemon itself stopped) sends nothing, then resumes.
    os.kill(daemon.pid, signal.SIGSTOP)
    t_stall = time.monotonic()
    time.sleep(0.5)
    os.kill(daemon.pid, signal.SIGCONT)
    t_resume = time.monotonic()
    assert ns.times("WATCHDOG=1", t_stall + 0.05, t_resume) == []
    ns.wait_for(lambda: ns.times("WATCHDOG=1", t_resume), 5.0, "WATCHDOG=1 after the stall")

    # SIGTERM: STOPPING=1 with the reason, exit 0.
    t_term = time.monotonic()
    daemon.send_signal(signal.SIGTERM)
    assert wait_exit(daemon) == 0, children.stderr(daemon)
    stopping = ns.wait_for(lambda: [f for t, f in ns.messages if t >= t_term and "STOPPING=1" in f],
                           2.0, "STOPPING=1")
    assert any("SIGTERM" in x for x in stopping[-1])
    sim.send_signal(signal.SIGTERM)
    assert wait_exit(sim) == 0


# ---------------------------------------------------------------------------------- SIGHUP

def test_sighup_reloads_safety_and_controller_and_refuses_a_bad_file(tmp_path, children, listen):
    s = make_setup(tmp_path)
    lst = listen(s)
    sim = children.sim(s)
    daemon = children.daemon(s)
    lst.wait_for(Listener.driving, 15.0, "the daemon driving the motors")
    time.sleep(0.3)
    before = max(max(abs(c.hip), abs(c.knee)) for c in lst.commands[-200:])
    assert before > 1.0                        # the hold needs more than the new limit

    edit_toml(s.daemon_toml, {"safety": {"torque_limit": 0.5}})
    os.kill(daemon.pid, signal.SIGHUP)
    pos = wait_log(children, daemon, r"reloaded \[safety\] and \[controller\]", 10.0)
    time.sleep(0.3)
    k = len(lst.commands)
    time.sleep(0.3)
    after = lst.commands[k:]
    assert len(after) > 50 and all(c.enable for c in after)
    assert max(max(abs(c.hip), abs(c.knee)) for c in after) <= 0.5 + 1e-9

    # A bad value: refused with file and key, the running settings (0.5 N m) kept, still running.
    edit_toml(s.daemon_toml, {"safety": {"torque_limit": 99.0}})
    os.kill(daemon.pid, signal.SIGHUP)
    wait_log(children, daemon, r"reload refused.*safety\.torque_limit", 10.0, after=pos)
    assert str(s.daemon_toml) in children.stderr(daemon)
    time.sleep(0.3)
    k = len(lst.commands)
    time.sleep(0.3)
    after = lst.commands[k:]
    assert daemon.poll() is None and len(after) > 50 and all(c.enable for c in after)
    assert max(max(abs(c.hip), abs(c.knee)) for c in after) <= 0.5 + 1e-9

    # A changed [controller] switches the running controller: zero torque, motors still enabled.
    edit_toml(s.daemon_toml, {"safety": {"torque_limit": 0.5}, "controller": {"initial": "zero"}})
    os.kill(daemon.pid, signal.SIGHUP)
    wait_log(children, daemon, r"controller pd_hold -> zero", 10.0, after=pos)
    time.sleep(0.3)
    k = len(lst.commands)
    time.sleep(0.3)
    after = lst.commands[k:]
    assert len(after) > 50 and all(c.enable and (c.hip, c.knee) == (0.0, 0.0) for c in after)

    daemon.send_signal(signal.SIGTERM)
    assert wait_exit(daemon) == 0
    sim.send_signal(signal.SIGTERM)
    assert wait_exit(sim) == 0


# ---------------------------------------------------------------------------------- bad config

@pytest.mark.parametrize("case", ["unknown key", "out of range", "bad choice", "missing file"])
def test_bad_config_stops_start_up_naming_file_and_key_before_the_bus(tmp_path, children, listen, case):
    s = make_setup(tmp_path)
    path, key, args = s.daemon_toml, None, []
    if case == "unknown key":
        edit_toml(path, {"loop": {"tick_rate_hz": 1000}})
        key = "loop.tick_rate_hz"
    elif case == "out of range":
        edit_toml(path, {"safety": {"torque_limit": 30.0}})
        key = "safety.torque_limit"
    elif case == "bad choice":
        edit_toml(path, {"controller": {"initial": "stand_up"}})
        key = "controller.initial"
    else:
        path = tmp_path / "absent.toml"
        args = ["--interface", "udp_multicast", "--channel", s.group]
    lst = listen(s)
    p = children.start("daemon", "daemon", "--config", str(path), *args)
    code = wait_exit(p, 20.0)
    time.sleep(0.2)
    err = children.stderr(p)
    assert code == 2, err
    assert str(path) in err
    if key is not None:
        assert "bad config" in err and f": {key}: " in err
    else:
        assert f"standup daemon: config file not found: {path}" in err
    assert lst.syncs == 0 and lst.commands == []        # no bus was opened: nothing was sent


def test_in_lockstep_a_stalled_robot_process_is_waited_for_not_tripped(tmp_path, children, listen):
    """The host, not the robot, is slow: SIGSTOP the simulated robot's process for 200 ms and
    500 ms (ten 50-ms waits), mid-run; in lockstep the daemon waits and never faults."""
    s = make_setup(tmp_path)
    lst = listen(s)
    sim = children.sim(s)
    d = children.daemon(s)
    lst.wait_for(lambda l: l.driving(), 30.0, "the daemon driving the robot")
    for stall in (0.2, 0.5, 0.5):
        os.kill(sim.pid, signal.SIGSTOP)
        time.sleep(stall)
        os.kill(sim.pid, signal.SIGCONT)
        n = len(lst.commands)
        lst.wait_for(lambda l, n=n: len(l.commands) > n + 300, 30.0, "ticks after the stall")
    assert lst.driving() and d.poll() is None and sim.poll() is None
    assert "FAULT" not in children.stderr(d), children.stderr(d)[-2000:]


def _fifo_permitted() -> bool:
    """Whether this host lets a process take SCHED_FIFO (a child tries, this process stays as it is)."""
    code = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))"
    return subprocess.run([sys.executable, "-c", code], capture_output=True).returncode == 0


@pytest.mark.parametrize("priority", [None, 0, 7])
def test_standup_sim_answers_under_sched_fifo_as_its_config_says(tmp_path, children, priority):
    """sim.toml's [realtime] sched_fifo_priority (10 when the file says nothing, 0 off): the
    simulated nodes run under SCHED_FIFO at it where the host permits, and say so otherwise."""
    s = make_setup(tmp_path)
    text = s.sim_toml.read_text()
    start = text.index("[realtime]")
    end = text.find("\n[", start + 1)
    text = text[:start] + (text[end + 1:] if end >= 0 else "")      # no [realtime] table: the default
    if priority is not None:
        text += f"\n[realtime]\nsched_fifo_priority = {priority}\n"
    s.sim_toml.write_text(text)
    sim = children.sim(s)
    end = time.monotonic() + 30.0
    while "serving" not in (tmp_path / "sim.out").read_text():
        assert sim.poll() is None and time.monotonic() < end, children.stderr(sim)
        time.sleep(0.05)
    want = 10 if priority is None else priority
    policy, param = os.sched_getscheduler(sim.pid), os.sched_getparam(sim.pid).sched_priority
    if want == 0:
        assert (policy, param) == (os.SCHED_OTHER, 0)
    elif _fifo_permitted():
        assert (policy, param) == (os.SCHED_FIFO, want)
    else:
        assert policy == os.SCHED_OTHER and f"SCHED_FIFO {want}" in children.stderr(sim)
