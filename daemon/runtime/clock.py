"""The loop's clock: absolute 1 kHz deadlines (real time) or none at all (lockstep).

Real time: sleep until a spin margin before the deadline, then spin (docs/DESIGN.md: sleeping to
the deadline itself wakes ~100 us late; a relative sleep drifts to a 1.12 ms period). The
margin is learnt (`SpinMargin`) from how late this machine's sleeps actually wake. A tick
that ends after the next deadline has passed makes the clock skip to the first deadline still
ahead, counting the skipped ticks as overruns: the tick counter k keeps meaning t = k * dt.

Lockstep: `wait()` returns at once; the simulated robot steps once per SYNC, so the loop runs
as fast as the bus round trip allows, deterministically.
"""

from __future__ import annotations

import time

import numpy as np


class TimingStats:
    """Lateness of each wake-up (s) in a ring buffer, plus counters. Written by the control
    thread only; `summary()` copies the buffer, so readers never block it."""

    def __init__(self, window: int = 60_000) -> None:
        self.lateness = np.zeros(window)
        self.cycle = np.zeros(window)          # SYNC sent -> command sent, s
        self.n = 0
        self.overruns = 0                      # ticks skipped because a tick ran long
        self.window = window
        self.last_lateness = 0.0               # s, the latest wake-up's

    def record(self, lateness: float, cycle: float) -> None:
        i = self.n % self.window
        self.last_lateness = lateness
        self.lateness[i] = lateness
        self.cycle[i] = cycle
        self.n += 1

    def summary(self) -> dict[str, float]:
        """Median / p99 / p99.9 / max of lateness and cycle time in microseconds."""
        m = min(self.n, self.window)
        out: dict[str, float] = {"ticks": float(self.n), "overruns": float(self.overruns)}
        if m == 0:
            return out
        for name, buf in (("lateness", self.lateness[:m].copy()), ("cycle", self.cycle[:m].copy())):
            p = np.percentile(buf, [50, 99, 99.9]) * 1e6
            out.update({f"{name}_median_us": float(p[0]), f"{name}_p99_us": float(p[1]),
                        f"{name}_p999_us": float(p[2]), f"{name}_max_us": float(buf.max() * 1e6)})
        return out


class SpinMargin:
    """How long before a deadline to stop sleeping and spin (s), learnt from the sleeps.

    A sleep wakes late by its overshoot. The margin follows a streaming estimate q of the
    overshoot's 99th percentile (q rises by `step` after a sleep that overshot it and falls by
    step / 99 after one that did not, so that at rest 1 % of sleeps overshoot q), plus `extra`,
    kept within [low, high]. On a machine whose sleeps wake on time the margin stays at `low`;
    on a VM that wakes sleeps hundreds of us late now and then, it grows towards `high`,
    trading CPU time (a spinning core) for lateness. low == high: a fixed margin.
    """

    __slots__ = ("low", "high", "step", "extra", "q", "value")

    def __init__(self, low: float, high: float, step: float = 5e-6, extra: float = 20e-6) -> None:
        if not 0.0 <= low <= high:
            raise ValueError(f"spin margin: expected 0 <= low <= high, got {low}, {high}")
        self.low, self.high, self.step, self.extra = low, high, step, extra
        self.q = 0.0
        self.value = low

    def update(self, overshoot: float) -> float:
        """Feed one sleep's overshoot (s); returns the margin for the next."""
        if overshoot > self.q:
            self.q += self.step
        elif self.q > 0.0:
            self.q = max(0.0, self.q - self.step / 99.0)
        self.value = min(self.high, max(self.low, self.q + self.extra))
        return self.value


class RealTimeClock:
    """Absolute deadlines every `dt` seconds from `start()`; spin margin between `spin` and
    `spin_max` seconds (SpinMargin)."""

    lockstep = False

    def __init__(self, dt: float, spin: float = 150e-6, spin_max: float | None = None) -> None:
        self.dt = dt
        self.margin = SpinMargin(spin, spin if spin_max is None else spin_max)
        self.next = 0.0
        self.stats = TimingStats()

    def start(self) -> None:
        self.next = time.perf_counter() + self.dt

    def summary(self) -> dict[str, float]:
        """The timing statistics, with the spin margin now (us)."""
        return self.stats.summary() | {"spin_us": self.margin.value * 1e6}

    def cap_spin(self, high: float) -> float:
        """Lower the margin's ceiling to `high` seconds (not below its floor); returns it."""
        m = self.margin
        m.high = max(m.low, min(m.high, high))
        m.value = min(m.value, m.high)
        return m.high

    def wait(self, cycle: float) -> int:
        """Wait for the next deadline; returns the number of ticks skipped (0 normally).
        `cycle` is this tick's SYNC-to-command time, recorded with the lateness."""
        now = time.perf_counter()
        skipped = 0
        if now > self.next:
            skipped = int((now - self.next) / self.dt)
            if skipped:
                self.next += skipped * self.dt
                self.stats.overruns += skipped
        remaining = self.next - now
        margin = self.margin
        if remaining > margin.value:
            asked = remaining - margin.value
            time.sleep(asked)
            margin.update(time.perf_counter() - now - asked)
        else:
            margin.update(0.0)     # no sleep to learn from: relax, or a high margin never comes down
        while True:
            now = time.perf_counter()
            if now >= self.next:
                break
        self.stats.record(now - self.next, cycle)
        self.next += self.dt
        return skipped


class LockstepClock:
    """No waiting: the next tick starts as soon as this one's command is out."""

    lockstep = True

    def __init__(self, dt: float) -> None:
        self.dt = dt
        self.stats = TimingStats()

    def start(self) -> None:
        pass

    def summary(self) -> dict[str, float]:
        return self.stats.summary()

    def wait(self, cycle: float) -> int:
        self.stats.record(0.0, cycle)
        return 0
