"""The compiled physics step against Pinocchio's model of the same URDF."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from standup.sim_bus import planar
from standup.sim_bus.robot import SimRobot


@pytest.mark.parametrize("masses", [None, {"link1": 1.9, "link2": 3.1, "link3": 0.6}])
def test_accelerations_match_pinocchio_aba(robot_config, masses):
    robot = SimRobot(robot_config)
    ph = robot.physics
    if masses:
        ph.set_params(masses=masses)
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(200):
        q = rng.uniform(-3.0, 3.0, 5)
        v = rng.uniform(-8.0, 8.0, 5)
        tau = rng.uniform(-30.0, 30.0, 5)
        ours = planar.accelerations(np.concatenate((q, v)), ph._bodies, ph.params.gravity,
                                    ph.sign_knee, ph.sign_hip, tau)
        ref = pin.aba(ph.model, ph.data, q, v, tau)
        worst = max(worst, float(np.max(np.abs(ours - ref)) / (1.0 + np.max(np.abs(ref)))))
    assert worst < 1e-9


def test_step_of_a_free_body_is_pinocchio_semi_implicit_euler(robot_config):
    robot = SimRobot(robot_config)
    ph = robot.physics
    ph.set_params(contact_enabled=False, viscous={"hip": 0.0, "knee": 0.0})
    q0, v0 = [0.1, 0.8, 0.4, -0.3, 0.9], [0.2, -0.1, 1.0, 2.0, -1.5]
    ph.set_state(q0, v0)
    ph.step(3.0, -2.0)
    a = pin.aba(ph.model, ph.data, np.array(q0), np.array(v0), np.array((0.0, 0.0, 0.0, -2.0, 3.0)))
    v1 = np.array(v0) + ph.dt * a
    np.testing.assert_allclose(ph.v, v1, atol=1e-12)
    np.testing.assert_allclose(ph.q, np.array(q0) + ph.dt * v1, atol=1e-12)
