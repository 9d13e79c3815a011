"""Sensor models: encoder quantisation, inclinometer noise statistics, reproducibility."""

from __future__ import annotations

import math

import numpy as np
import pytest

from standup.sim_bus.config import load_robot_config
from standup.sim_bus.robot import SimRobot
from standup.sim_bus.sensors import SensorModel, angle_to_counts, counts_to_angle


def test_encoder_quantisation_error_is_uniform_within_half_a_count(robot_config):
    cpr = robot_config.sensors.encoder.counts_per_rev
    step = 2 * math.pi / cpr
    angles = np.random.default_rng(0).uniform(-2.6, 2.6, 20000)
    err = np.array([counts_to_angle(angle_to_counts(a, cpr), cpr) - a for a in angles])
    assert np.max(np.abs(err)) <= step / 2 + 1e-12
    assert np.std(err) == pytest.approx(step / math.sqrt(12), rel=0.03)   # uniform quantisation noise
    assert abs(np.mean(err)) < step / 50


def test_inclinometer_noise_and_bias_match_config(config_copy):
    config_copy("robot.toml", r"^pitch_bias_deg = .*$", "pitch_bias_deg = 1.5")
    config_copy("robot.toml", r"^rate_bias_deg_s = .*$", "rate_bias_deg_s = -2.0")
    cfg = load_robot_config(config_copy.dir / "robot.toml")
    inc = cfg.sensors.inclinometer
    model = SensorModel(cfg.sensors, cfg.physics.dt, np.random.default_rng(7))
    pitch, rate = 1.2, 0.0
    model.reset(pitch, rate)
    samples = np.array([(s.pitch, s.pitch_rate) for s in (model.sample(0.0, 0.0, pitch, rate) for _ in range(40000))])
    assert np.mean(samples[:, 0]) - pitch == pytest.approx(math.radians(1.5), abs=1e-4)
    assert np.std(samples[:, 0]) == pytest.approx(math.radians(inc.pitch_noise_deg), rel=0.03)
    assert np.mean(samples[:, 1]) == pytest.approx(math.radians(-2.0), abs=2e-4)
    assert np.std(samples[:, 1]) == pytest.approx(math.radians(inc.rate_noise_deg_s), rel=0.03)
    # white: successive noise samples uncorrelated
    n = samples[:, 0] - samples[:, 0].mean()
    assert abs(np.corrcoef(n[:-1], n[1:])[0, 1]) < 0.03


def test_inclinometer_bandwidth_is_first_order(config_copy):
    config_copy("robot.toml", r"^bandwidth_hz = .*$", "bandwidth_hz = 5.0")
    cfg = load_robot_config(config_copy.dir / "robot.toml")
    fc = cfg.sensors.inclinometer.bandwidth_hz
    model = SensorModel(cfg.sensors, cfg.physics.dt, np.random.default_rng(0))
    model.pitch_noise = 0.0
    model.reset(0.0, 0.0)
    # a step of the true pitch reaches 1 - 1/e after tau = 1 / (2 pi fc)
    tau_ticks = int(round(1.0 / (2 * math.pi * fc) / cfg.physics.dt))
    out = [model.sample(0.0, 0.0, 1.0, 0.0).pitch for _ in range(10 * tau_ticks)]
    assert out[tau_ticks - 1] == pytest.approx(1 - math.exp(-1), abs=0.01)
    assert out[-1] == pytest.approx(1.0, abs=1e-3)


def _run(seed: int, ticks: int = 1500) -> list[tuple]:
    robot = SimRobot(seed=seed)
    out = []
    for k in range(ticks):
        robot.step(3.0 * math.sin(k * 0.01), -2.0)
        s = robot.sample_sensors()
        out.append((s.hip_counts, s.knee_counts, s.pitch, s.pitch_rate, *robot.physics.q))
    return out


def test_same_seed_same_trajectory_and_readings():
    a, b, c = _run(3), _run(3), _run(4)
    assert a == b
    assert [r[:2] for r in a] == [r[:2] for r in c]      # physics does not depend on the seed
    assert [r[2] for r in a] != [r[2] for r in c]        # the noise does
