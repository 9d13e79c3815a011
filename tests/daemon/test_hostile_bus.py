"""The daemon on a bus that loses, corrupts and forges frames (the bus is not authenticated):
a lossy bus does not trip it, a frame passing its CRC by chance neither trips nor drives it,
and spoofed sensor frames are never believed and trip it naming the evidence."""

from __future__ import annotations

import math
import random

import can

from standup.daemon.controllers.base import PDHold
from standup.daemon.runtime.states import State
from standup.drivers.bus import BusConfig, open_bus
from standup.drivers.protocol import COUNTER_MODULO, EncoderFrame, FrameId, Protocol, crc8
from standup.sim_bus.faults import DeviceFaults
from standup.sim_bus.nodes import NodesConfig
from tests.daemon.conftest import request, run_ticks
from tests.daemon.test_loop import ready

D = math.radians
SENSORS = (FrameId.HIP_ENCODER, FrameId.KNEE_ENCODER, FrameId.INCLINOMETER)


def _armed_holding(spine, hip_deg=-60.0, knee_deg=20.0):
    ready(spine)
    request(spine, spine.arm)
    request(spine, lambda: spine.switch(PDHold(D(hip_deg), D(knee_deg))))
    run_ticks(spine, 200)
    assert spine.sm.state is State.ARMED and spine.last.command.enable


def _attacker(spine):
    return open_bus(BusConfig(interface="loopback", channel=spine.iface.port.bus.channel_info.split()[-1]))


def test_a_lossy_bus_runs_a_minute_without_a_trip(hil):
    """1 % of every sensor's and the driver's frames lost, 0.5 % of the commands: 60 s in
    lockstep, no trip."""
    lossy = DeviceFaults(drop=0.01)
    spine, sim = hil(nodes=NodesConfig(faults={"hip_encoder": lossy, "knee_encoder": lossy,
                                               "inclinometer": lossy, "motor_driver": lossy},
                                       command_drop=0.005, seed=11))
    _armed_holding(spine)
    run_ticks(spine, 60_000, until=lambda s: s.state is not State.ARMED)
    assert spine.sm.state is State.ARMED, spine.sm.fault_reason
    st = spine.iface.stats()
    dropped = sim.faults.snapshot()
    for dev in ("hip_encoder", "knee_encoder", "inclinometer"):
        n = dropped[dev]["drop"]
        assert 450 < n < 800                                  # 1 % of 60,000
        s = getattr(st, dev)
        assert s.lost + 4 * s.counter_jump >= n and s.missing >= n   # every loss counted, none doubled
        assert s.missing < 1.1 * n
    assert 200 < sim.stats.commands_lost < 420                 # 0.5 % of the commands lost too


def _dlc(proto: Protocol, fid: int) -> int:
    return proto.db.get_message_by_frame_id(fid).length


def test_random_frames_on_the_robots_ids_neither_trip_nor_drive(hil):
    spine, sim = hil()
    _armed_holding(spine)
    proto = Protocol()
    bus = _attacker(spine)
    rng = random.Random(5)
    ids = [*SENSORS, FrameId.DRIVER_STATUS]
    crc_passed = 0
    worst = 0.0
    try:
        for i in range(12_000):
            fid = rng.choice(ids)
            data = bytearray(rng.randbytes(_dlc(proto, fid)))
            crc_passed += crc8(bytes(data[:-1])) == data[-1]
            bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
            if i % 3 == 2:
                snap = spine.tick()
                truth = sim.robot.truth()
                worst = max(worst, abs(snap.readings.hip.angle - truth.hip), abs(snap.readings.knee.angle - truth.knee))
                assert snap.state is State.ARMED, spine.sm.fault_reason
    finally:
        bus.shutdown()
    assert crc_passed > 20                    # about 1 in 256 passed the CRC ...
    assert worst < D(1.0)                     # ... and none of them moved what the controller sees
    assert spine.sm.state is State.ARMED


