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


def test_parameters_and_state_are_read_only_outside_set_params_and_set_state(robot_config):
    import dataclasses

    ph = SimRobot(robot_config).physics
    with pytest.raises(dataclasses.FrozenInstanceError):
        ph.params.friction = 0.1
    with pytest.raises(TypeError):
        ph.params.viscous["hip"] = 1.0
    with pytest.raises(TypeError):
        ph.q[3] = 1.0
    ph.set_params(friction=0.25, viscous={"hip": 1.5})
    assert ph.params.friction == 0.25 and ph.params.viscous["hip"] == 1.5
    assert ph._params[planar.PARAM_NAMES.index("friction")] == 0.25
    assert ph._params[planar.PARAM_NAMES.index("viscous_hip")] == 1.5


def test_contacts_and_touching_follow_the_step(robot_config):
    robot = SimRobot(robot_config)           # lying on its front: toe, hip and head down
    ph = robot.physics
    ph.step(0.0, 0.0)
    assert ph.touching() == (True, False, True, True)
    assert ph.contacts["head"].active and ph.contacts["head"].fz > 0.0
    ph.set_state([0.0, 1.0, 0.0, 0.0, 0.0])  # upright, a metre up: nothing touches
    ph.step(0.0, 0.0)
    assert ph.touching() == (False, False, False, False)
    assert all(not c.active and c.fz == 0.0 for c in ph.contacts.values())


def test_a_part_without_a_contact_point_never_touches(config_copy):
    from standup.sim_bus.config import load_robot_config

    path = config_copy("robot.toml", r'^points = \[.*\]', 'points = ["toe", "heel", "knee_point", "hip_point"]')
    robot = SimRobot(load_robot_config(path))
    assert robot.physics.touching() == (True, False, True, False)


def test_trajectory_matches_the_python_step_it_replaced(robot_config):
    """tests/data/physics_reference.json: 2.5 s from the lying start (servo stand-up attempt,
    contacts making and breaking, then the hip pushed into its stop), recorded every 50 ms by
    tests/data/physics_reference.py with the step in Python floats around pinocchio.aba."""
    import json
    import runpy
    from pathlib import Path

    data = Path(__file__).resolve().parents[1] / "data"
    ref = json.loads((data / "physics_reference.json").read_text())["rows"]
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        runpy.run_path(str(data / "physics_reference.py"), run_name="__main__")
    ours = json.loads(buf.getvalue())["rows"]
    assert len(ours) == len(ref) == 50
    np.testing.assert_allclose(np.array(ours)[:, 1:6], np.array(ref)[:, 1:6], rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.array(ours)[:, 6:], np.array(ref)[:, 6:], rtol=0, atol=1e-7)
    assert max(abs(r[5]) for r in ref) > 2.62        # the hip went past its 150-deg stop
