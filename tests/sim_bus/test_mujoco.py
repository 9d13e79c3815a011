"""The MuJoCo engine behind the simulated robot (sim_bus/mujoco_physics.py): generated from the
URDF, the same rigid body as the project's physics, the same start, the same interface.

Tolerances against the project's own physics, where the contact laws differ by design
(MuJoCo's soft constraints vs the penalty springs of robot.toml):
- rigid-body accelerations with contact off: 1e-9 (the same model, two solvers);
- the settled lying pose: within 0.5 deg in pitch, hip and knee;
- a straight robot tipped 25 deg from upright, the joints servoed straight: its head touches
  down within 5 % of the same time.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from standup.config.loader import ConfigError
from standup.sim_bus import planar
from standup.sim_bus.robot import SERVO_B, SERVO_K, SimRobot

mujoco = pytest.importorskip("mujoco")


def servo_straight(robot: SimRobot) -> None:
    q, v = robot.physics.q, robot.physics.v
    robot.step(-SERVO_K * q[4] - SERVO_B * v[4], -SERVO_K * q[3] - SERVO_B * v[3])


@pytest.mark.parametrize("masses", [None, {"link1": 1.3, "link2": 2.9, "link3": 0.6}])
def test_accelerations_equal_the_projects_step_without_contact(robot_config, masses):
    ours, theirs = SimRobot(robot_config), SimRobot(robot_config, engine="mujoco")
    changes = {"contact_enabled": False, "viscous": {"hip": 0.4, "knee": 0.2}}
    if masses:
        changes["masses"] = masses
    for r in (ours, theirs):
        r.set_params(**changes)
    ph = ours.physics
    rng = np.random.default_rng(4)
    for _ in range(100):
        q, v = rng.uniform(-2.5, 2.5, 5), rng.uniform(-4.0, 4.0, 5)
        tau_hip, tau_knee = rng.uniform(-24.0, 24.0, 2)
        theirs.physics.set_state(list(q), list(v))
        got = theirs.physics.accelerations(tau_hip, tau_knee)
        gen = np.zeros(5)
        gen[3] = tau_knee - 0.2 * v[3]
        gen[4] = tau_hip - 0.4 * v[4]
        want = planar.accelerations(np.concatenate((q, v)), ph._bodies, ph.params.gravity,
                                    ph.sign_knee, ph.sign_hip, gen)
        assert np.max(np.abs(got - want)) < 1e-9


def test_the_model_is_the_urdfs(robot_config):
    """Masses, inertias and contact points come from robot.urdf through MuJoCo's importer."""
    ph = SimRobot(robot_config, engine="mujoco").physics
    m, d = ph.mj_model, ph.mj_data
    for link in robot_config.model.links:
        i = m.body(link.name).id
        assert m.body_mass[i] == pytest.approx(link.mass, rel=1e-12)
        assert m.body_inertia[i][1] == pytest.approx(link.inertia, rel=1e-12)
        assert m.body_ipos[i][2] == pytest.approx(link.com, rel=1e-12)
    rng = np.random.default_rng(1)
    for _ in range(10):
        ph.set_state(list(rng.uniform(-2.0, 2.0, 5)))
        mujoco.mj_kinematics(m, d)
        pts = ph.points()
        for name in ph.contact_names:
            x, _, z = d.geom_xpos[m.geom(name).id]
            assert (x, z) == pytest.approx((pts.x[name], pts.z[name]), abs=1e-12)


def test_it_settles_into_the_same_lying_pose(robot_config):
    ours, theirs = SimRobot(robot_config).truth(), SimRobot(robot_config, engine="mujoco").truth()
    for key in ("pitch", "hip", "knee", "theta_m"):
        assert math.degrees(abs(getattr(ours, key) - getattr(theirs, key))) < 0.5, key
    assert theirs.contacts == ours.contacts          # propped on toe, hip and head
    assert sum(f[1] for f in theirs.contact_forces.values()) == pytest.approx(
        sum(robot_config.model.links[i].mass for i in range(3)) * 9.81, rel=2e-3)


def test_a_tipped_robot_falls_in_the_same_time(robot_config):
    times = []
    for engine in ("builtin", "mujoco"):
        robot = SimRobot(robot_config, engine=engine)
        robot.set_state([0.0, 3e-3, math.radians(25.0), 0.0, 0.0])
        for k in range(3000):
            servo_straight(robot)
            if robot.truth().contacts["head"]:
                times.append((k + 1) * robot.dt)
                break
    assert len(times) == 2, times
    assert times[1] == pytest.approx(times[0], rel=0.05)


def test_snapshot_and_restore_continue_exactly(robot_config):
    robot = SimRobot(robot_config, engine="mujoco", seed=3)
    for _ in range(300):
        robot.step(20.0, -10.0)
    snap = robot.snapshot()
    runs = []
    for _ in range(2):
        robot.restore(snap)
        for _ in range(200):
            robot.step(-15.0, 5.0)
        runs.append((robot.physics.save(), robot.sample_sensors()))
    assert runs[0] == runs[1]


def test_penalty_spring_parameters_are_refused_and_nothing_changes(robot_config):
    robot = SimRobot(robot_config, engine="mujoco")
    before = robot.physics.params
    with pytest.raises(ValueError, match="normal_stiffness: not a parameter of MuJoCo"):
        robot.set_params(friction=0.3, normal_stiffness=1e5)
    assert robot.physics.params == before
    robot.set_params(friction=0.3, coulomb={"hip": 0.4})
    m = robot.physics.mj_model
    assert m.geom_friction[m.geom("toe").id, 0] == 0.3
    assert m.dof_frictionloss[m.joint("hip").dofadr[0]] == 0.4


def test_sim_config_chooses_the_engine(tmp_path):
    from standup.config import default_path
    from standup.daemon.cli.sim_config import load_sim_config
    from standup.sim_bus.mujoco_physics import MujocoPhysics
    from standup.sim_bus.physics import Physics

    sim, _ = load_sim_config(default_path("sim-mujoco.toml"))
    assert isinstance(sim.make_robot().physics, MujocoPhysics) and sim.mujoco.timeconst == 0.005
    sim, _ = load_sim_config(default_path("sim.toml"))
    assert type(sim.make_robot().physics) is Physics
    text = default_path("sim-mujoco.toml").read_text()
    for bad, key in ((text.replace('physics = "mujoco"', 'physics = "bullet"'), "physics"),
                     (text.replace("timeconst = 0.005", "timeconst = -1.0"), "mujoco.timeconst"),
                     (text.replace("cone = ", "con = "), "mujoco.con")):
        path = tmp_path / "sim.toml"
        path.write_text(bad.replace('robot = "robot.toml"', f'robot = "{default_path("robot.toml")}"'))
        with pytest.raises(ConfigError) as e:
            load_sim_config(path)
        assert str(path) in str(e.value) and key in str(e.value)