def test_spoofed_sensor_frames_are_refused_and_trip_the_robot_naming_the_evidence(hil):
    spine, sim = hil()
    _armed_holding(spine)
    proto = Protocol()
    bus = _attacker(spine)
    ri = spine.iface
    commands = []
    try:
        for _ in range(400):
            # frames for the next SYNC with the next rolling counters, a valid CRC, and the hip
            # at +140 deg, the knee at -140: sent before the robot's own
            sc = (ri.k + 1) % 256
            for dev, deg in ((ri.hip, 140.0), (ri.knee, -140.0)):
                rc = (dev._counter.last + 1) % COUNTER_MODULO
                counts = int(D(deg) / dev.rad_per_count)
                bus.send(proto.encode(EncoderFrame(dev.node, counts, sc, rc)))
            snap = spine.tick()
            commands.append((snap.command.tau_hip, snap.command.tau_knee, snap.command.enable))
            if snap.state is State.FAULT:
                break
    finally:
        bus.shutdown()
    assert spine.sm.state is State.FAULT
    assert "bus conflict" in spine.sm.fault_reason and "spoofed" in spine.sm.fault_reason
    # the readings were the robot's, never the forged ones, and no saturated torque went out
    assert all(abs(th) < 24.0 and abs(tk) < 24.0 for th, tk, _ in commands)
    truth = sim.robot.truth()
    r = spine.last.readings
    assert abs(r.hip.angle - truth.hip) < D(1.0) and abs(r.knee.angle - truth.knee) < D(1.0)
    st = ri.stats()
    assert st.hip_encoder.implausible + st.hip_encoder.conflict >= 1


def _readings(spine, hip=True, knee=True, pitch=True):
    import dataclasses

    r = spine.last.readings
    return dataclasses.replace(r, hip=dataclasses.replace(r.hip, valid=hip), knee=dataclasses.replace(r.knee, valid=knee),
                               pitch=dataclasses.replace(r.pitch, valid=pitch))


def test_a_tick_the_host_was_late_for_does_not_count_towards_staleness(hil):
    from standup.daemon.runtime.safety import Safety, SafetyConfig

    spine, sim = hil()
    ready(spine)
    safety = Safety(SafetyConfig(stale_ticks=5))
    missing = _readings(spine, hip=False)
    # 4 missing ticks, then 30 the host was late for, then 1 more: the fifth counted one trips
    for _ in range(4):
        assert safety.check_sensors(missing) is None
    for _ in range(30):
        assert safety.check_sensors(missing, host_late=True) is None
    why = safety.check_sensors(missing)
    assert why.startswith("hip encoder stale: no valid frame for 5 ticks")
    assert "the host, not the robot, was late on 30 more of them" in why and safety.host_late_ticks == 30
    # a host late for ever does not hide a dead sensor: 10 x stale_ticks trips all the same
    safety = Safety(SafetyConfig(stale_ticks=5))
    trips = [safety.check_sensors(missing, host_late=True) for _ in range(50)]
    assert trips[:49] == [None] * 49 and "stale" in trips[49]
    # a good tick clears it all
    safety = Safety(SafetyConfig(stale_ticks=5))
    for _ in range(4):
        safety.check_sensors(missing, host_late=True)
    safety.check_sensors(_readings(spine))
    assert safety._late_recent == 0 and all(v == 0 for v in safety._missing_all.values())


def test_a_joint_faster_than_the_configured_limit_trips_naming_the_refusals(hil):
    """The knee made to move at 3000 deg/s (past daemon.toml's max_joint_speed_deg_s, 2300):
    every frame is refused as implausible, none is believed, and the trip says so rather than
    calling a sensor that answered every tick merely stale."""
    spine, sim = hil()
    _armed_holding(spine)
    for _ in range(50):
        t = sim.robot.truth()
        sim.robot.set_state([t.x, t.z, t.pitch, t.hip, t.knee + D(3.0)])
        snap = spine.tick()
        if snap.state is State.FAULT:
            break
    reason = spine.sm.fault_reason
    assert spine.sm.state is State.FAULT
    assert reason.startswith("knee encoder stale") and "refused (implausible)" in reason, reason
    assert spine.iface.stats().knee_encoder.implausible >= 5
