"""Real-time mode: the simulated robot's own 1 kHz clock, with or without a controller."""

from __future__ import annotations

import time

from standup.drivers.protocol import FrameId, Protocol
from standup.sim_bus.nodes import NodesConfig


def test_realtime_sends_its_own_sync_at_1khz(link) -> None:
    ri, nodes = link(NodesConfig(timing="realtime", send_sync=True))
    proto = Protocol()
    syncs, stamps, answered = [], [], set()
    end = time.perf_counter() + 0.4
    while time.perf_counter() < end:
        msg = ri.port.bus.recv(0.01)
        if msg is None:
            continue
        if msg.arbitration_id == FrameId.SYNC:
            syncs.append(proto.decode(msg).sync_counter)
            stamps.append(msg.timestamp)
        elif msg.arbitration_id == FrameId.HIP_ENCODER:
            answered.add(proto.decode(msg).sync_counter)
    rate = (len(stamps) - 1) / (stamps[-1] - stamps[0])
    assert 700 < rate < 1100     # 1 kHz; after a VM stall the absolute deadlines catch up
    assert all((b - a) % 256 == 1 for a, b in zip(syncs, syncs[1:]))
    assert set(syncs) <= answered | {syncs[-1]}
    # one physics step per SYNC sent; the listener stops reading a few ticks before the node
    # thread stops (more on a loaded machine), so allow a small tail
    assert 0 <= nodes.stats.steps - len(syncs) <= 20


def test_realtime_follows_the_controllers_sync_without_stepping_per_sync(link) -> None:
    ri, nodes = link(NodesConfig(timing="realtime"))
    for _ in range(100):            # past start-up: the node's clock may have a backlog to catch up
        ri.tick()
    steps0, t0 = nodes.stats.steps, time.perf_counter()
    readings = [ri.tick() for _ in range(600)]
    wall = time.perf_counter() - t0
    steps = nodes.stats.steps - steps0
    assert sum(r.complete for r in readings) >= 590
    # physics ran on the simulator's clock (about 1000 steps/s), not once per SYNC
    assert abs(steps - 1000 * wall) < 0.3 * 1000 * wall + 20, (steps, wall)
