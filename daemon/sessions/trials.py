"""Sessions: what `start` runs and `stop` ends, on the control thread, one at a time.

A session owns the controller while the daemon is RUNNING. `SessionRunner` is a Spine
`on_tick` hook: each tick it asks the active session whether a trial is over, and when the
session ends (its own verdict, `stop`, or a fault) it puts the controller that was active
before back and, unless the daemon tripped, returns to ARMED.

Two sessions implement the `Session` protocol: `PostureTrial`, a posture sequence held by the
PD servo (the servo part of eq. 3.18), a single trial that ends when the last sub-goal has been
held for `final_time` seconds; and `daemon.sessions.session.LearningSession` (sec. 3.4: trials of the
hierarchical learner on the robot, RESETTING between them). A session names the controller and
the state (RUNNING or RESETTING) it wants; the runner switches to them between two ticks.

Everything here runs on the control thread; results leave it through `listeners`, callables
that must be O(1) and non-blocking (bounded-queue appends).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any, Callable, Protocol

from standup.daemon.controllers.base import Controller, PostureSequence
from standup.daemon.runtime.loop import RequestError, Spine, TickSnapshot
from standup.daemon.runtime.states import State

log = logging.getLogger("standup.daemon")


class Session(Protocol):
    """A learning session or a single trial, driven by the SessionRunner."""

    name: str
    controller: Controller          # the controller the session wants driving now
    phase: State                    # RUNNING (a trial) or RESETTING (bringing the robot back)

    def step(self, snap: TickSnapshot) -> dict[str, Any] | None:
        """Called every tick while RUNNING or RESETTING; a trial result (JSON-able) when a
        trial ends."""

    def close(self, snap: TickSnapshot | None, outcome: str, reason: str) -> dict[str, Any]:
        """End the session now (`outcome`: "finished", "stopped", "aborted" by a fault,
        "shutdown"); the result of what was running. Control thread, or the shutdown path
        after the loop has stopped: must not block (file I/O goes to a worker)."""

    @property
    def finished(self) -> bool:
        """True once the session has nothing more to run."""

    def describe(self) -> dict[str, Any]:
        """A JSON-able summary for `status`."""


@dataclass
class PostureTrial:
    """One trial of a posture sequence: sub-goals (hip, knee) in rad, reach in rad, time limit
    per sub-goal and final hold in s."""

    goals: list[tuple[float, float]]
    reach: float = math.radians(10.0)
    time_limit: float = 1.5
    final_time: float = 3.0
    name: str = "posture_trial"
    phase = State.RUNNING

    def __post_init__(self) -> None:
        self.controller = PostureSequence(self.goals, reach=self.reach, time_limit=self.time_limit)
        self.t0: float | None = None
        self.t_final: float | None = None
        self._finished = False

    def step(self, snap: TickSnapshot) -> dict[str, Any] | None:
        t = snap.readings.t
        if self.t0 is None:
            self.t0 = t
        if self.controller.done and self.t_final is None:
            self.t_final = t
        if self.t_final is not None and t - self.t_final >= self.final_time - 1e-9:
            self._finished = True
            return self.result(snap, "completed")
        return None

    def close(self, snap: TickSnapshot | None, outcome: str, reason: str) -> dict[str, Any]:
        if snap is None:
            return {"session": self.name, "outcome": outcome, "reason": reason}
        return self.result(snap, outcome) | {"reason": reason}

    def result(self, snap: TickSnapshot, outcome: str) -> dict[str, Any]:
        e = snap.estimate
        return {"session": self.name, "trial": 1, "outcome": outcome, "tick": snap.readings.k,
                "duration": snap.readings.t - (self.t0 if self.t0 is not None else snap.readings.t),
                "subgoal_index": self.controller.index, "subgoals": len(self.goals),
                "end_deg": {"pitch": math.degrees(e.pitch), "hip": math.degrees(e.hip),
                            "knee": math.degrees(e.knee)}}

    @property
    def finished(self) -> bool:
        return self._finished

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "controller": self.controller.describe(), "final_time": self.final_time}


class SessionRunner:
    """Starts, steps and ends sessions; install with `spine.on_tick.append(runner.on_tick)`."""

    def __init__(self, spine: Spine) -> None:
        self.spine = spine
        self.session: Session | None = None
        self.last: Session | None = None          # the newest session started, running or ended
        self._previous: Controller | None = None
        self.trials = 0
        self.listeners: list[Callable[[dict[str, Any]], None]] = []

    # requests (run on the control thread via spine.submit)
    def start(self, session: Session) -> str:
        if self.spine.sm.state is not State.ARMED:
            raise RequestError(f"start needs ARMED (state {self.spine.sm.state.value})")
        previous = self.spine.controller
        self.spine.switch(session.controller)
        self.spine._go(session.phase, f"start {session.name}")
        self._previous, self.session, self.last = previous, session, session
        return self.spine.sm.state.value

    def stop(self) -> dict[str, Any]:
        if self.session is None or self.spine.sm.state not in (State.RUNNING, State.RESETTING):
            raise RequestError(f"no session running (state {self.spine.sm.state.value})")
        result = self.session.close(self.spine.last, "stopped", "stop requested")
        self._publish(result)
        self._end(State.ARMED, "stop requested")
        return result

    def shutdown(self) -> None:
        """The loop has stopped (SIGTERM, an error): end the running session so it leaves its
        files complete. Called after `Spine.run` returns, from the thread that ran it."""
        if self.session is not None:
            self.session.close(self.spine.last, "shutdown", self.spine.stop_reason or "daemon stopping")
            self.session, self._previous = None, None

    # the hook (control thread, every tick)
    def on_tick(self, snap: TickSnapshot) -> None:
        s = self.session
        if s is None:
            return
        if snap.state in (State.FAULT, State.SHUTDOWN):
            reason = self.spine.sm.fault_reason or snap.state.value
            self._publish(s.close(snap, "aborted", reason))
            self._end(None, "")
            return
        if snap.state not in (State.RUNNING, State.RESETTING):
            return
        result = s.step(snap)
        if result is not None:
            self._publish(result)
        if s.finished:
            s.close(snap, "finished", f"{s.name} finished")
            self._end(State.ARMED, f"{s.name} finished: {result.get('outcome') if result else ''}")
            return
        if s.controller is not self.spine.controller:
            self.spine.switch(s.controller)
        if s.phase is not snap.state:
            self.spine._go(s.phase, f"{s.name}: {'trial' if s.phase is State.RUNNING else 'reset'}")

    def _end(self, target: State | None, reason: str) -> None:
        if self._previous is not None:
            self.spine.switch(self._previous)
        if target is not None and self.spine.sm.state is not target:
            self.spine._go(target, reason)
        self.session, self._previous = None, None

    def _publish(self, result: dict[str, Any]) -> None:
        self.trials += 1
        log.info("trial result: %s", result)
        for fn in self.listeners:
            fn(result)

    def describe(self) -> dict[str, Any] | None:
        return None if self.session is None else self.session.describe()
