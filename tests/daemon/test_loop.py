"""The spine against the simulated robot over a real (virtual) CAN bus, in lockstep."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from standup.daemon.controllers.base import Damping, PDHold, PostureSequence
from standup.daemon.runtime.loop import RequestError
from standup.daemon.runtime.states import State
from tests.daemon.conftest import request, run_ticks
from tests.robot_constants import robot

D = math.radians


def ready(spine):
    n, snap = run_ticks(spine, 20, until=lambda s: s.state is State.IDLE)
    assert snap.state is State.IDLE, "the robot did not answer"
    return n


def test_idle_until_armed_then_pd_hold_keeps_the_robot_standing(hil):
    spine, sim = hil()
    assert ready(spine) <= 3
    # IDLE: zero torque, motors disabled
    run_ticks(spine, 10)
    assert spine.last.command.enable is False and sim.applied_torque == (0.0, 0.0)
    # put the simulated robot upright (test rig), arm with the PD hold at the straight posture
    sim.robot.set_state([0.0, 5e-4, 0.0, 0.0, 0.0])
    request(spine, lambda: spine.switch(PDHold(0.0, 0.0)))
    assert request(spine, spine.arm) == "ARMED"
    run_ticks(spine, 3000)                        # 3 s
    t = sim.truth()
    assert spine.sm.state is State.ARMED
    assert abs(math.degrees(t.theta_m)) < 5.0 and t.head_height > 0.69
    assert abs(math.degrees(t.hip)) < 3.0 and abs(math.degrees(t.knee)) < 3.0
    assert abs(t.x) < 1e-3                        # no drift
    e = spine.last.estimate
    assert e.hip == pytest.approx(t.hip, abs=D(0.1)) and e.pitch == pytest.approx(t.pitch, abs=D(0.5))


def test_velocity_estimate_tracks_ground_truth(hil):
    spine, sim = hil()
    ready(spine)
    request(spine, lambda: spine.switch(PostureSequence([(D(-100), D(20)), (D(-140), D(25)), (D(-60), D(10))])))
    request(spine, spine.arm)
    est, true = [], []
    for _ in range(2000):
        snap = spine.tick()
        t = sim.truth()
        est.append((snap.estimate.hip_rate, snap.estimate.knee_rate))
        true.append((t.hip_rate, t.knee_rate))
    est, true = np.degrees(np.array(est)), np.degrees(np.array(true))
    err = est - true
    rms = np.sqrt(np.mean(err ** 2, axis=0))
    peak = np.max(np.abs(true), axis=0)
    assert peak[0] > 100.0                               # the hip really moved (deg/s)
    # 40 Hz dirty derivative of 16384-count encoders: a few deg/s RMS against a motion of hundreds
    assert rms[0] < 0.05 * peak[0] and rms[1] < 0.1 * max(peak[1], 50.0)


@pytest.mark.parametrize("device, kind, reason", [
    ("hip_encoder", "silent", "hip encoder stale"),
    ("knee_encoder", "corrupt", "knee encoder stale"),
    ("inclinometer", "drop", "inclinometer stale"),
    ("inclinometer", "counter_repeat", "inclinometer stale"),
])
def test_sensor_faults_trip_within_stale_ticks_and_zero_the_motors(hil, device, kind, reason):
    spine, sim = hil()
    ready(spine)
    request(spine, lambda: spine.switch(PDHold(D(-40), D(10))))
    request(spine, spine.arm)
    run_ticks(spine, 50)
    assert spine.last.command.enable and sim.applied_torque != (0.0, 0.0)
    sim.faults.inject(device, kind, count=-1)
    n, snap = run_ticks(spine, 20, until=lambda s: s.state is State.FAULT)
    assert snap.state is State.FAULT and reason in spine.sm.fault_reason
    assert n <= spine.cfg.safety.stale_ticks + 1
    assert snap.command.enable is False and (snap.command.tau_hip, snap.command.tau_knee) == (0.0, 0.0)
    run_ticks(spine, 2)
    assert sim.applied_torque == (0.0, 0.0)
    # latched: a reset is refused while the cause persists, accepted once it is gone
    with pytest.raises(RequestError, match="fault persists"):
        request(spine, spine.reset_fault)
    assert spine.sm.state is State.FAULT
    sim.faults.clear(device)
    run_ticks(spine, 3)
    assert request(spine, spine.reset_fault) == "IDLE"


def test_a_single_lost_frame_does_not_trip(hil):
    spine, sim = hil()
    ready(spine)
    request(spine, spine.arm)
    # One lost frame costs two ticks of data: the next frame's rolling counter has jumped, and
    # a counter jump is itself dropped (drivers/PROTOCOL.md). stale_ticks = 3 tolerates that.
    sim.faults.inject("hip_encoder", "drop", count=1)
    run_ticks(spine, 50)
    assert spine.sm.state is State.ARMED
    assert spine.iface.stats().hip_encoder.missing >= 1


def test_driver_fault_trips(hil):
    spine, sim = hil()
    ready(spine)
    request(spine, spine.arm)
    sim.faults.inject("motor_driver", "driver_fault", count=50)
    n, snap = run_ticks(spine, 40, until=lambda s: s.state is State.FAULT)
    assert "motor driver fault" in spine.sm.fault_reason
    assert n <= 2 * 10 + 1         # the driver reports status every 10th SYNC


def test_hard_joint_limit_trips(hil):
    spine, sim = hil()
    ready(spine)
    request(spine, spine.arm)
    sim.robot.set_state([0.0, 0.5, D(90), D(-157), 0.0])
    n, _ = run_ticks(spine, 5, until=lambda s: s.state is State.FAULT)
    assert n <= 2 and "hip angle" in spine.sm.fault_reason and "hard limit" in spine.sm.fault_reason


@pytest.mark.parametrize("hip_zero_deg, trips", [(-3.0, False), (0.0, True), (3.0, True)])
def test_the_hard_limit_is_judged_on_the_calibrated_angle(hil, hip_zero_deg, trips):
    """A calibrated robot's limits are its mechanics': the reading less the encoder's zero offset
    (daemon/sessions/calibration.py sets it). The hip reads -157 deg, 2 past the 155-deg hard
    limit: an encoder zeroed 3 deg low (reading = true - 3) puts the joint at -154 deg, inside."""
    spine, sim = hil()
    ready(spine)
    request(spine, spine.arm)
    request(spine, lambda: spine.safety.set_zero_offsets(D(hip_zero_deg), 0.0))
    sim.robot.set_state([0.0, 0.5, D(90), D(-157), 0.0])
    n, _ = run_ticks(spine, 5, until=lambda s: s.state is State.FAULT)
    if trips:
        assert spine.sm.state is State.FAULT and "hip angle" in spine.sm.fault_reason
        said = float(re.search(r"hip angle (-?[\d.]+) deg beyond the hard limit", spine.sm.fault_reason).group(1))
        assert abs(said - (-157 - hip_zero_deg)) < 0.5      # the angle judged, the joint moving meanwhile
    else:
        assert spine.sm.state is State.ARMED, spine.sm.fault_reason


def test_estop_zeroes_the_next_tick_and_latches(hil):
    spine, sim = hil()
    ready(spine)
    request(spine, lambda: spine.switch(PDHold(D(-60), D(20))))
    request(spine, spine.arm)
    run_ticks(spine, 30)
    assert spine.last.command.enable
    spine.estop()
    snap = spine.tick()
    assert snap.command.enable is False and snap.state is State.FAULT
    assert spine.sm.fault_reason == "e-stop"
    run_ticks(spine, 1)
    assert sim.applied_torque == (0.0, 0.0)
    with pytest.raises(RequestError, match="not allowed"):
        request(spine, spine.arm)                        # FAULT -> ARMED is not a transition
    assert request(spine, spine.reset_fault) == "IDLE"
    assert request(spine, spine.arm) == "ARMED"


def test_controller_switch_does_not_stop_the_loop(hil):
    spine, sim = hil()
    ready(spine)
    request(spine, spine.arm)
    k0 = spine.k
    assert request(spine, lambda: spine.switch(PDHold(D(-30), 0.0))) == "pd_hold"
    run_ticks(spine, 5)
    assert request(spine, lambda: spine.switch(Damping(1.0))) == "damping"
    assert spine.k == k0 + 7 and spine.sm.state is State.ARMED
    names = [t.target for t in spine.sm.history]
    assert names == [State.IDLE, State.ARMED]


def test_soft_limit_and_saturation(hil):
    spine, sim = hil()
    ready(spine)
    request(spine, lambda: spine.switch(PDHold(D(170), D(-170), k=1000.0)))
    request(spine, spine.arm)
    snap = spine.tick()
    assert abs(snap.command.tau_hip) == 24.0 and abs(snap.command.tau_knee) == 24.0   # saturated
    sim.robot.set_state([0.0, 0.5, D(90), D(148), D(-148)])
    soft = D(spine.cfg.safety.soft_limit_deg)
    beyond = 0
    for _ in range(100):
        snap = spine.tick()
        r, c = snap.readings, snap.command
        # past the soft limit (145 deg), torque driving further out is removed, not reversed
        if r.hip.angle > soft:
            beyond += 1
            assert c.tau_hip <= 0.0
        if r.knee.angle < -soft:
            beyond += 1
            assert c.tau_knee >= 0.0
    assert beyond > 50 and spine.safety.soft_limit_hits > 0
    assert spine.sm.state is State.ARMED


def test_learned_controller_runs_trials_through_the_bus(hil):
    from standup.daemon.controllers.learned import LearnedController
    from standup.learning.hierarchy import HierarchicalAgent, HRLParams

    spine, sim = hil()
    ready(spine)
    agent = HierarchicalAgent(robot(HRLParams()), np.random.default_rng(0))
    ctrl = LearnedController(agent)
    request(spine, lambda: spine.switch(ctrl))
    request(spine, spine.arm)
    n, snap = run_ticks(spine, 20_000, until=lambda s: ctrl.done)
    assert ctrl.done and agent.trials == 1 and ctrl.record.outcome in ("time limit", "fell", "jumped", "stood")
    assert ctrl.record.subgoals >= 1 and len(agent.modules) >= 1
    # the agent learned on the way: its first module's critic has units
    assert max(m.ac.critic.net.n_units for m in agent.modules.values()) > 0
    assert spine.sm.state is State.ARMED
    assert n == pytest.approx(ctrl.record.duration * 1000, abs=20)    # one trial, its own clock
