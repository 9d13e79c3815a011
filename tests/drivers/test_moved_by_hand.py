"""A robot moved by hand (a jump in every sensor's value) on a bus that loses frames: the jump is
believed once the next frame confirms it, the frames lost in between cost their own ticks and
no more, so the sensors never go stale over it; and the odd frame alone is never believed."""

from __future__ import annotations

import itertools
import math
import random

from standup.daemon.runtime.safety import Safety, SafetyConfig
from standup.drivers.bus import BusConfig, open_bus
from standup.drivers.devices import InterfaceConfig, RobotInterface
from standup.sim_bus.nodes import NodesConfig, SimNodes
from standup.sim_bus.robot import SimRobot

_n = itertools.count()
SENSORS = ("hip_encoder", "knee_encoder", "inclinometer")


def _value(r, device):
    return {"hip_encoder": r.hip.counts, "knee_encoder": r.knee.counts, "inclinometer": r.pitch.pitch}[device]


def test_a_robot_moved_by_hand_on_a_lossy_bus_is_believed_without_going_stale():
    rng = random.Random(8)
    robot = SimRobot(seed=3)
    bus = BusConfig(interface="loopback", channel=f"moved-{next(_n)}")
    # the latency lines as on config/sim-other.toml's robot; the robot answers on this thread
    nodes = SimNodes(robot, open_bus(bus), NodesConfig(sensor_latency_ticks=1, command_latency_ticks=2, seed=3))
    iface = RobotInterface(open_bus(bus), InterfaceConfig(counts_per_rev=robot.cfg.sensors.encoder.counts_per_rev,
                                                          deadline=0.002, straggle=0.0), local=nodes)
    devices = {"hip_encoder": iface.hip, "knee_encoder": iface.knee, "inclinometer": iface.inclinometer}
    safety = Safety(SafetyConfig())
    nodes.pause()           # the robot stays wherever the hand puts it
    lost = dict.fromkeys(SENSORS, 0)
    jumps = 0

    def tick():
        r = iface.tick()
        iface.send_command(math.nan, math.nan, False)
        assert safety.check_sensors(r) is None, (r.k, safety.missing)
        return r

    try:
        for _ in range(10):
            r = tick()
        for move in range(300):
            # every other move puts the robot back lying (the rig's reset), the others lift it
            # into a pose far from the last one
            if move % 2:
                nodes.reset()
            else:
                robot.set_state([0.0, 0.4, rng.uniform(-3.0, 3.0), rng.uniform(-2.5, 2.5), rng.uniform(-2.5, 2.5)])
            odd = {d: devices[d].stats.implausible for d in SENSORS}
            # 0, 1 or 2 of each sensor's frames lost right after its jump
            drops = {d: rng.randrange(3) for d in SENSORS}
            start, ran, held = {}, {}, {}
            for _ in range(12):
                before = {d: _value(r, d) for d in SENSORS}
                r = tick()
                for d in SENSORS:
                    if d not in start and devices[d].stats.implausible > odd[d]:
                        start[d] = r.k                          # the jump's first frame ...
                        held[d] = before[d]
                        assert _value(r, d) == held[d]          # ... is not believed alone
                        if drops[d]:
                            nodes.faults.inject(d, "drop", drops[d])
                            lost[d] += drops[d]
                    elif d in start and d not in ran and devices[d].fresh_k == r.k:
                        ran[d] = r.k - start[d]
                        assert _value(r, d) != held[d]          # the confirmed jump is believed
                if len(ran) == len(start) == len(SENSORS):
                    break
            jumps += len(start)
            # each jump costs its odd frame's tick and the lost ones', none more
            assert ran == {d: 1 + drops[d] for d in start}, (move, drops, start, ran)
        st = iface.stats()
    finally:
        iface.close()
        nodes.port.close()
    assert jumps > 800
    for d in SENSORS:
        s = getattr(st, d)
        assert s.counter_jump == 0 and s.lost == lost[d]        # every loss counted once, the odd frame not
