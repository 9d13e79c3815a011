"""The daemon's state machine, visible to the user; every transition is logged with its reason.

    INIT ──bus open, robot answers──► IDLE ──arm──► ARMED ──start──► RUNNING ──trial over──►
    RESETTING ──at rest in the start pose──► ARMED        (stop: RUNNING/RESETTING -> ARMED,
    disarm: ARMED -> IDLE)
    any ──trip (limit, stale sensor, driver fault, e-stop, error)──► FAULT ──reset──► IDLE
    any ──SIGTERM / SIGINT / shutdown──► SHUTDOWN

Motors are enabled only in ARMED, RUNNING and RESETTING; every other state sends zero torque
with the enable bit off.
"""

from __future__ import annotations

import enum
import logging
import time
from dataclasses import dataclass, field

log = logging.getLogger("standup.daemon")


class State(str, enum.Enum):
    INIT = "INIT"
    IDLE = "IDLE"
    ARMED = "ARMED"
    RUNNING = "RUNNING"
    RESETTING = "RESETTING"
    FAULT = "FAULT"
    SHUTDOWN = "SHUTDOWN"

    @property
    def drives_motors(self) -> bool:
        return self in (State.ARMED, State.RUNNING, State.RESETTING)


ALLOWED: dict[State, frozenset[State]] = {
    State.INIT: frozenset({State.IDLE, State.FAULT, State.SHUTDOWN}),
    State.IDLE: frozenset({State.ARMED, State.FAULT, State.SHUTDOWN}),
    State.ARMED: frozenset({State.IDLE, State.RUNNING, State.RESETTING, State.FAULT, State.SHUTDOWN}),
    State.RUNNING: frozenset({State.ARMED, State.RESETTING, State.FAULT, State.SHUTDOWN}),
    State.RESETTING: frozenset({State.ARMED, State.RUNNING, State.FAULT, State.SHUTDOWN}),
    State.FAULT: frozenset({State.IDLE, State.SHUTDOWN}),
    State.SHUTDOWN: frozenset(),
}


class TransitionError(RuntimeError):
    """A transition the state machine does not allow (the message says from, to and why)."""


@dataclass(frozen=True)
class Transition:
    k: int
    wall_time: float
    source: State
    target: State
    reason: str


@dataclass
class StateMachine:
    state: State = State.INIT
    history: list[Transition] = field(default_factory=list)
    fault_reason: str = ""

    def can(self, target: State) -> bool:
        return target in ALLOWED[self.state]

    def go(self, target: State, reason: str, k: int = -1) -> Transition:
        """Move to `target`; raises TransitionError (and changes nothing) if not allowed."""
        if target not in ALLOWED[self.state]:
            raise TransitionError(f"{self.state.value} -> {target.value} is not allowed ({reason})")
        tr = Transition(k, time.time(), self.state, target, reason)
        self.history.append(tr)
        if len(self.history) > 1000:
            del self.history[:500]
        if target is State.FAULT:
            self.fault_reason = reason
        elif self.state is State.FAULT:
            self.fault_reason = ""
        self.state = target
        (log.warning if target is State.FAULT else log.info)(
            "state %s -> %s at tick %d: %s", tr.source.value, target.value, k, reason)
        return tr
