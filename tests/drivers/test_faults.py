"""Every injected fault kind is detected and counted on the controller side, and malformed
frames never change what the motors do."""

from __future__ import annotations

import can
import pytest

from standup.drivers.protocol import DriverFault, FrameId, TorqueCommand
from standup.sim_bus.faults import DeviceFaults, FaultKind
from standup.sim_bus.nodes import NodesConfig


def run(ri, n: int, tau=(0.0, 0.0)):
    out = []
    for _ in range(n):
        out.append(ri.tick())
        ri.send_command(*tau, True)
    return out


def not_disturbed(st) -> bool:
    """No frame of the device failed a content check. (A VM stall can still make a frame late,
    so missing and stale are not asserted zero.)"""
    return st.length == st.crc == st.out_of_range == st.counter_repeat == 0

# (device, kind, count, expected controller-side counts beyond the clean run)
CASES = [
    # a lost frame costs its own tick only: the next one's counter is within the window
    ("hip_encoder", FaultKind.DROP, 1, {"missing": 1, "lost": 1, "counter_jump": 0}),
    ("knee_encoder", FaultKind.DUPLICATE, 1, {"counter_repeat": 1, "missing": 0}),
    ("inclinometer", FaultKind.CORRUPT, 1, {"crc": 1, "missing": 1, "counter_jump": 0}),
    ("hip_encoder", FaultKind.SHORT, 1, {"length": 1, "missing": 1}),
    ("knee_encoder", FaultKind.COUNTER_JUMP, 1, {"counter_jump": 1, "missing": 1}),
    ("inclinometer", FaultKind.COUNTER_REPEAT, 1, {"counter_repeat": 1, "missing": 1}),
    ("hip_encoder", FaultKind.OUT_OF_RANGE, 1, {"out_of_range": 1, "missing": 1}),
    ("inclinometer", FaultKind.OUT_OF_RANGE, 1, {"out_of_range": 1, "missing": 1}),
    ("knee_encoder", FaultKind.SILENT, 20, {"missing": 21, "counter_jump": 1}),
]


@pytest.mark.parametrize("device,kind,count,expected", CASES,
                         ids=[f"{c[0]}-{c[1].value}" for c in CASES])
def test_fault_is_detected_and_counted(link, device, kind, count, expected) -> None:
    ri, nodes = link(deadline=0.03)
    run(ri, 20)
    before = getattr(ri.stats(), device)
    nodes.faults.inject(device, kind, count)
    run(ri, count + 10)
    after = getattr(ri.stats(), device)
    assert nodes.faults.snapshot()[device][kind.value] == count
    for key, n in expected.items():
        assert getattr(after, key) - getattr(before, key) == n, key
    others = [d for d in ("hip_encoder", "knee_encoder", "inclinometer") if d != device]
    for d in others:                         # the other devices' frames were not disturbed
        assert not_disturbed(getattr(ri.stats(), d))
    assert ri.tick().complete                # and the device is back


def test_unknown_id_is_counted_and_the_reading_missing(link) -> None:
    ri, nodes = link(deadline=0.03)
    run(ri, 5)
    nodes.faults.inject("inclinometer", FaultKind.UNKNOWN_ID)
    readings = run(ri, 3)
    st = ri.stats()
    assert st.unknown_id == 1 and st.inclinometer.missing == 1 and st.inclinometer.counter_jump == 0
    assert not readings[0].pitch.valid and readings[0].pitch.age == 1
    assert readings[1].complete and st.inclinometer.lost == 1   # the next frame continues the stream
    assert readings[2].complete


def test_delayed_frames_are_stale_never_fresh(link) -> None:
    ri, nodes = link(deadline=0.03)
    run(ri, 5)
    nodes.faults.inject("inclinometer", FaultKind.DELAY, -1, delay_ticks=2)
    readings = run(ri, 30)
    st = ri.stats().inclinometer
    assert st.stale >= 25 and st.accepted == 5
    assert not any(r.pitch.valid for r in readings)
    assert readings[-1].pitch.age == 30
    nodes.faults.clear()


def test_stuck_sensor_shows_as_an_unchanged_run(link) -> None:
    ri, nodes = link(deadline=0.2)       # no frame is meant to go missing: room for a VM stall
    run(ri, 10)
    assert ri.stats().inclinometer.max_unchanged < 3     # noise: values change every tick
    nodes.faults.inject("inclinometer", FaultKind.STUCK, 40)
    readings = run(ri, 40)
    assert all(r.pitch.valid for r in readings)          # fresh counters: accepted
    assert readings[-1].pitch.unchanged >= 40
    assert ri.stats().inclinometer.max_unchanged >= 40


