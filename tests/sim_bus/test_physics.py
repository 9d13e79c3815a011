"""The simulated robot's physics: conservation, contact, standing, friction, mass overrides.

One suite over both engines (`engine`: the project's own and MuJoCo's, sim_bus/mujoco_physics.py):
the same robot must behave as physics says on either."""

from __future__ import annotations

import math

import numpy as np
import pytest

from standup.sim_bus.robot import SERVO_B, SERVO_K, SimRobot


@pytest.fixture(params=["builtin", "mujoco"])
def engine(request) -> str:
    if request.param == "mujoco":
        pytest.importorskip("mujoco")
    return request.param


def hold(robot: SimRobot, seconds: float, hip: float = 0.0, knee: float = 0.0) -> None:
    """PD-hold the joints (the servo part of eq. 3.18) for `seconds`."""
    for _ in range(int(round(seconds / robot.dt))):
        t = robot.physics
        q, v = t.q, t.v
        robot.step(SERVO_K * (hip - q[4]) - SERVO_B * v[4], SERVO_K * (knee - q[3]) - SERVO_B * v[3])


def passive(robot: SimRobot, **overrides) -> SimRobot:
    robot.set_params(contact_enabled=False, viscous={"hip": 0.0, "knee": 0.0}, **overrides)
    return robot


def total_energy(robot: SimRobot) -> float:
    ke, pe = robot.physics.energy()
    return ke + pe


def test_kinematics_match_pinocchio(robot_config, engine):
    import pinocchio as pin

    robot = SimRobot(robot_config, engine=engine)
    q = [0.1, 0.3, 1.2, -0.7, 0.4]     # x, z, pitch, hip, knee
    robot.set_state(q)
    ph = robot.physics
    names = ("toe", "heel", "knee_point", "hip_point", "head")
    pts = ph.points(names)
    pin.forwardKinematics(ph.model, ph.data, np.array(ph.q))
    pin.updateFramePlacements(ph.model, ph.data)
    for n in names:
        p = ph.data.oMf[ph.model.getFrameId(n)].translation
        assert pts.x[n] == pytest.approx(p[0], abs=1e-12)
        assert pts.z[n] == pytest.approx(p[2], abs=1e-12)
    com = pin.centerOfMass(ph.model, ph.data, np.array(ph.q))
    assert ph.com() == pytest.approx((com[0], com[2]), abs=1e-12)


def test_energy_conserved_without_gravity_contact_or_friction(robot_config, engine):
    robot = passive(SimRobot(robot_config, engine=engine), gravity=0.0)
    robot.set_state([0.0, 1.0, 0.3, -0.4, 0.5], [0.2, 0.1, 1.5, -0.5, 0.4])
    e0 = total_energy(robot)
    worst = 0.0
    for _ in range(2000):
        robot.step(0.0, 0.0)
        worst = max(worst, abs(total_energy(robot) - e0))
    assert e0 > 0.5
    assert worst / e0 < 0.005


def test_energy_conserved_in_free_fall(robot_config, engine):
    robot = passive(SimRobot(robot_config, engine=engine))
    robot.set_state([0.0, 30.0, 0.3, -0.4, 0.5], [0.0, 0.0, 1.5, -3.0, 2.0])
    e0 = total_energy(robot)
    ke0, _ = robot.physics.energy()
    worst = 0.0
    for _ in range(2000):
        robot.step(0.0, 0.0)
        worst = max(worst, abs(total_energy(robot) - e0))
    ke_end, _ = robot.physics.energy()
    assert ke_end > ke0 + 100.0             # it really fell: 2 s of gravity
    assert worst / ke_end < 0.005           # drift against the energy exchanged


def test_lying_robot_stays_at_rest(robot_config, engine):
    robot = SimRobot(robot_config, engine=engine)
    start = robot.physics.points()
    hold(robot, 2.0)     # the servo that held it straight while it settled
    end = robot.physics.points()
    moved = max(math.hypot(end.x[n] - start.x[n], end.z[n] - start.z[n]) for n in start.x)
    assert moved < 1e-3
    assert max(abs(v) for v in robot.physics.v) < 1e-3
    # lying on its front: toe, hip and head on the ground, pitch near 100 deg (docs/DESIGN.md)
    t = robot.truth()
    assert 95.0 < math.degrees(t.pitch) < 110.0
    assert 90.0 < math.degrees(t.theta_m) < 105.0
    assert t.contacts["toe"] and t.contacts["hip_point"] and t.contacts["head"]


