"""The simulated robot on the controller's own thread (RobotInterface(local=nodes)): `advance()`
moves the robot and prepares the frames before each SYNC, `pump()` answers it. What reaches the
controller and the motors is the same, frame for frame, as when the nodes do all of it at SYNC:
with faults, latency lines, heartbeats, SYNCs the bus refused, a fault injected between two
ticks and a controller restart; and a rig reset between the prepared frames and their SYNC
takes no rolling counter with it."""

from __future__ import annotations

import itertools

import can
import numpy as np
import pytest

from standup.drivers.bus import BusConfig, open_bus
from standup.drivers.devices import InterfaceConfig, RobotInterface
from standup.drivers.loopback import LoopbackBus
from standup.drivers.protocol import FrameId
from standup.sim_bus.faults import DeviceFaults
from standup.sim_bus.nodes import NodesConfig, SimNodes
from standup.sim_bus.robot import SimRobot

_n = itertools.count()
LATENT = NodesConfig(sensor_latency_ticks=1, command_latency_ticks=1, seed=4, heartbeat_period=0.25)
NOISY = NodesConfig(sensor_latency_ticks=1, command_latency_ticks=1, seed=4, heartbeat_period=0.25,
                    faults={"hip_encoder": DeviceFaults(drop=0.05, duplicate=0.05),
                            "inclinometer": DeviceFaults(corrupt=0.05)})
REFUSED = {50, 51, 120}          # the controller's bus refuses these SYNCs (a send error)


class RefusingBus(LoopbackBus):
    """The controller's side of a loopback bus that refuses the n-th SYNCs in `REFUSED`."""

    def __init__(self, channel: str) -> None:
        super().__init__(channel)
        self.syncs = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.arbitration_id == FrameId.SYNC:
            self.syncs += 1
            if self.syncs - 1 in REFUSED:
                raise can.CanOperationError("refused (test)")
        super().send(msg, timeout)


class AtSync:
    """The same nodes doing everything when the SYNC arrives: nothing prepared before it."""

    def __init__(self, nodes: SimNodes) -> None:
        self.nodes = nodes

    def advance(self) -> int:
        return self.nodes.pump()

    def pump(self) -> int:
        return self.nodes.pump()


def drive(cfg: NodesConfig, at_sync: bool, n: int = 400, restart_at: int | None = None,
          refuse: bool = False, inject_at: int | None = None):
    """Random torques through a loopback bus in lockstep; per tick what the controller read
    (counts, pitch, validity), and what the motors applied."""
    bus = BusConfig(interface="loopback", channel=f"local-{next(_n)}")
    robot = SimRobot(seed=6)
    nodes = SimNodes(robot, open_bus(bus), cfg)
    local = AtSync(nodes) if at_sync else nodes
    cpr = robot.cfg.sensors.encoder.counts_per_rev

    def interface() -> RobotInterface:
        port = RefusingBus(bus.channel) if refuse else open_bus(bus)
        # both ways the nodes answer on this thread before the interface reads: nothing comes
        # while it waits, so no wait for stragglers (a lost frame would cost the whole deadline)
        return RobotInterface(port, InterfaceConfig(counts_per_rev=cpr, deadline=0.05, straggle=0.0), local=local)

    iface = interface()
    torques = np.random.default_rng(7).uniform(-6.0, 6.0, size=(n, 2))
    seen, applied = [], []
    try:
        for k, (h, kn) in enumerate(torques):
            if k == restart_at:                  # a new controller: SYNC counters from 0 again
                iface.close()
                iface = interface()
            if k == inject_at:                   # between two ticks, as a test rig does
                nodes.faults.inject("hip_encoder", "corrupt", 1)
                nodes.faults.inject("knee_encoder", "delay", 3, delay_ticks=2)
            r = iface.tick()
            seen.append((r.hip.valid and r.hip.counts, r.knee.valid and r.knee.counts,
                         r.pitch.valid and r.pitch.pitch, r.complete))
            applied.append(robot.physics.tau_applied)
            iface.send_command(float(h), float(kn), True)
        st = iface.stats()
    finally:
        iface.close()
        nodes.port.close()
    return seen, applied, st, nodes.stats, nodes.faults.snapshot()