def test_driver_fault_zeroes_torque_and_is_reported(link) -> None:
    ri, nodes = link(deadline=0.03)
    run(ri, 20, (1.5, -1.0))
    assert ri.tick().driver.hip_torque == pytest.approx(1.5)
    ri.send_command(1.5, -1.0, True)
    nodes.faults.inject("motor_driver", FaultKind.DRIVER_FAULT, 30)
    readings = run(ri, 25, (1.5, -1.0))
    assert nodes.applied_torque == (0.0, 0.0)
    d = readings[-1].driver
    assert d.faults & DriverFault.HARDWARE and not d.output_enabled
    assert d.hip_torque == 0.0 and d.knee_torque == 0.0
    assert ri.stats().driver_fault_reports >= 2
    readings = run(ri, 30, (1.5, -1.0))
    assert readings[-1].driver.faults == DriverFault.NONE
    assert readings[-1].driver.hip_torque == pytest.approx(1.5)


def test_watchdog_zeroes_torque_when_commands_stop(link) -> None:
    ri, nodes = link(NodesConfig(watchdog_timeout=0.02), deadline=0.03)
    run(ri, 10, (2.0, 2.0))
    for _ in range(19):
        ri.tick()
    assert nodes.applied_torque == (2.0, 2.0)            # within the 20 ms timeout
    for _ in range(2):
        ri.tick()
    assert nodes.applied_torque == (0.0, 0.0) and nodes.stats.watchdog_trips == 1
    readings = [ri.tick() for _ in range(10)]
    assert readings[-1].driver.faults & DriverFault.WATCHDOG
    run(ri, 11, (2.0, 2.0))
    assert nodes.applied_torque == (2.0, 2.0) and ri.tick().driver.faults == DriverFault.NONE


def test_config_faults_apply_with_their_probability(link) -> None:
    ri, nodes = link(NodesConfig(faults={"hip_encoder": DeviceFaults(drop=0.1)}, seed=4),
                     deadline=0.02)
    run(ri, 300)
    injected = nodes.faults.snapshot()["hip_encoder"]["drop"]
    st = ri.stats().hip_encoder
    assert 10 < injected < 60
    # every drop is a tick missing and a frame the counter saw lost; only three in a row jump
    assert st.missing >= injected and st.lost + 4 * st.counter_jump >= injected
    assert st.counter_jump <= injected * 0.05
    assert not_disturbed(ri.stats().knee_encoder)


def bad_commands(proto, sc: int, counter: int) -> dict[str, can.Message]:
    """One of each malformed TORQUE_CMD kind, all asking for 20 N m; `counter` is the next
    rolling counter in sequence."""
    def cmd(tau=20.0, sync=sc, rc=counter):
        return proto.encode(TorqueCommand(tau, tau, True, sync, rc))
    good = cmd()
    crc = bytearray(good.data)
    crc[-1] ^= 0xFF
    return {
        "crc": can.Message(arbitration_id=FrameId.TORQUE_CMD, data=crc, is_extended_id=False),
        "length": can.Message(arbitration_id=FrameId.TORQUE_CMD, data=good.data[:6], is_extended_id=False),
        "out_of_range": cmd(tau=30.0),
        "stale": cmd(sync=(sc - 3) % 256),
        "counter_jump": cmd(rc=(counter + 7) % 16),
        "counter_repeat": cmd(rc=(counter - 1) % 16),
    }


@pytest.mark.parametrize("kind", ["crc", "length", "out_of_range", "stale", "counter_jump",
                                  "counter_repeat"])
def test_malformed_command_never_reaches_the_motors(link, kind) -> None:
    ri, nodes = link(deadline=0.03)
    run(ri, 5, (1.0, -1.0))
    ri.tick()
    bad = bad_commands(ri.protocol, ri.sync_counter, ri.driver.next_rolling_counter)[kind]
    ri.port.send(bad)
    seen = [ri.tick() for _ in range(12)]             # status frames come every 10th SYNC
    assert nodes.stats.commands_rejected == {kind: 1}
    assert nodes.applied_torque == (1.0, -1.0)         # the last valid command stays in force
    assert any(r.driver.command_rejected for r in seen)
    assert all(abs(r.driver.hip_torque) < 2 for r in seen if r.driver.valid)
