"""Fixtures for daemon tests: the simulated robot on a loopback bus answering on the test's
thread, and the spine driving it in lockstep (deterministic, faster than real time)."""

from __future__ import annotations

import dataclasses
import itertools

import pytest

from standup.daemon.runtime.config import DaemonConfig, LoopConfig
from standup.daemon.runtime.loop import Spine
from standup.drivers.bus import BusConfig, open_bus
from standup.drivers.devices import InterfaceConfig, RobotInterface
from standup.sim_bus.nodes import NodesConfig, SimNodes
from standup.sim_bus.robot import SimRobot

_n = itertools.count()

#: LearningConfig changes for session tests whose assertions are about the trials, not the
#: reset between them: the lay-down's goal moves at 60 deg/s, not 20, and holds each posture
#: 0.25 s, not 1 s; the robot still ends lying at rest for rest_time (1 s) before each trial.
#: A reset from standing takes 5.5 simulated s instead of 14.8. The default lay-down has its
#: own test (tests/daemon/test_session.py).
QUICK_RESET = dict(reset_speed_deg_s=60.0, reset_hold=0.25)


@pytest.fixture
def hil(request):
    """factory(**daemon_cfg_changes) -> (Spine, SimNodes); closed after the test."""
    made = []

    def factory(nodes: NodesConfig | None = None, **changes) -> tuple[Spine, SimNodes]:
        channel = f"hil-{request.node.name}-{next(_n)}"
        robot = SimRobot(seed=2)
        # The simulated robot answers each SYNC on the test's own thread (as in `standup run`):
        # deterministic, and no thread hand-offs.
        bus = BusConfig(interface="loopback", channel=channel)
        sim = SimNodes(robot, open_bus(bus), nodes or NodesConfig())
        cfg = DaemonConfig(loop=LoopConfig(timing="lockstep"))
        cfg = dataclasses.replace(cfg, **changes)
        cpr = robot.cfg.sensors.encoder.counts_per_rev
        # The nodes answer each SYNC before the interface reads (pump() on this thread), so
        # once one sensor frame is in, the others are queued behind it or were lost: no wait
        # for stragglers (straggle=0), or every lost frame would cost the whole 50 ms deadline.
        iface = RobotInterface(open_bus(bus), InterfaceConfig(counts_per_rev=cpr, deadline=0.05, straggle=0.0),
                               local=sim)
        spine = Spine(cfg, iface, cpr)
        made.append((spine, sim))
        return spine, sim

    yield factory
    for spine, sim in made:
        sim.port.close()
        spine.iface.close()


def run_ticks(spine: Spine, n: int, until=None):
    """Tick the spine n times (lockstep: no waiting); stop early when until(snapshot) is true."""
    snap = None
    for i in range(n):
        snap = spine.tick()
        if until is not None and until(snap):
            return i + 1, snap
    return n, snap


def request(spine: Spine, fn):
    """Submit a request and tick until it has run; returns its result (or raises its error)."""
    fut = spine.submit(fn)
    spine.tick()
    return fut.result(timeout=1.0)
