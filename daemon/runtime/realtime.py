"""The host's real-time settings for a process that answers on the robot's clock: the daemon's
control thread (daemon.toml [realtime]) and the simulated robot's nodes (sim.toml [realtime]).

Scheduling, CPU affinity, timer slack and memory locking, applied to the calling thread
(threads it starts later inherit scheduling and slack). What cannot be done is returned and
logged, not fatal: a laptop has no real-time privileges.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field

from standup.config.loader import bounded

log = logging.getLogger("standup.realtime")


@dataclass(frozen=True)
class RealtimeConfig:
    gc_freeze: bool = True
    sched_fifo_priority: int = bounded(0, 99, default=0)
    cpu_affinity: list[int] = field(default_factory=list)
    mlockall: bool = False
    timer_slack_ns: int = bounded(0, 50_000_000, default=1)


def apply(rt: RealtimeConfig, who: str = "real-time setting") -> list[str]:
    """Apply `rt` (all but gc_freeze, which the caller does once its start-up is done) to the
    calling thread; return what could not be applied."""
    notes = []
    if rt.cpu_affinity:
        try:
            os.sched_setaffinity(0, rt.cpu_affinity)
        except OSError as e:
            notes.append(f"cpu_affinity {rt.cpu_affinity}: {e.strerror}")
    if rt.sched_fifo_priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt.sched_fifo_priority))
        except (OSError, AttributeError) as e:
            notes.append(f"SCHED_FIFO {rt.sched_fifo_priority}: {getattr(e, 'strerror', e)}")
    if rt.timer_slack_ns:
        # Linux may wake a sleep up to the thread's timer slack (50 us by default) late on
        # purpose, to batch timers; the clock sleeps every tick.
        err = _libc_call("prctl", 29, rt.timer_slack_ns, 0, 0, 0)      # PR_SET_TIMERSLACK
        if err:
            notes.append(f"timer_slack_ns {rt.timer_slack_ns}: {err}")
    if rt.mlockall:
        err = _libc_call("mlockall", 3)                                  # MCL_CURRENT | MCL_FUTURE
        if err:
            notes.append(f"mlockall: {err}")
    for n in notes:
        log.warning("%s not applied: %s", who, n)
    return notes


def is_fifo() -> bool:
    """Whether the calling thread runs under SCHED_FIFO."""
    try:
        return os.sched_getscheduler(0) == os.SCHED_FIFO
    except (OSError, AttributeError):
        return False


def _libc_call(name: str, *args: int) -> str | None:
    """Call a libc function with integer arguments; None on success, else why not."""
    import ctypes
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if getattr(libc, name)(*(ctypes.c_ulong(a) for a in args)) != 0:
            return os.strerror(ctypes.get_errno())
    except (OSError, AttributeError) as e:
        return str(e)
    return None
