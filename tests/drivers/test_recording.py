"""A recorded session decodes with cantools' own CLI and replays with python-can's player."""

from __future__ import annotations

import re
import subprocess
import sys
import threading
from pathlib import Path

import can
import pytest

from standup.drivers.devices import InterfaceConfig, RobotInterface
from standup.drivers.protocol import Protocol, default_dbc_path
from standup.sim_bus.nodes import SimNodes
from standup.sim_bus.robot import SimRobot

TICKS = 30


@pytest.fixture(scope="module")
def session_log(tmp_path_factory) -> Path:
    """A candump-format log of TICKS lockstep ticks, recorded by a third node on the bus."""
    path = tmp_path_factory.mktemp("rec") / "session.log"
    channel = "recording"
    robot = SimRobot()
    nodes = SimNodes(robot, can.Bus(interface="virtual", channel=channel)).start()
    recorder = can.Bus(interface="virtual", channel=channel)
    logger = can.Logger(str(path))
    notifier = can.Notifier(recorder, [logger])
    ri = RobotInterface(can.Bus(interface="virtual", channel=channel),
                        InterfaceConfig(counts_per_rev=robot.cfg.sensors.encoder.counts_per_rev,
                                        deadline=0.05))
    for _ in range(TICKS):
        ri.tick()
        ri.send_command(1.5, -0.5, True)
    ri.tick()
    threading.Event().wait(0.1)       # let the recorder's notifier write the last frames
    notifier.stop()
    logger.stop()
    nodes.stop()
    for bus in (recorder, nodes.port, ri.port):
        bus.shutdown() if isinstance(bus, can.BusABC) else bus.close()
    return path


def test_log_decodes_with_the_cantools_cli(session_log: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "cantools", "decode", str(default_dbc_path())],
                         stdin=session_log.open(), capture_output=True, text=True, timeout=60,
                         check=True).stdout
    assert len(re.findall(r"(?m)^SYNC\(", out)) == TICKS + 1
    assert len(re.findall(r"(?m)^HIP_ENCODER\(", out)) == TICKS + 1
    assert len(re.findall(r"(?m)^INCLINOMETER\(", out)) == TICKS + 1
    cmds = re.findall(r"TORQUE_CMD\((.*?)\)", out, re.S)
    assert len(cmds) == TICKS
    assert "HipTorque: 1.5 Nm" in cmds[0] and "KneeTorque: -0.5 Nm" in cmds[0]
    assert "Pitch:" in out and "deg" in out and "DRIVER_STATUS(" in out
    assert "Unknown frame id" not in out


def test_log_replays_with_can_player(session_log: Path, udp_group) -> None:
    lines = [l for l in session_log.read_text().splitlines() if l.strip()]
    # onto a virtual bus: the player sends every frame (-v prints them)
    out = subprocess.run([sys.executable, "-m", "can.player", "-i", "virtual", "-c", "replay",
                          "--ignore-timestamps", "-v", str(session_log)],
                         capture_output=True, text=True, timeout=60, check=True).stdout
    printed = [l for l in out.splitlines() if "ID:" in l or re.search(r"\b0*182\b", l)]
    assert len(printed) >= len(lines)
    # onto udp_multicast: received here, every frame passes the protocol's checks
    group, port = udp_group
    with can.Bus(interface="udp_multicast", channel=group, port=port) as bus:
        proc = subprocess.Popen([sys.executable, "-m", "can.player", "-i", "udp_multicast",
                                 "-c", group, "--bus-kwargs", f"port={port}", "-g", "0.0005",
                                 "--ignore-timestamps", str(session_log)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        proto, got = Protocol(), []
        while len(got) < len(lines):
            msg = bus.recv(10.0)
            if msg is None:
                break
            got.append(proto.decode(msg))
        assert proc.wait(30) == 0, proc.stderr.read()
    assert len(got) == len(lines)
    assert sum(1 for f in got if type(f).__name__ == "Sync") == TICKS + 1
