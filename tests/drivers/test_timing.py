"""Real-time mode: the simulated robot's own 1 kHz clock, with or without a controller.

What is asserted here is behaviour, not speed: how fast the clock keeps its period on this
machine is bench/bench_loop.py's (bench/RESULTS.md), so the suite passes however slow the host."""

from __future__ import annotations

import time

from standup.drivers.protocol import FrameId, Protocol
from standup.sim_bus.nodes import NodesConfig


def wait_for(condition, timeout: float = 30.0) -> bool:
    """Poll `condition` until it holds (a liveness bound, not a timing measurement)."""
    end = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > end:
            return False
        time.sleep(0.005)
    return True


def test_realtime_sends_its_own_sync_and_answers_each(link) -> None:
    ri, nodes = link(NodesConfig(timing="realtime", send_sync=True))
    proto = Protocol()
    syncs, answered = [], set()
    while len(syncs) < 300:
        msg = ri.port.bus.recv(30.0)                 # a liveness bound: a stalled host is no failure
        assert msg is not None, "the node stopped sending SYNC"
        if msg.arbitration_id == FrameId.SYNC:
            syncs.append(proto.decode(msg).sync_counter)
        elif msg.arbitration_id == FrameId.HIP_ENCODER:
            answered.add(proto.decode(msg).sync_counter)
    assert all((b - a) % 256 == 1 for a, b in zip(syncs, syncs[1:]))    # none skipped
    assert set(syncs) <= answered | {syncs[-1]}                           # each answered
    nodes.stop()
    # one physics step per SYNC it sent, exactly
    assert nodes.stats.steps == nodes.stats.syncs >= len(syncs)


def test_realtime_follows_the_controllers_sync_without_stepping_per_sync(link) -> None:
    # a deadline no busy host misses: completeness here is the protocol's, not the timing's
    ri, nodes = link(NodesConfig(timing="realtime"), deadline=5.0)
    readings = [ri.tick() for _ in range(300)]
    assert sum(r.complete for r in readings) >= 290
    # with no SYNC coming, the physics goes on on the simulator's own clock
    syncs, steps = nodes.stats.syncs, nodes.stats.steps
    assert wait_for(lambda: nodes.stats.steps >= steps + 50)
    assert nodes.stats.syncs == syncs
