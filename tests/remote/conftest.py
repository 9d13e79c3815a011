"""Fixtures for remote tests: a daemon (lockstep spine + simulated robot on a virtual bus, with
the Zenoh remote and Rerun telemetry attached, ticking in a thread of this process) served on a
unique loopback port, and `ctl(...)`: `standup ctl --json` run as another process."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from standup.config import default_path
from standup.daemon.remote.server import Services
from standup.daemon.runtime.config import LearningConfig, TelemetryConfig, ZenohConfig
from standup.daemon.runtime.loop import Spine
from standup.drivers.bus import BusConfig, open_bus
from standup.drivers.listener import CommandLog
from standup.sim_bus.nodes import SimNodes
from tests.daemon.conftest import hil  # noqa: F401  (the fixture, re-exported for these tests)

STANDUP = [sys.executable, "-m", "standup.daemon.cli"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class BusLog(CommandLog):
    """Every TORQUE_CMD on the hil bus with the tick it answers: what actually went to the
    motors (commands[i][0] is the tick)."""

    def __init__(self, channel: str) -> None:
        super().__init__(open_bus(BusConfig(interface="loopback", channel=channel)))

    def close(self) -> None:
        super().close()
        # every command answered the SYNC just before it (one daemon, one bus, no loss)
        assert self.misnumbered == 0, f"{self.misnumbered} commands answered another tick"


@dataclass
class Served:
    spine: Spine
    sim: SimNodes
    services: Services
    port: int
    robot_id: str
    bus: BusLog
    rrd: Path
    stop: threading.Event = field(default_factory=threading.Event)
    thread: threading.Thread | None = None
    closed: bool = False

    def close(self) -> None:
        """Stop the loop, then the remote and telemetry (the .rrd is complete after this)."""
        if self.closed:
            return
        self.closed = True
        self.stop.set()
        self.thread.join(10.0)
        self.services.close()
        self.bus.close()

    def wait(self, pred, timeout: float = 10.0) -> None:
        t_end = time.monotonic() + timeout
        while not pred():
            assert time.monotonic() < t_end, "timed out waiting for the daemon"
            time.sleep(0.005)


@pytest.fixture
def served(hil, tmp_path):  # noqa: F811
    """factory(zenoh_config=None, telemetry=True, **daemon_cfg_changes) -> Served."""
    made: list[Served] = []
    # The lockstep loop ticks flat out on its thread and lets the GIL go only when the
    # interpreter makes it: at the default 5 ms switch interval every Zenoh callback in this
    # process (a query, a reply, a sample) waits up to 5 ms for it. At 0.5 ms they run between
    # a few ticks; what runs, and in which order on each thread, is the same.
    interval = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)

    def factory(zenoh_config: Path | None = None, telemetry: bool = True, **changes) -> Served:
        port = free_port()
        robot_id = f"t{port}"
        zc = ZenohConfig(port=port, config=str(zenoh_config or default_path("zenoh.json5")))
        rrd = tmp_path / f"{robot_id}.rrd"
        changes.setdefault("learning", LearningConfig(weights_dir=str(tmp_path / "weights"),
                                                      sessions_dir=str(tmp_path / "sessions")))
        spine, sim = hil(robot_id=robot_id, zenoh=zc, telemetry=TelemetryConfig(enabled=telemetry, every=1), **changes)
        bus = BusLog(spine.iface.port.bus.channel_info.split()[-1])
        services = Services(spine.cfg, Path(default_path("daemon.toml")).parent, telemetry_path=rrd)
        services.attach(spine)
        s = Served(spine, sim, services, port, robot_id, bus, rrd)
        s.thread = threading.Thread(target=spine.run, args=(s.stop,), daemon=True)
        s.thread.start()
        made.append(s)
        s.wait(lambda: spine.ready)
        return s

    yield factory
    for s in made:
        s.close()
    sys.setswitchinterval(interval)


def ctl(served: Served, *args: str, user: str | None = None, password_file: Path | None = None,
        timeout: float = 5.0) -> tuple[int, dict]:
    """`standup ctl <args> --json` in another process against `served`; (exit code, reply)."""
    cmd = [*STANDUP, "ctl", *args, "--json", "--connect", f"tcp/127.0.0.1:{served.port}",
           "--robot-id", served.robot_id, "--timeout", str(timeout)]
    if user:
        cmd += ["--user", user, "--password-file", str(password_file)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert p.stdout.strip(), p.stderr
    return p.returncode, json.loads(p.stdout.strip().splitlines()[-1])
