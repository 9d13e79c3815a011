"""The spine: one control loop, one tick per SYNC, on one thread (Vulp style).

Each tick: apply queued requests -> SYNC out, gather the tick's frames (drivers.RobotInterface)
-> estimate the state -> the active controller -> the safety layer -> the torque frame -> wait
for the next deadline. The control thread does no blocking I/O but CAN: other threads talk to
it through `submit()` (a queue read at the start of each tick) and `estop()` (a flag read by
the safety layer in the same tick), and read `status()` from snapshots it leaves behind.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any, Callable

from standup.daemon.controllers.base import Controller, Damping, PDHold, ZeroTorque
from standup.daemon.runtime.clock import LockstepClock, RealTimeClock
from standup.daemon.runtime.config import DaemonConfig
from standup.daemon.runtime.safety import SafeCommand, Safety
from standup.daemon.runtime.sdnotify import Notifier, watchdog_period
from standup.daemon.runtime.states import State, StateMachine, TransitionError
from standup.drivers.devices import Readings, RobotInterface
from standup.drivers.estimator import StateEstimate, StateEstimator

log = logging.getLogger("standup.daemon")


class RequestError(RuntimeError):
    """A request the daemon refused; the message says why. Nothing was changed."""


@dataclass(slots=True)
class TickSnapshot:
    """What the last tick saw and did (the control thread replaces it, never mutates it)."""

    readings: Readings
    estimate: StateEstimate
    command: SafeCommand
    controller: str
    state: State


def initial_controller(cfg: DaemonConfig) -> Controller:
    c = cfg.controller
    if c.initial == "zero":
        return ZeroTorque()
    if c.initial == "pd_hold":
        return PDHold(math.radians(c.hold_hip_deg), math.radians(c.hold_knee_deg))
    return Damping(c.damping)


class Spine:
    def __init__(self, cfg: DaemonConfig, iface: RobotInterface, counts_per_rev: int,
                 notifier: Notifier | None = None) -> None:
        self.cfg = cfg
        self.iface = iface
        self.notifier = notifier or Notifier("")
        dt = cfg.loop.dt
        self.clock = (LockstepClock(dt) if cfg.loop.timing == "lockstep"
                      else RealTimeClock(dt, cfg.loop.spin_us * 1e-6, cfg.loop.spin_max_us * 1e-6))
        self.estimator = StateEstimator(dt, counts_per_rev, cfg.estimator.velocity_cutoff_hz)
        self.safety = Safety(cfg.safety)
        self.sm = StateMachine()
        self.controller: Controller = initial_controller(cfg)
        self._requests: queue.SimpleQueue[tuple[Callable[[], Any], Future]] = queue.SimpleQueue()
        self.last: TickSnapshot | None = None
        # `status`'s "calibration" (daemon/sessions/calibration.py replaces it whole, never mutates it)
        self.calibration: dict[str, Any] = {"state": "uncalibrated"}
        # Called with each tick's snapshot at the end of tick(), on the control thread: each
        # must be O(1) and non-blocking (a bounded-queue append), and must not raise.
        self.on_tick: list[Callable[[TickSnapshot], None]] = []
        self.k = -1
        self.ready = False
        self.stop_reason = ""
        self.cycle = 0.0
        self.host_late = False      # this tick started late by the loop's own clock (real time)
        self._last_tick_wall = time.monotonic()
        self._ready_sent = False
        # systemd's watchdog and STATUS cadence are wall time, not ticks: a lockstep loop ticks
        # faster (or slower) than dt, and a real-time one skips ticks on an overrun.
        self._watchdog_period = watchdog_period()
        self._next_watchdog = 0.0
        self._next_status = 0.0

    # ------------------------------------------------------------------ other threads
    def submit(self, fn: Callable[[], Any]) -> Future:
        """Run `fn` on the control thread at the start of the next tick; the Future gets its
        result, or its exception (RequestError, TransitionError: nothing changed)."""
        fut: Future = Future()
        self._requests.put((fn, fut))
        return fut

    def estop(self, reason: str = "e-stop") -> None:
        """Zero torque from the next tick on, latched until `reset_fault`. Safe from any thread
        or a signal handler: it only sets a flag the safety layer reads every tick."""
        self.safety.estop()
        self.submit(lambda: self._trip(reason))

    # requests (run on the control thread via submit)
    def arm(self) -> str:
        self._go(State.ARMED, "arm requested")
        return self.sm.state.value

    def disarm(self) -> str:
        self._go(State.IDLE, "disarm requested")
        return self.sm.state.value

    def reset_fault(self) -> str:
        if self.sm.state is not State.FAULT:
            raise RequestError(f"no fault to reset (state {self.sm.state.value})")
        cause = self.safety.blocking_reset(self.last.readings) if self.last else "no readings yet"
        if cause is not None:
            raise RequestError(f"fault persists: {cause}")
        self.safety.reset()
        self._go(State.IDLE, "fault reset requested")
        return self.sm.state.value

    def switch(self, controller: Controller) -> str:
        """Swap the active controller between two ticks; the loop does not stop."""
        est = self.last.estimate if self.last else None
        if est is not None:
            controller.start(est, self.k * self.clock.dt)
        old, self.controller = self.controller.name, controller
        log.info("controller %s -> %s at tick %d", old, controller.name, self.k)
        return controller.name

    # ------------------------------------------------------------------ the loop
    def _go(self, target: State, reason: str) -> None:
        try:
            self.sm.go(target, reason, self.k)
        except TransitionError as e:
            raise RequestError(str(e)) from None

    def _trip(self, reason: str) -> None:
        if self.sm.state not in (State.FAULT, State.SHUTDOWN):
            self.sm.go(State.FAULT, reason, self.k)

    def _apply_requests(self) -> None:
        while True:
            try:
                fn, fut = self._requests.get_nowait()
            except queue.Empty:
                return
            if not fut.set_running_or_notify_cancel():
                continue
            try:
                fut.set_result(fn())
            except Exception as e:  # the request's error goes back to its sender
                fut.set_exception(e)

    def tick(self) -> TickSnapshot:
        """One control tick (without the wait)."""
        self._apply_requests()
        r = self.iface.tick()
        self.k = r.k
        est = self.estimator.update(
            r.k, r.hip.counts if r.hip.valid else None, r.knee.counts if r.knee.valid else None,
            r.pitch.pitch if r.pitch.valid else None, r.pitch.pitch_rate if r.pitch.valid else None)
        state = self.sm.state
        if state is State.INIT:
            cmd = SafeCommand(0.0, 0.0, False)
            if r.complete and est.valid:
                self.sm.go(State.IDLE, "bus open, robot answers", r.k)
                self.ready = True
                if self.cfg.controller.arm_on_start:
                    self.sm.go(State.ARMED, "arm_on_start", r.k)
        else:
            drive = state.drives_motors and est.valid
            tau_h, tau_k = self.controller.compute(est, r.t) if drive else (0.0, 0.0)
            cmd = self.safety.filter(r, tau_h, tau_k, drive, host_late=self.host_late)
            if cmd.trip is not None:
                self._trip(cmd.trip)
        self.iface.send_command(cmd.tau_hip, cmd.tau_knee, cmd.enable)
        snap = TickSnapshot(r, est, cmd, self.controller.name, self.sm.state)
        self.last = snap
        self.cycle = time.perf_counter() - self.iface.t_sync      # SYNC out -> command out
        for hook in self.on_tick:
            hook(snap)
        return snap

    def run(self, stop: threading.Event) -> None:
        """Tick until `stop` is set; zero torque on every way out, exceptions included."""
        self.clock.start()
        t_start = time.monotonic()
        try:
            while not stop.is_set():
                snap = self.tick()
                if not self.ready and time.monotonic() - t_start > self.cfg.loop.ready_timeout:
                    raise RuntimeError(f"the robot did not answer within {self.cfg.loop.ready_timeout} s "
                                       f"({self.iface.stats().incomplete_ticks} incomplete ticks)")
                if self.ready and snap.state is not State.INIT and self.notifier.enabled:
                    self._notify(snap, time.monotonic())
                self._last_tick_wall = time.monotonic()
                skipped = self.clock.wait(self.cycle)
                # late by half a period or more: the host, not the robot, was slow this tick
                self.host_late = skipped > 0 or self.clock.stats.last_lateness > 0.5 * self.clock.dt
        except BaseException as e:
            self.stop_reason = f"error: {e!r}"
            log.exception("control loop stopped by an error")
            raise
        finally:
            self.shutdown(self.stop_reason or "stop requested")

    def _notify(self, snap: TickSnapshot, now: float) -> None:
        if not self._ready_sent:
            self.notifier.ready(self.status_line(snap))
            self._ready_sent = True
            self._next_status = now + self.cfg.systemd.status_period
        # WATCHDOG=1 from the control thread itself: a stalled loop stops pinging by itself.
        wd = self._watchdog_period
        if wd is not None and now >= self._next_watchdog and self.healthy():
            self.notifier.watchdog()
            self._next_watchdog = now + wd
        if now >= self._next_status:
            self.notifier.status(self.status_line(snap))
            self._next_status = now + self.cfg.systemd.status_period

    def healthy(self) -> bool:
        """The loop is ticking (no stall longer than systemd.max_stall) and hears the robot."""
        stalled = time.monotonic() - self._last_tick_wall > self.cfg.systemd.max_stall
        return not stalled and self.last is not None and self.last.readings.complete

    def status_line(self, snap: TickSnapshot) -> str:
        st = self.clock.stats
        return (f"{snap.state.value} controller={snap.controller} tick={snap.readings.k} "
                f"overruns={st.overruns}" + (f" fault={self.sm.fault_reason}" if snap.state is State.FAULT else ""))

    def shutdown(self, reason: str) -> None:
        """Zero torque with the enable bit off, a few times so one lost frame cannot leave the
        motors on; then SHUTDOWN."""
        for _ in range(3):
            try:
                self.iface.send_command(0.0, 0.0, False)
            except Exception:  # the bus may be the thing that failed; keep trying the others
                log.exception("could not send the zero-torque command")
        if self.sm.state is not State.SHUTDOWN:
            self.sm.go(State.SHUTDOWN, reason, self.k)
        self.notifier.stopping(f"SHUTDOWN: {reason}")

    # ------------------------------------------------------------------ reading
    def status(self) -> dict[str, Any]:
        """A JSON-able picture of the daemon (safe from any thread)."""
        snap = self.last
        out: dict[str, Any] = {"state": self.sm.state.value, "fault": self.sm.fault_reason,
                               "controller": self.controller.describe(), "tick": self.k,
                               "timing": self.clock.summary(), "bus": self.iface.stats().as_dict(),
                               "calibration": self.calibration}
        if snap is not None:
            e = snap.estimate
            out["estimate_deg"] = {"pitch": math.degrees(e.pitch), "hip": math.degrees(e.hip),
                                   "knee": math.degrees(e.knee), "pitch_rate": math.degrees(e.pitch_rate),
                                   "hip_rate": math.degrees(e.hip_rate), "knee_rate": math.degrees(e.knee_rate)}
            out["command"] = {"tau_hip": snap.command.tau_hip, "tau_knee": snap.command.tau_knee,
                              "enable": snap.command.enable}
        return out
