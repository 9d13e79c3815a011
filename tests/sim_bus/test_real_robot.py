"""The "real" robot of the transfer test (sec. 3.4): config/sim-real.toml and robot-real.toml
give the simulated robot another body, noisier and biased sensors and the delays of real
electronics; the sensor and command latencies are checked frame by frame on a real bus."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from standup.config import default_path
from standup.config.loader import ConfigError
from standup.daemon.cli.sim_config import load_sim_config
from standup.drivers.bus import BusConfig, open_bus
from standup.drivers.devices import InterfaceConfig, RobotInterface
from standup.sim_bus.config import load_robot_config
from standup.sim_bus.nodes import NodesConfig, SimNodes
from standup.sim_bus.robot import SERVO_B, SERVO_K, SimRobot

_n = itertools.count()


def test_the_real_robot_differs_from_the_nominal_one_as_its_config_says():
    sim, _ = load_sim_config(default_path("sim-real.toml"))
    nominal = load_robot_config()
    real = sim.robot
    assert (sim.nodes.sensor_latency_ticks, sim.nodes.command_latency_ticks) == (2, 1)
    r_nom, r_real = SimRobot(nominal), SimRobot(real)
    urdf = {lp.name: lp.mass for lp in nominal.model.links}
    scale = {"link1": 1.10, "link2": 0.92, "link3": 1.15}
    assert r_real.physics.params.masses == pytest.approx({n: urdf[n] * scale[n] for n in urdf})
    assert r_real.physics.params.coulomb == {"hip": 0.3, "knee": 0.2}
    assert r_real.physics.params.viscous == {"hip": 0.3, "knee": 0.3}
    assert r_real.physics.params.friction == 0.7
    # Lying at rest, the ground carries the real robot's weight, not the URDF's.
    for robot, masses in ((r_nom, urdf), (r_real, r_real.physics.params.masses)):
        robot.reset()                   # settled, joints servoed straight
        for _ in range(1000):
            ph = robot.physics
            robot.step(-SERVO_K * ph.q[4] - SERVO_B * ph.v[4], -SERVO_K * ph.q[3] - SERVO_B * ph.v[3])
        fz = sum(f[1] for f in robot.truth().contact_forces.values())
        assert fz == pytest.approx(sum(masses.values()) * 9.81, rel=2e-3)
    # The inclinometer reads 1.5 deg high on average.
    r_real.reset()
    err = []
    for _ in range(2000):
        r_real.step(0.0, 0.0)
        err.append(r_real.sample_sensors().pitch - r_real.physics.q[2])
    assert math.degrees(np.mean(err)) == pytest.approx(1.5, abs=0.05)


def _drive(nodes_cfg: NodesConfig, torques: list[tuple[float, float]]):
    """Open-loop torques through a loopback bus in lockstep; per tick the hip/knee counts the
    controller read and the torque the motors applied (after the SYNC's physics step)."""
    bus = BusConfig(interface="loopback", channel=f"real-{next(_n)}")
    robot = SimRobot(seed=3)
    sim = SimNodes(robot, open_bus(bus), nodes_cfg)
    cpr = robot.cfg.sensors.encoder.counts_per_rev
    iface = RobotInterface(open_bus(bus), InterfaceConfig(counts_per_rev=cpr, deadline=0.05), local=sim)
    counts, applied = [], []
    try:
        for tau in torques:
            r = iface.tick()
            assert r.complete
            counts.append((r.hip.counts, r.knee.counts, r.pitch.pitch))
            applied.append(robot.physics.tau_applied)
            iface.send_command(*tau, enable=True)
            sim.pump()
    finally:
        iface.close()
        sim.port.close()
    return counts, applied


def _torques(n: int) -> list[tuple[float, float]]:
    rng = np.random.default_rng(5)
    return [(round(float(h), 2), round(float(k), 2)) for h, k in rng.uniform(-8.0, 8.0, size=(n, 2))]


def test_sensor_latency_delays_what_the_frames_carry_by_whole_ticks():
    torques = _torques(300)
    c0, a0 = _drive(NodesConfig(), torques)
    c2, a2 = _drive(NodesConfig(sensor_latency_ticks=2), torques)
    assert a2 == a0                                      # the motors see the same commands
    assert c2[2:] == c0[:-2]                             # frames two ticks behind, bit for bit
    assert c0[2:] != c0[:-2]                             # and the robot did move
    assert c2[0] == c2[1] == c2[2]                       # after a reset: the oldest sample held


def test_command_latency_delays_the_motors_by_whole_ticks():
    torques = _torques(300)
    _, a0 = _drive(NodesConfig(), torques)
    _, a1 = _drive(NodesConfig(command_latency_ticks=1), torques)
    # tau_applied at tick k is the command of tick k-1 without latency, of tick k-2 with one.
    assert a0[1:] == [pytest.approx(t, abs=0.006) for t in torques[:-1]]
    assert a1[2:] == [pytest.approx(t, abs=0.006) for t in torques[:-2]]
    assert a0[0] == a1[0] == a1[1] == (0.0, 0.0)         # nothing commanded yet reaches the motors


def test_a_driver_fault_cuts_the_torque_at_once_whatever_the_command_latency():
    torques = _torques(60)
    bus = BusConfig(interface="loopback", channel=f"real-{next(_n)}")
    robot = SimRobot(seed=3)
    sim = SimNodes(robot, open_bus(bus), NodesConfig(command_latency_ticks=5))
    cpr = robot.cfg.sensors.encoder.counts_per_rev
    iface = RobotInterface(open_bus(bus), InterfaceConfig(counts_per_rev=cpr, deadline=0.05), local=sim)
    try:
        for k, tau in enumerate(torques):
            if k == 30:
                sim.faults.inject("motor_driver", "driver_fault", count=10)
            iface.tick()
            if k == 30:
                assert robot.physics.tau_applied == (0.0, 0.0)   # the tick the fault came in
            elif k == 29:
                assert robot.physics.tau_applied != (0.0, 0.0)
            iface.send_command(*tau, enable=True)
    finally:
        iface.close()
        sim.port.close()


def test_a_bad_latency_stops_start_up_naming_file_and_key(tmp_path):
    text = default_path("sim-real.toml").read_text().replace("sensor_latency_ticks = 2", "sensor_latency_ticks = -1")
    bad = tmp_path / "sim.toml"
    bad.write_text(text)
    (tmp_path / "robot-real.toml").write_text(default_path("robot-real.toml").read_text())
    with pytest.raises(ConfigError, match=r"sim\.toml.*nodes\.sensor_latency_ticks"):
        load_sim_config(bad)


def test_robot_real_differs_from_robot_toml_only_where_it_says():
    """robot-real.toml is robot.toml with the listed changes: a change to robot.toml that is
    not carried over shows here."""
    import tomllib

    def flat(d, prefix=""):
        out = {}
        for k, v in d.items():
            out.update(flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
        return out

    nominal = flat(tomllib.loads(default_path("robot.toml").read_text()))
    real = flat(tomllib.loads(default_path("robot-real.toml").read_text()))
    changed = {k for k in nominal.keys() | real.keys() if nominal.get(k) != real.get(k)}
    assert changed == {
        "mass_scale.link1", "mass_scale.link2", "mass_scale.link3",
        "joints.hip.viscous", "joints.hip.coulomb", "joints.knee.viscous", "joints.knee.coulomb",
        "contact.friction",
        "sensors.inclinometer.bandwidth_hz", "sensors.inclinometer.pitch_noise_deg",
        "sensors.inclinometer.pitch_bias_deg", "sensors.inclinometer.rate_noise_deg_s",
        "sensors.inclinometer.rate_bias_deg_s", "sensors.encoder.zero_offset_deg",
    }
