"""`standup run` (simulated robot + daemon with remote and telemetry) as a real process, driven
by `standup ctl` processes; the command timeout; every ctl command has --help."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import time

import pytest
import rerun as rr
import zenoh

from standup.config import default_path
from standup.daemon.cli import build_parser
from standup.daemon.remote.client import call, client_config
from standup.daemon.remote.server import Remote, open_session
from standup.daemon.runtime.config import ZenohConfig
from standup.daemon.runtime.states import State
from tests.daemon.conftest import run_ticks
from tests.remote.conftest import STANDUP, free_port


@pytest.mark.timeout(900)
def test_standup_run_process_driven_by_ctl(tmp_path):
    port = free_port()
    text = default_path("daemon.toml").read_text()
    text = text.replace('robot = "robot.toml"', f'robot = "{default_path("robot.toml")}"')
    text = text.replace('config = "zenoh.json5"', f'config = "{default_path("zenoh.json5")}"')
    text = re.sub(r"^port = 7447", f"port = {port}", text, flags=re.M)
    text = text.replace('dir = "runs"', f'dir = "{tmp_path / "runs"}"')
    conf = tmp_path / "daemon.toml"
    conf.write_text(text)
    # its own process group, like a shell's foreground job: Ctrl-C reaches every process in it
    daemon = subprocess.Popen([*STANDUP, "run", "--config", str(conf), "--timing", "lockstep"], cwd=tmp_path,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)

    def ctl(*args):
        """The endpoint and robot id come from the daemon's config."""
        p = subprocess.run([*STANDUP, "ctl", *args, "--config", str(conf), "--json"], capture_output=True,
                           text=True, timeout=60)
        return p.returncode, [json.loads(line) for line in p.stdout.splitlines()]

    try:
        # until the daemon answers IDLE, however long a busy host takes (a hang is the test's
        # own timeout's to catch): only a daemon that died fails here
        while True:
            code, out = ctl("status", "--timeout", "1")
            if code == 0 and out[0]["status"]["state"] == "IDLE":
                break
            assert daemon.poll() is None, daemon.stdout.read()
            time.sleep(0.2)
        assert ctl("arm")[1][0]["state"] == "ARMED"
        code, lines = ctl("watch", "--count", "5")
        assert code == 0 and len(lines) == 5 and all(m["state"] == "ARMED" for m in lines)
        people = subprocess.run([*STANDUP, "ctl", "status", "--config", str(conf)], capture_output=True,
                                text=True, timeout=60)
        assert people.returncode == 0 and "ARMED" in people.stdout and "telemetry" in people.stdout
        code, out = ctl("estop")
        assert code == 0 and out[0]["estop"] == "latched"
    finally:
        # Ctrl-C in a terminal: SIGINT to the group, the Rerun writer process included. The
        # writer waits for the daemon to end the recording, so nothing queued is lost.
        os.killpg(daemon.pid, signal.SIGINT)
        try:
            log = daemon.communicate(timeout=180)[0]
        except subprocess.TimeoutExpired:
            os.killpg(daemon.pid, signal.SIGKILL)      # the writer too: nothing left behind
            raise
    assert daemon.returncode == 0, log
    assert "FAULT" in log and "SHUTDOWN" in log
    [rrd] = list((tmp_path / "runs").glob("standup-*.rrd"))
    rows = {}
    for chunk in rr.chunk.RrdReader(str(rrd)).stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    assert rows["/state/hip"] > 100 and rows["/robot/joints/knee"] == rows["/state/hip"]
    assert rows["/events/state"] >= 4                # ... -> FAULT -> SHUTDOWN, after the signal
    writer = int(re.search(r"writer pid (\d+)", log).group(1))
    with pytest.raises(ProcessLookupError):          # the writer has gone with the daemon
        os.kill(writer, 0)


def test_a_command_the_control_thread_does_not_take_is_withdrawn(hil):
    port = free_port()
    spine, _ = hil(robot_id="w", zenoh=ZenohConfig(port=port, command_timeout=0.2))
    run_ticks(spine, 5)
    assert spine.sm.state is State.IDLE
    remote = Remote(spine, open_session(spine.cfg.zenoh, default_path("daemon.toml").parent))
    client = zenoh.open(client_config([f"tcp/127.0.0.1:{port}"]))
    try:
        r = call(client, "w", "arm")                  # nobody ticks the spine: nothing takes it
        assert r["ok"] is False and "withdrawn" in r["error"]
        run_ticks(spine, 5)                          # the loop comes back: the withdrawn arm never runs
        assert spine.sm.state is State.IDLE
        assert call(client, "w", "status")["status"]["remote"]["refused"] == 1
    finally:
        client.close()
        remote.close()


