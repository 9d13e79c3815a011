"""The offline environment's compiled ticks (sim_bus.ticks) against its Python ticks: the same
observations and the same state of every object after every learning step, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from standup.learning.episode import DisturbedServoCommand, ServoCommand
from standup.sim_bus.learning_env import Randomization, SimLearningEnv


def _state(env: SimLearningEnv) -> str:
    """Everything the next ticks depend on or a reader may look at, as text (repr keeps every
    float's bits, -0.0 and None apart)."""
    e, j, s = env.estimator, env.trial.judge, env.robot.sensors
    return repr((
        env.robot.physics.save(), s._pitch_f, s._rate_f, s._i, e.hip.k_last, e.hip.angle_last, e.hip.rate,
        e.hip.samples, e.knee.k_last, e.knee.angle_last, e.knee.rate, e.knee.samples, e.pitch, e.pitch_rate,
        e.pitch_samples, env.k_tick, env.trial._since, env.trial.outcome, j.outcome, j.risen, j._hip_up,
        j._head_up, [(r.value, r._since) for r in j._readings], j._theta_m.turns, j._theta_m._last,
        j._airborne_since, j._upright_since, list(env._samples), list(env._torques), env.kin._above))


ROUTE = Randomization(mass=0.2, viscous=(0.05, 0.8), coulomb=(0.0, 0.6), friction=(0.6, 1.0),
                      contact_stiffness=(1e4, 2e5), contact_damping=(150.0, 500.0), pitch_bias_deg=(-2.0, 2.0),
                      pitch_noise_deg=(0.0, 0.3), rate_noise_deg_s=(0.0, 3.0), inclinometer_hz=(40.0, 100.0),
                      start_jitter_deg=3.0, sensor_latency_ticks=(0, 2), command_latency_ticks=(0, 1))


@pytest.mark.parametrize("kind", ["nominal", "randomised", "one_joint", "disturbed"])
def test_compiled_ticks_give_the_python_ticks_numbers(kind):
    def make(compiled: bool) -> SimLearningEnv:
        env = SimLearningEnv(seed=4, one_joint=kind == "one_joint",
                             randomization=ROUTE if kind == "randomised" else None)
        env.compiled = compiled
        return env

    py, fast = make(False), make(True)
    rng = np.random.default_rng(7)
    steps = 0
    for _ in range(6):
        obs = [py.reset(), fast.reset()]
        assert _state(py) == _state(fast)
        for _ in range(150):
            goal, fb = rng.uniform((-2.6, 0.0), (0.0, 0.45)), rng.normal(0.0, 0.5, 2)
            if kind == "disturbed":
                cmd = DisturbedServoCommand(*goal, *fb, *rng.normal(0.0, 2.0, 2))
            else:
                cmd = ServoCommand(*goal, *fb)
            obs = [py.advance(cmd), fast.advance(cmd)]
            a, b = obs
            assert (a.t, a.x.tobytes(), a.theta_m, a.head_height, a.outcome) == (
                b.t, b.x.tobytes(), b.theta_m, b.head_height, b.outcome)
            assert _state(py) == _state(fast)
            steps += 1
            if a.outcome is not None:
                break
    assert steps > 300
