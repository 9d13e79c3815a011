"""Sensor models of the simulated robot, each sampled once per tick.

- Joint encoders: an angle in rad becomes an integer count,
  `round((angle + zero_offset) * counts_per_rev / 2 pi)` (quantisation step 2 pi / counts_per_rev,
  error uniform in +-half a step; zero_offset: `[sensors.encoder] zero_offset_deg`, the count a
  straight joint reports, 0 unless the robot's config sets one).
- Inclinometer on link3: pitch theta0 and pitch rate, each through a first-order low-pass of
  bandwidth f_c (discretised exactly: y += (1 - exp(-2 pi f_c dt)) (u - y)), plus a constant
  bias and white Gaussian noise of the configured standard deviation.

Random numbers come from a numpy Generator seeded by the caller, drawn in blocks (one numpy
call per 4096 ticks rather than two per tick), so a run is reproducible and cheap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from standup.sim_bus.config import Sensors

_BLOCK = 4096


@dataclass(slots=True)
class SensorSample:
    """What the robot's sensors report at one tick (raw units of the devices)."""

    hip_counts: int
    knee_counts: int
    pitch: float          # rad
    pitch_rate: float     # rad/s


def angle_to_counts(angle: float, counts_per_rev: int) -> int:
    """Encoder count of a joint angle (rad)."""
    return int(round(angle * counts_per_rev / (2.0 * math.pi)))


def counts_to_angle(counts: int, counts_per_rev: int) -> float:
    """Joint angle (rad) of an encoder count."""
    return counts * (2.0 * math.pi) / counts_per_rev


class SensorModel:
    """Encoders and inclinometer; `sample()` once per tick of length `dt` seconds."""

    def __init__(self, cfg: Sensors, dt: float, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        inc = cfg.inclinometer
        self.alpha = 1.0 - math.exp(-2.0 * math.pi * inc.bandwidth_hz * dt)
        self.pitch_noise = math.radians(inc.pitch_noise_deg)
        self.pitch_bias = math.radians(inc.pitch_bias_deg)
        self.rate_noise = math.radians(inc.rate_noise_deg_s)
        self.rate_bias = math.radians(inc.rate_bias_deg_s)
        self.hip_offset, self.knee_offset = (math.radians(d) for d in cfg.encoder.zero_offset_deg)
        # the block as drawn (the compiled ticks read it, sim_bus.ticks) and as floats
        self.block = np.zeros(0)
        self._noise: list[float] = []
        self._i = 0
        self._pitch_f: float | None = None
        self._rate_f = 0.0

    def reset(self, pitch: float, pitch_rate: float) -> None:
        """Start the inclinometer's filters at the given true values (the robot at rest)."""
        self._pitch_f = pitch
        self._rate_f = pitch_rate

    def reseed(self, rng: np.random.Generator) -> None:
        """Draw the noise from `rng` from now on (the block drawn before is dropped): trials
        that are to be compared on the same robot see the same noise too."""
        self.rng = rng
        self.block, self._noise, self._i = np.zeros(0), [], 0

    def next_block(self) -> None:
        """Draw the next block of normal draws (the last one is used up)."""
        self.block = self.rng.standard_normal(_BLOCK)
        self._noise, self._i = self.block.tolist(), 0

    def _normal_pair(self) -> tuple[float, float]:
        i = self._i
        if i + 2 > len(self._noise):
            self.next_block()
            i = 0
        self._i = i + 2
        return self._noise[i], self._noise[i + 1]

    def sample(self, hip: float, knee: float, pitch: float, pitch_rate: float) -> SensorSample:
        """Sample all sensors given the true joint angles, pitch (rad) and pitch rate (rad/s)."""
        cpr = self.cfg.encoder.counts_per_rev
        if self._pitch_f is None:
            self.reset(pitch, pitch_rate)
        self._pitch_f += self.alpha * (pitch - self._pitch_f)  # type: ignore[operator]
        self._rate_f += self.alpha * (pitch_rate - self._rate_f)
        n1, n2 = self._normal_pair()
        return SensorSample(
            hip_counts=angle_to_counts(hip + self.hip_offset, cpr),
            knee_counts=angle_to_counts(knee + self.knee_offset, cpr),
            pitch=self._pitch_f + self.pitch_bias + self.pitch_noise * n1,  # type: ignore[operator]
            pitch_rate=self._rate_f + self.rate_bias + self.rate_noise * n2,
        )
