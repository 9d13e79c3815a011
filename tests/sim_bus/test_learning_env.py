"""The offline learning environment's bus latencies and per-trial robots (sim_bus.learning_env)."""

from __future__ import annotations

import numpy as np
import pytest

from standup.learning.episode import TorqueCommand
from standup.sim_bus.learning_env import Randomization, SimLearningEnv


def _angles(env: SimLearningEnv, steps: int) -> list[tuple[float, float, float]]:
    """The estimator's angles after each tick under a fixed open-loop torque."""
    env.reset()
    out = []
    for _ in range(steps):
        env._tick_torque(TorqueCommand(-6.0, 3.0))
        e = env.estimator
        out.append((e.pitch, e.hip.angle_last, e.knee.angle_last))
    return out


@pytest.mark.parametrize("latency", [1, 2, 5])
def test_sensor_latency_delays_what_the_learner_sees_by_whole_ticks(latency):
    plain = _angles(SimLearningEnv(seed=3), 60)
    late = _angles(SimLearningEnv(seed=3, sensor_latency_ticks=latency), 60)
    # the same motion (open loop), seen `latency` ticks later: the estimator's input is the
    # sample of `latency` ticks ago (the filters' own state aside, the angles are the samples)
    for k in range(latency + 1, 60):
        assert late[k][1:] == pytest.approx(plain[k - latency][1:], abs=1e-12)


@pytest.mark.parametrize("latency", [1, 3])
def test_command_latency_reaches_the_motors_late_and_zero_before(latency):
    env = SimLearningEnv(seed=0, command_latency_ticks=latency)
    env.reset()
    applied = []
    for k in range(6):
        env._tick_torque(TorqueCommand(-2.0 - k, 1.0 + k))
        applied.append(env.robot.physics.tau_applied)
    for k in range(6):
        expect = (0.0, 0.0) if k < latency else (-2.0 - (k - latency), 1.0 + (k - latency))
        assert applied[k] == pytest.approx(expect)


def test_each_trial_draws_its_robot_within_the_ranges():
    r = Randomization(mass=0.1, viscous=(0.05, 0.5), coulomb=(0.0, 0.5), friction=(0.6, 1.0),
                      sensor_latency_ticks=(0, 2), command_latency_ticks=(0, 1))
    env = SimLearningEnv(seed=5, randomization=r)
    masses0 = dict(env._masses0)
    seen = set()
    for _ in range(12):
        env.reset()
        p = env.robot.physics.params
        assert all(0.9 * masses0[n] <= m <= 1.1 * masses0[n] for n, m in p.masses.items())
        assert all(0.05 <= v <= 0.5 for v in p.viscous.values())
        assert all(0.0 <= v <= 0.5 for v in p.coulomb.values()) and 0.6 <= p.friction <= 1.0
        assert 0 <= env.latency[0] <= 2 and 0 <= env.latency[1] <= 1
        seen.add((round(p.masses["link1"], 6), env.latency))
    assert len(seen) == 12
    # the same seed draws the same robots
    again = SimLearningEnv(seed=5, randomization=r)
    again.reset()
    first = SimLearningEnv(seed=5, randomization=r)
    first.reset()
    assert again.robot.physics.params == first.robot.physics.params


def test_no_randomization_keeps_the_configured_robot():
    env = SimLearningEnv(seed=1)
    before = env.robot.physics.params
    env.reset()
    env.reset()
    assert env.robot.physics.params == before and env.latency == (0, 0)
    assert np.isfinite(env.reset().x).all()


def test_a_jittered_start_lies_at_rest_where_the_daemons_reset_leaves_the_robot():
    env = SimLearningEnv(seed=0, randomization=Randomization(start_jitter_deg=3.0))
    starts = []
    for _ in range(4):
        obs = env.reset()
        assert obs.t == 0.0 and obs.outcome is None
        starts.append(np.degrees(obs.x))
    starts = np.array(starts)
    # lying on the front (pitch about 106 deg), joints held near straight by the servo, at rest;
    # not all at one pose
    assert np.all((starts[:, 0] > 104.0) & (starts[:, 0] < 108.0))
    assert np.all(np.abs(starts[:, 1:3]) < 12.0) and np.all(np.abs(starts[:, 3:]) < 5.0)
    assert np.ptp(starts[:, 1]) > 0.05 or np.ptp(starts[:, 2]) > 0.05
    fixed = SimLearningEnv(seed=0)
    a, b = fixed.reset(), fixed.reset()
    assert np.array_equal(a.x[1:3], b.x[1:3])         # no jitter: one pose (the encoders have no noise)