def test_dropped_robot_settles_with_small_penetration(robot_config, engine):
    robot = SimRobot(robot_config, engine=engine)
    robot.set_state([0.0, 0.3, math.pi / 2, 0.0, 0.0])
    worst = 0.0
    for _ in range(3000):
        robot.step(0.0, 0.0)
        worst = max(worst, -min(robot.physics.points().z.values()))
    final = -min(robot.physics.points().z.values())
    assert worst < 0.010            # during the impact of a 0.3 m drop
    assert final < 0.002            # at rest
    assert max(abs(v) for v in robot.physics.v) < 1e-2
    # at rest the ground carries the whole weight
    fz = sum(f[1] for f in robot.truth().contact_forces.values())
    assert fz == pytest.approx(sum(robot.physics.params.masses.values()) * 9.81, rel=1e-3)


def test_upright_robot_stands_and_topples_when_pushed(robot_config, engine):
    robot = SimRobot(robot_config, engine=engine)
    robot.set_state([0.0, 5e-4, 0.0, 0.0, 0.0])
    hold(robot, 3.0)
    t = robot.truth()
    assert abs(t.x) < 1e-4 and abs(math.degrees(t.pitch)) < 1.0
    assert abs(math.degrees(t.theta_m)) < 5.0
    assert t.head_height > 0.69
    assert t.contacts["toe"] and t.contacts["heel"] and not t.contacts["head"]
    # a small push is absorbed ...
    robot.set_state([0.0, 5e-4, 0.0, 0.0, 0.0], [0.0, 0.0, 0.3, 0.0, 0.0])
    hold(robot, 3.0)
    assert robot.truth().head_height > 0.69
    # ... a large one topples it onto its front
    robot.set_state([0.0, 5e-4, 0.0, 0.0, 0.0], [0.0, 0.0, 1.5, 0.0, 0.0])
    hold(robot, 3.0)
    t = robot.truth()
    assert t.head_height < 0.01 and t.contacts["head"]
    assert math.degrees(t.theta_m) > 80.0


def _hip_inverse_inertia(robot: SimRobot) -> float:
    import pinocchio as pin

    ph = robot.physics
    m = pin.crba(ph.model, ph.data, np.array(ph.q))
    m = np.triu(m) + np.triu(m, 1).T
    return float(np.linalg.inv(m)[4, 4])


def test_viscous_hip_friction_decays_like_exponential(robot_config, engine):
    b = 0.5
    robot = passive(SimRobot(robot_config, engine=engine), gravity=0.0)
    robot.set_params(viscous={"hip": b, "knee": 0.0})
    robot.set_state([0.0, 1.0, 0.0, -0.5, 0.3], [0.0, 0.0, 0.0, 0.2, 0.0])
    minv = _hip_inverse_inertia(robot)
    t_end = 0.1
    for _ in range(int(t_end / robot.dt)):
        robot.step(0.0, 0.0)
    # Free system, zero momentum: the hip's relative rate decays as exp(-b (M^-1)_hh t)
    # while the posture changes little.
    expected = 0.2 * math.exp(-b * minv * t_end)
    assert robot.truth().hip_rate == pytest.approx(expected, rel=0.03)
    # and without friction it keeps (nearly) its speed
    free = passive(SimRobot(robot_config, engine=engine), gravity=0.0)
    free.set_state([0.0, 1.0, 0.0, -0.5, 0.3], [0.0, 0.0, 0.0, 0.2, 0.0])
    for _ in range(int(t_end / free.dt)):
        free.step(0.0, 0.0)
    assert abs(free.truth().hip_rate) > 1.5 * abs(robot.truth().hip_rate)