CTL_COMMANDS = ["status", "start", "stop", "arm", "disarm", "estop", "reset", "controller", "load", "save",
                "params", "calibrate", "watch", "send"]


@pytest.mark.parametrize("cmd", CTL_COMMANDS)
def test_ctl_commands_have_help(cmd, capsys):
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args(["ctl", cmd, "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: standup ctl {cmd}") and "--json" in out


def test_status_wait_with_no_daemon_asks_again_then_says_so_once():
    """`status --wait` (the README's two-process example) with nothing listening: the
    connection is tried until the wait is over, and the missing daemon reported once."""
    port = free_port()
    p = subprocess.run([*STANDUP, "ctl", "status", "--wait", "1.5", "--connect", f"tcp/127.0.0.1:{port}"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 3 and p.stdout == ""
    [line] = p.stderr.splitlines()
    assert line.startswith(f"standup ctl status: cannot connect to tcp/127.0.0.1:{port}"), p.stderr


def test_a_port_in_use_stops_start_up_with_a_clear_error(tmp_path):
    port = free_port()
    text = default_path("daemon.toml").read_text()
    text = text.replace('robot = "robot.toml"', f'robot = "{default_path("robot.toml")}"')
    text = text.replace('config = "zenoh.json5"', f'config = "{default_path("zenoh.json5")}"')
    conf = tmp_path / "daemon.toml"
    conf.write_text(re.sub(r"^port = 7447", f"port = {port}", text, flags=re.M))
    first = open_session(ZenohConfig(port=port), default_path("daemon.toml").parent)
    try:
        p = subprocess.run([*STANDUP, "run", "--config", str(conf), "--timing", "lockstep"], cwd=tmp_path,
                           capture_output=True, text=True, timeout=60)
    finally:
        first.close()
    assert p.returncode == 2 and f"cannot open the Zenoh session on port {port}" in p.stderr, p.stderr


def test_a_viewer_port_in_use_stops_start_up_naming_file_and_key(tmp_path):
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    port = taken.getsockname()[1]
    text = default_path("daemon.toml").read_text()
    text = text.replace('robot = "robot.toml"', f'robot = "{default_path("robot.toml")}"')
    text = text.replace("enabled = true                  # serve the remote",
                        "enabled = false                 # serve the remote")
    text = re.sub(r"^serve_port = 0", f"serve_port = {port}", text, flags=re.M)
    text = text.replace('dir = "runs"', f'dir = "{tmp_path / "runs"}"')
    conf = tmp_path / "daemon.toml"
    conf.write_text(text)
    try:
        p = subprocess.run([*STANDUP, "run", "--config", str(conf), "--timing", "lockstep"], cwd=tmp_path,
                           capture_output=True, text=True, timeout=60)
    finally:
        taken.close()
    assert p.returncode == 2, p.stderr
    assert str(conf) in p.stderr and "telemetry.serve_port" in p.stderr and f"127.0.0.1:{port}" in p.stderr, p.stderr
    assert "INIT" not in p.stderr                    # stopped before the bus and the loop


def test_a_start_up_that_fails_at_the_writer_leaves_nothing_behind(tmp_path):
    # In process: the Zenoh session was open when the writer refused its port; both are gone
    # after the error (the same port opens again, no writer process is left).
    import dataclasses

    from standup.config.loader import ConfigError
    from standup.daemon.remote.server import Services
    from standup.daemon.runtime.config import load_daemon_config

    cfg, path = load_daemon_config(None)
    zport = free_port()
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    cfg = dataclasses.replace(cfg, zenoh=dataclasses.replace(cfg.zenoh, port=zport),
                              telemetry=dataclasses.replace(cfg.telemetry, dir=str(tmp_path),
                                                            serve_port=taken.getsockname()[1]))
    try:
        with pytest.raises(ConfigError, match="telemetry.serve_port"):
            Services(cfg, path.parent)
    finally:
        taken.close()
    assert writer_children() == []
    open_session(ZenohConfig(port=zport), path.parent).close()


def writer_children() -> list[int]:
    """Pids of this process's children that are Rerun writers (from /proc)."""
    found = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            with open(f"/proc/{d}/cmdline", "rb") as f:
                cmd = f.read()
        except OSError:
            continue                                  # gone meanwhile
        if ppid == os.getpid() and b"telemetry_writer" in cmd:
            found.append(int(d))
    return found
