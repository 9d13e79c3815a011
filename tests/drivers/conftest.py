"""Fixtures for the CAN tests: unique udp_multicast groups so runs never hear each other."""

from __future__ import annotations

import itertools
import os
import random

import pytest

_seq = itertools.count()
_base = random.Random(os.getpid()).randrange(20000, 60000)


def unique_group() -> tuple[str, int]:
    """A multicast group and port no other test (or test run) uses at the same time."""
    n = next(_seq)
    return f"239.74.{(os.getpid() >> 8) & 0xFF}.{(os.getpid() + n) & 0xFF}", _base + n


@pytest.fixture
def udp_group() -> tuple[str, int]:
    return unique_group()


@pytest.fixture(scope="session")
def new_udp_group():
    """For wider-scoped fixtures: a callable returning a fresh (group, port)."""
    return unique_group


@pytest.fixture
def link(request):
    """factory(nodes_config=None, deadline=0.05) -> (RobotInterface, SimNodes): the simulated
    robot in a thread and the controller side, on a fresh virtual bus; closed after the test."""
    import can

    from standup.drivers.devices import InterfaceConfig, RobotInterface
    from standup.sim_bus.nodes import NodesConfig, SimNodes
    from standup.sim_bus.robot import SimRobot

    made = []

    def factory(nodes_config: NodesConfig | None = None, deadline: float = 0.05):
        channel = f"{request.node.name}-{len(made)}"
        robot = SimRobot(seed=1)
        nodes = SimNodes(robot, can.Bus(interface="virtual", channel=channel),
                         nodes_config or NodesConfig()).start()
        ri = RobotInterface(can.Bus(interface="virtual", channel=channel),
                            InterfaceConfig(counts_per_rev=robot.cfg.sensors.encoder.counts_per_rev,
                                            deadline=deadline))
        made.append((ri, nodes))
        return ri, nodes

    yield factory
    for ri, nodes in made:
        nodes.stop()
        nodes.port.close()
        ri.close()
