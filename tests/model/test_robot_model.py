"""The robot's model: read from robot.toml and its URDF alone, the simulator's tables left unread;
its plain-float chain agrees with Pinocchio's kinematics on the same URDF."""

from __future__ import annotations

import math

import numpy as np
import pytest

from standup.config.loader import ConfigError
from standup.drivers.kinematics import Kinematics
from standup.model.chain import PlanarChain
from standup.model.robot import load_robot_model


def test_the_bundled_robot():
    robot = load_robot_model()
    assert robot.torque_limit == 24.0 and robot.counts_per_rev > 0 and robot.stop_stiffness == 300.0
    assert [lp.name for lp in robot.urdf.links] == ["link3", "link2", "link1"]
    assert robot.total_length == Kinematics(robot.urdf.path).heights(0.0, 0.0, 0.0)[0] == 0.7   # Pinocchio's head


def test_the_simulator_tables_are_not_read(config_copy):
    # A contact table the simulator refuses leaves the robot's model as it was: the hardware
    # path does not depend on it.
    path = config_copy("robot.toml", r"^normal_stiffness = .*$", "normal_stiffness = -1.0")
    assert load_robot_model(path).counts_per_rev == load_robot_model().counts_per_rev
    path = config_copy("robot.toml", r"^damping = 3.0 .*$", "damping = -1.0")      # the stops' damping
    assert load_robot_model(path).stop_stiffness == load_robot_model().stop_stiffness


@pytest.mark.parametrize("pattern, replacement, key", [
    (r"^counts_per_rev = .*$", "counts_per_rev = 3", "sensors.encoder.counts_per_rev"),
    (r"^torque_limit = .*$", "", "torque_limit"),
    (r"^urdf = .*$", 'urdf = "absent.urdf"', "-"),
    (r"^stiffness = 300.0 .*$", "stiffness = -1.0", "joint_stops.stiffness"),
    (r"^stiffness = 300.0 .*$", "", "joint_stops.stiffness"),
])
def test_a_bad_robot_constant_names_the_key(config_copy, pattern, replacement, key):
    path = config_copy("robot.toml", pattern, replacement)
    with pytest.raises(ConfigError) as e:
        load_robot_model(path)
    assert e.value.key == key


def test_the_chain_matches_pinocchio_at_random_postures():
    robot = load_robot_model()
    chain, kin = PlanarChain(robot.urdf), Kinematics(robot.urdf.path)
    masses = tuple(lp.mass for lp in robot.urdf.links)
    rng = np.random.default_rng(4)
    for _ in range(50):
        pitch, hip, knee = rng.uniform(-math.pi, math.pi, 3).tolist()
        x, z = rng.uniform(-1.0, 1.0, 2).tolist()
        want = kin.places(pitch, hip, knee, x, z)
        o = chain.origins((x, z, pitch, knee, hip))
        for name in ("toe", "heel", "knee_point", "hip_point", "head"):
            assert chain.point(o, name) == pytest.approx(want[name], abs=1e-12), name
        assert chain.theta_m((x, z, pitch, knee, hip), masses) == pytest.approx(
            kin.theta_m(pitch, hip, knee), abs=1e-12)
