"""One back-to-back suite, run over every bus backend available here, and over each physics
engine behind the simulated robot (the project's own and MuJoCo's): the controller's side of
the bus must not be able to tell them apart.

virtual and loopback: the simulated robot in a thread of this process. udp_multicast: the simulated robot in
its own process (`run_sim`), stopped with SIGTERM at the end. socketcan: on vcan0 where the
kernel has CAN, skipped (with the reason) where it has not.
"""

from __future__ import annotations

import json
import math
import signal
import socket
import subprocess
import sys
import time

import can
import pytest

from standup.drivers.bus import BusConfig, open_bus
from standup.drivers.devices import InterfaceConfig, RobotInterface
from standup.drivers.protocol import DEG, DriverFault, FrameId, NmtState, Node, TorqueCommand
from standup.sim_bus.nodes import NodesConfig, SimNodes
from standup.sim_bus.robot import SimRobot

NODES = NodesConfig(heartbeat_period=0.05, watchdog_timeout=0.02)
SIM_PROCESS = """
import json, sys
from standup.drivers.bus import BusConfig
from standup.sim_bus.nodes import NodesConfig, SimConfig, run_sim
stats = run_sim(SimConfig(nodes=NodesConfig(heartbeat_period=0.05, watchdog_timeout=0.02), physics=sys.argv[3]),
                BusConfig(interface="udp_multicast", channel=sys.argv[1], port=int(sys.argv[2])))
print(json.dumps(stats))
"""


def socketcan_missing() -> str | None:
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except (AttributeError, OSError) as e:
        return f"no kernel CAN here: socket(AF_CAN) failed ({e})"
    try:
        s.bind(("vcan0",))
    except OSError as e:
        return f"kernel CAN present but vcan0 is not up ({e})"
    finally:
        s.close()
    return None