def test_coulomb_hip_friction_stops_the_joint_in_finite_time(robot_config, engine):
    fc = 0.5
    robot = passive(SimRobot(robot_config, engine=engine), gravity=0.0)
    robot.set_params(coulomb={"hip": fc, "knee": 0.0})
    robot.set_state([0.0, 1.0, 0.0, -0.5, 0.3], [0.0, 0.0, 0.0, 0.5, 0.0])
    minv = _hip_inverse_inertia(robot)
    t_stop = 0.5 / (fc * minv)          # constant deceleration fc (M^-1)_hh
    rates = []
    for _ in range(int(2 * t_stop / robot.dt)):
        robot.step(0.0, 0.0)
        rates.append(robot.truth().hip_rate)
    half = rates[int(0.5 * t_stop / robot.dt)]
    assert half == pytest.approx(0.25, rel=0.1)         # linear, not exponential, decay
    assert abs(rates[-1]) < 0.02                         # and stopped, not creeping


def test_mass_override_changes_weight_and_motion(robot_config, engine):
    robot = SimRobot(robot_config, engine=engine)
    robot.set_params(masses={"link2": 5.0})
    robot.reset()                       # settles again under the new masses
    hold(robot, 0.5)
    fz = sum(f[1] for f in robot.truth().contact_forces.values())
    assert fz == pytest.approx((0.85 + 5.0 + 0.46) * 9.81, rel=1e-3)
    # a heavier upper body sags further under the same servo, standing
    sag = []
    for m1 in (0.85, 1.7):
        r = SimRobot(robot_config, engine=engine)
        r.set_params(masses={"link1": m1})
        r.set_state([0.0, 5e-4, 0.0, -0.6, 0.0])
        hold(r, 2.0, hip=-0.6)
        sag.append(r.truth().hip + 0.6)
    assert abs(sag[1]) > 1.8 * abs(sag[0]) > 0


def test_bad_runtime_parameters_change_nothing(robot_config, engine):
    robot = SimRobot(robot_config, engine=engine)
    before = (dict(robot.physics.params.masses), robot.physics.params.friction)
    with pytest.raises(ValueError, match="masses"):
        robot.set_params(masses={"link9": 1.0})
    with pytest.raises(ValueError, match="masses"):
        robot.set_params(friction=0.3, masses={"link1": -1.0})
    with pytest.raises(ValueError, match="unknown physical parameter"):
        robot.set_params(wind=3.0)
    assert (dict(robot.physics.params.masses), robot.physics.params.friction) == before


def test_torque_is_saturated(robot_config, engine):
    robot = SimRobot(robot_config, engine=engine)
    robot.step(100.0, -100.0)
    assert robot.truth().tau == (24.0, -24.0)
    robot.step(float("nan"), 1.0)
    assert robot.truth().tau == (0.0, 0.0)


def test_one_kinematics_pass_gives_theta_m_and_heights():
    import pinocchio as pin

    from standup.drivers.kinematics import Kinematics

    kin = Kinematics()
    m, d = kin.model, kin.data
    for pitch, hip, knee in ((1.5, 0.0, 0.0), (1.2, -1.7, 0.3), (0.1, -0.4, 0.2)):
        theta_m, head, hip_h = kin.task_state(pitch, hip, knee)
        # the reference, straight from Pinocchio: frames and centre of mass of the posture
        q = np.array([0.0, 0.0, pitch, knee, hip])
        pin.forwardKinematics(m, d, q)
        pin.updateFramePlacements(m, d)
        z = {n: d.oMf[m.getFrameId(n)].translation.copy() for n in ("toe", "heel", "head", "hip_point")}
        foot = 0.5 * (z["toe"] + z["heel"])
        com = pin.centerOfMass(m, d, q)
        assert theta_m == pytest.approx(math.atan2(com[0] - foot[0], com[2] - foot[2]), abs=1e-12)
        assert (head, hip_h) == pytest.approx((z["head"][2] - foot[2], z["hip_point"][2] - foot[2]), abs=1e-12)
        assert kin.theta_m(pitch, hip, knee) == theta_m and kin.heights(pitch, hip, knee) == (head, hip_h)


def test_estimator_feed_then_estimate_is_update():
    from standup.drivers.estimator import StateEstimator

    a, b = StateEstimator(0.001, 16384), StateEstimator(0.001, 16384)
    readings = [(0, 100, -20, 1.5, 0.1), (1, 104, -22, 1.49, 0.2), (3, None, -30, None, None), (4, 120, -31, 1.4, 0.3)]
    for k, *r in readings:
        b.feed(k, *r)
        assert b.estimate(k) == a.update(k, *r)
