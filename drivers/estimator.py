"""State estimation from the robot's sensors: x = (theta0, theta1, theta2, and their rates).

- Joint angles (theta1 hip, theta2 knee) from encoder counts.
- Joint velocities by numerical differentiation (sec. 3.4: "we derived joint angular velocity
  by numerically differentiating the joint angles"), filtered: a backward difference over the
  actual time since the last valid sample, through a first-order low-pass of cut-off f_c
  ("dirty derivative"). Why: the raw difference of 16384-count encoders at 1 kHz is quantised
  in steps of 0.38 rad/s (22 deg/s); the low-pass trades that noise against delay. Measured
  on the demo's stand-up motion (bench/bench_loop.py, bench/RESULTS.md): RMS error against the
  true rate 7.3 / 11.4 deg/s (hip / knee) for the plain backward difference, 7.1 / 5.7 at 40 Hz
  (1.1-1.6 ms delay), 4.2 / 4.3 at 80 Hz (0.3-0.4 ms), 4.1 / 6.2 at 160 Hz: 80 Hz, the default,
  is at the noise floor with a quarter of 40 Hz's delay. A missing sample (a SYNC counter gap)
  widens the difference's time base instead of producing a spike.
- Pitch theta0 and pitch rate straight from the inclinometer.
- A robot's calibration (daemon/sessions/calibration.py), once set: each encoder's zero offset is
  subtracted from its angle (theta_j = counts * 2 pi / counts_per_rev - offset_j) and the
  inclinometer's bias at rest from the pitch (theta0 = reading - bias); the rates are
  unchanged (a constant offset has no rate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(slots=True)
class StateEstimate:
    """The lower level's state x (sec. 3.2.3) at tick `k`: rad and rad/s. `valid` is False
    until every sensor has delivered at least two samples. Never changed once made (other
    threads read it from the loop's snapshots); not frozen, which would cost 2 us a tick."""

    k: int
    pitch: float
    hip: float
    knee: float
    pitch_rate: float
    hip_rate: float
    knee_rate: float
    valid: bool

    def as_tuple(self) -> tuple[float, float, float, float, float, float]:
        return (self.pitch, self.hip, self.knee, self.pitch_rate, self.hip_rate, self.knee_rate)


class DirtyDerivative:
    """Low-pass filtered backward difference of a sampled angle (rad -> rad/s)."""

    def __init__(self, dt: float, cutoff_hz: float) -> None:
        self.dt = dt
        self.tau = 1.0 / (2.0 * math.pi * cutoff_hz)
        self._a1 = 1.0 - math.exp(-dt / self.tau)     # the gain for the usual one-tick interval
        self.reset()

    def reset(self) -> None:
        self.k_last: int | None = None
        self.angle_last = 0.0
        self.rate = 0.0
        self.samples = 0

    def update(self, k: int, angle: float) -> float:
        """Feed the angle sampled at tick k; returns the rate estimate."""
        if self.k_last is not None and k > self.k_last:
            gap = k - self.k_last
            h = gap * self.dt
            raw = (angle - self.angle_last) / h
            # Exact first-order discretisation over the (possibly widened) interval h.
            a = self._a1 if gap == 1 else 1.0 - math.exp(-h / self.tau)
            self.rate += a * (raw - self.rate)
        self.k_last, self.angle_last = k, angle
        self.samples += 1
        return self.rate


class StateEstimator:
    """Combines the sensors' readings of one tick into a StateEstimate."""

    def __init__(self, dt: float, counts_per_rev: int, velocity_cutoff_hz: float = 80.0) -> None:
        self.rad_per_count = 2.0 * math.pi / counts_per_rev
        self.hip = DirtyDerivative(dt, velocity_cutoff_hz)
        self.knee = DirtyDerivative(dt, velocity_cutoff_hz)
        self.pitch = 0.0
        self.pitch_rate = 0.0
        self.pitch_samples = 0
        self.hip_offset = self.knee_offset = self.pitch_bias = 0.0

    def calibrate(self, hip_offset: float, knee_offset: float, pitch_bias: float) -> None:
        """Subtract these (rad) from the hip and knee angles and the pitch from now on (0, 0, 0:
        uncalibrated). Call it on the thread that feeds the estimator. The last angles move with
        the offsets, so the change is no step for the rate filters (and the estimate stays valid)."""
        self.hip.angle_last -= hip_offset - self.hip_offset
        self.knee.angle_last -= knee_offset - self.knee_offset
        self.pitch -= pitch_bias - self.pitch_bias
        self.hip_offset, self.knee_offset, self.pitch_bias = hip_offset, knee_offset, pitch_bias

    def reset(self) -> None:
        self.hip.reset()
        self.knee.reset()
        self.pitch_samples = 0

    def feed(self, k: int, hip_counts: int | None, knee_counts: int | None,
             pitch: float | None, pitch_rate: float | None) -> None:
        """One tick's readings; None for a sensor whose frame did not arrive (or was bad)."""
        if hip_counts is not None:
            self.hip.update(k, hip_counts * self.rad_per_count - self.hip_offset)
        if knee_counts is not None:
            self.knee.update(k, knee_counts * self.rad_per_count - self.knee_offset)
        if pitch is not None and pitch_rate is not None:
            self.pitch, self.pitch_rate = pitch - self.pitch_bias, pitch_rate
            self.pitch_samples += 1

    def estimate(self, k: int) -> StateEstimate:
        """The state after the readings fed so far, stamped with tick k."""
        valid = self.hip.samples >= 2 and self.knee.samples >= 2 and self.pitch_samples >= 1
        return StateEstimate(k, self.pitch, self.hip.angle_last, self.knee.angle_last,
                             self.pitch_rate, self.hip.rate, self.knee.rate, valid)

    def update(self, k: int, hip_counts: int | None, knee_counts: int | None,
               pitch: float | None, pitch_rate: float | None) -> StateEstimate:
        """`feed` then `estimate`."""
        self.feed(k, hip_counts, knee_counts, pitch, pitch_rate)
        return self.estimate(k)