def wait_ready(ri: RobotInterface, timeout: float = 30.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if ri.tick().complete:
            return
    raise AssertionError("the simulated robot never answered SYNC")


@pytest.fixture(scope="module", params=[(bus, engine) for engine in ("builtin", "mujoco")
                                        for bus in ("virtual", "loopback", "udp_multicast", "socketcan")],
                ids=lambda p: "-".join(p))
def backend(request, new_udp_group):
    """(RobotInterface, name) with the simulated robot serving the other end of the bus."""
    name, engine = request.param
    if engine == "mujoco":
        pytest.importorskip("mujoco")
    counts = SimRobot().cfg.sensors.encoder.counts_per_rev
    # generous: a tick waits for its frames past a VM stall or a starved robot thread (one
    # tick of 300 missed 50 ms in a full run on 2 cores); a lost frame would still show
    icfg = InterfaceConfig(counts_per_rev=counts, deadline=0.5)
    if name == "socketcan":
        reason = socketcan_missing()
        if reason:
            pytest.skip(reason)
        cfg = BusConfig(interface="socketcan", channel="vcan0")
        nodes = SimNodes(SimRobot(engine=engine), open_bus(cfg), NODES).start()
        ri = RobotInterface(open_bus(cfg), icfg)
        yield ri, name
        nodes.stop()
        nodes.port.close()
        ri.close()
    elif name in ("virtual", "loopback"):
        cfg = BusConfig(interface=name, channel=f"back-to-back-{engine}")
        nodes = SimNodes(SimRobot(engine=engine), open_bus(cfg), NODES).start()
        ri = RobotInterface(open_bus(cfg), icfg)
        yield ri, name
        nodes.stop()
        nodes.port.close()
        ri.close()
    else:
        group, port = new_udp_group()
        proc = subprocess.Popen([sys.executable, "-c", SIM_PROCESS, group, str(port), engine],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        ri = RobotInterface(open_bus(BusConfig(interface="udp_multicast", channel=group,
                                               port=port)), icfg)
        try:
            wait_ready(ri)
            yield ri, name
        finally:
            proc.send_signal(signal.SIGTERM)
            out, err = proc.communicate(timeout=10)
            ri.close()
        assert proc.returncode == 0, err           # stopped cleanly on SIGTERM
        stats = json.loads(out.strip().splitlines()[-1])
        assert stats["syncs"] > 100 and stats["commands_accepted"] > 50


def run(ri, n, tau=(0.0, 0.0)):
    out = []
    for _ in range(n):
        out.append(ri.tick())
        ri.send_command(*tau, True)
    return out


def test_every_tick_gets_each_sensor_frame_for_its_sync(backend) -> None:
    ri, _ = backend
    before = ri.stats()
    readings = run(ri, 300)
    assert all(r.complete for r in readings)
    assert [r.sync_counter for r in readings] == [(r.k % 256) for r in readings]
    after = ri.stats()
    for dev in ("hip_encoder", "knee_encoder", "inclinometer"):
        a, b = getattr(after, dev), getattr(before, dev)
        assert a.accepted - b.accepted == 300 and a.dropped == b.dropped
    # measured for every tick, within the deadline (how fast is the benchmarks' business:
    # a loaded machine answered one tick of 300 after more than 50 ms)
    assert all(0 < r.latency < ri.config.deadline for r in readings)


def test_readings_are_those_of_the_robot_lying(backend) -> None:
    ri, _ = backend
    r = run(ri, 5)[-1]
    assert 85 * DEG < r.pitch.pitch < 120 * DEG          # lying, propped up by the foot
    assert abs(r.hip.angle) < 5 * DEG and abs(r.knee.angle) < 30 * DEG   # the knee sags unpowered
    assert abs(r.pitch.pitch_rate) < 20 * DEG


def test_commands_reach_the_motors(backend) -> None:
    ri, _ = backend
    readings = run(ri, 25, (1.25, -0.75))
    d = readings[-1].driver
    assert d.valid and d.output_enabled and d.faults == DriverFault.NONE
    assert d.hip_torque == pytest.approx(1.25) and d.knee_torque == pytest.approx(-0.75)
    assert d.temperature == pytest.approx(30.0)


def test_not_commanded_joint_outputs_zero(backend) -> None:
    ri, _ = backend
    d = run(ri, 25, (math.nan, 0.5))[-1].driver
    assert d.hip_torque == 0.0 and d.knee_torque == pytest.approx(0.5)


def test_malformed_commands_never_reach_the_motors(backend) -> None:
    ri, _ = backend
    run(ri, 20, (0.5, 0.5))
    p = ri.protocol
    seen = []
    for i in range(6):
        ri.tick()
        sc, rc = ri.sync_counter, ri.driver.next_rolling_counter
        good = p.encode(TorqueCommand(20.0, 20.0, True, sc, rc))
        crc = bytearray(good.data)
        crc[-1] ^= 0xFF
        bad = [can.Message(arbitration_id=FrameId.TORQUE_CMD, data=crc, is_extended_id=False),
               can.Message(arbitration_id=FrameId.TORQUE_CMD, data=good.data[:5], is_extended_id=False),
               p.encode(TorqueCommand(30.0, 30.0, True, sc, rc)),
               p.encode(TorqueCommand(20.0, 20.0, True, (sc - 2) % 256, rc)),
               p.encode(TorqueCommand(20.0, 20.0, True, sc, (rc + 6) % 16)),
               p.encode(TorqueCommand(20.0, 20.0, True, sc, (rc - 1) % 16))][i]
        ri.port.send(bad)
        seen += [ri.tick() for _ in range(10)]     # no valid command: the watchdog may trip
        seen += run(ri, 15, (0.5, 0.5))
    statuses = [r.driver for r in seen if r.driver.valid]
    assert statuses and all(abs(d.hip_torque) <= 0.5 for d in statuses)
    assert sum(r.driver.command_rejected for r in seen if r.driver.age == 0) >= 6


def test_watchdog_zeroes_torque_when_commands_stop(backend) -> None:
    ri, _ = backend
    run(ri, 20, (1.0, 1.0))
    quiet = [ri.tick() for _ in range(40)]
    d = quiet[-1].driver
    assert d.faults & DriverFault.WATCHDOG and d.hip_torque == 0.0 and d.knee_torque == 0.0
    d = run(ri, 25, (1.0, 1.0))[-1].driver
    assert d.faults == DriverFault.NONE and d.hip_torque == pytest.approx(1.0)


def test_heartbeats_from_every_node(backend) -> None:
    ri, _ = backend
    run(ri, 120)
    for node in (Node.MOTOR_DRIVER, Node.HIP_ENCODER, Node.KNEE_ENCODER, Node.INCLINOMETER):
        hb = ri.heartbeats[node]
        assert hb.state is NmtState.OPERATIONAL and ri.k - hb.last_k <= 60
    assert ri.stats().heartbeats.dropped == 0 and ri.stats().unknown_id == 0