@pytest.mark.parametrize("cfg", [LATENT, NOISY], ids=["no faults: frames prepared", "faults: frames at SYNC"])
def test_prepared_answers_are_frame_for_frame_those_made_at_sync(cfg):
    kw = dict(n=1100, refuse=True, inject_at=300)
    seen_a, applied_a, st_a, nodes_a, faults_a = drive(cfg, at_sync=True, **kw)
    seen_b, applied_b, st_b, nodes_b, faults_b = drive(cfg, at_sync=False, **kw)
    assert seen_b == seen_a
    assert st_b == st_a and nodes_b == nodes_a and faults_b == faults_a
    # The motors see the same torques in the same order. A refused SYNC's step is taken just
    # before it instead of at the next SYNC, so only the ticks of a gap differ.
    gap = [k for k, (a, b) in enumerate(zip(applied_a, applied_b)) if a != b]
    assert gap == sorted(REFUSED)
    # and the cases did happen: three SYNCs refused, each one incomplete tick and nothing more,
    # the injected faults seen, heartbeats every 250 ticks
    assert st_a.send_errors == 3 and st_a.incomplete_ticks >= 3
    assert st_a.hip_encoder.crc >= 1 and faults_a["hip_encoder"]["corrupt"] >= 1
    assert st_a.knee_encoder.stale >= 1 and faults_a["knee_encoder"]["delay"] == 3
    assert st_a.heartbeats.accepted >= 4 * 4
    assert nodes_a.syncs == nodes_a.steps == 1100 - 3
    if cfg is LATENT:
        # a device no fault touched misses exactly the refused ticks: no counter skipped
        assert st_a.inclinometer.missing == 3 and st_a.inclinometer.counter_jump == 0
        assert st_a.hip_encoder.counter_jump == 0
    else:
        assert st_a.hip_encoder.counter_repeat > 5 and st_a.hip_encoder.missing > 5 and st_a.inclinometer.crc > 5


def test_a_restarted_controller_is_answered_at_once():
    seen, _, st, nodes, _ = drive(NodesConfig(), at_sync=False, n=100, restart_at=60)
    # The nodes prepared SYNC 60's frames; the new controller sends SYNC 0: answered afresh,
    # complete, one physics step per SYNC all along.
    assert all(s[3] for s in seen)
    assert st.ticks == 40 and st.incomplete_ticks == 0
    assert nodes.syncs == nodes.steps == 100


class ResetBeforeSync:
    """The nodes run around each SYNC, and the rig's reset lands after `advance()` prepared the
    frames and before the SYNC they answer, on the ticks in `ticks` (as a reset from the rig's
    own thread may: demo.py's turn-over)."""

    def __init__(self, nodes: SimNodes, ticks: set[int]) -> None:
        self.nodes, self.ticks, self.k = nodes, ticks, -1

    def advance(self) -> int:
        n = self.nodes.advance()
        self.k += 1
        if self.k in self.ticks:
            self.nodes.reset()
        return n

    def pump(self) -> int:
        return self.nodes.pump()


def test_a_reset_between_the_prepared_frames_and_their_sync_skips_no_counter():
    # random ticks, every status and heartbeat phase among them; frames prepared (no faults)
    rng = np.random.default_rng(12)
    resets = set(int(k) for k in rng.choice(np.arange(20, 3000), size=150, replace=False))
    bus = BusConfig(interface="loopback", channel=f"local-{next(_n)}")
    robot = SimRobot(seed=6)
    nodes = SimNodes(robot, open_bus(bus), NodesConfig(sensor_latency_ticks=1, command_latency_ticks=2,
                                                       heartbeat_period=0.01, seed=4))
    local = ResetBeforeSync(nodes, resets)
    iface = RobotInterface(open_bus(bus), InterfaceConfig(counts_per_rev=robot.cfg.sensors.encoder.counts_per_rev,
                                                          deadline=0.002, straggle=0.0), local=local)
    torques = rng.uniform(-6.0, 6.0, size=(3000, 2))      # the robot moves between resets
    try:
        for k, (h, kn) in enumerate(torques):
            r = iface.tick()
            assert r.complete or k in resets, k      # a reset's jump costs that tick only
            iface.send_command(float(h), float(kn), True)
        st = iface.stats()
    finally:
        iface.close()
        nodes.port.close()
    # the frames prepared for a SYNC and never sent took no counter with them: nothing lost
    for dev in (st.hip_encoder, st.knee_encoder, st.inclinometer, st.motor_driver, st.heartbeats):
        assert dev.lost == dev.counter_jump == 0, dev
    assert st.heartbeats.accepted >= 4 * 290
