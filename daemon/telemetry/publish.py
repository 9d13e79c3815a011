"""Rerun telemetry off the control thread: a per-session .rrd and, optionally, a live viewer.

The control thread's whole share is `Telemetry.on_tick` (a Spine `on_tick` hook): it reads the
controller's per-tick fields and appends one tuple to a bounded deque, or counts a drop when
the deque is full: a full queue drops telemetry, never a control tick (docs/DESIGN.md). A telemetry
thread drains the deque, packs each row into a tuple of floats and sends them in batches, by
size (`batch` rows) or age (`flush_period`), down a pipe to the Rerun writer, a process of its
own (daemon/telemetry/writer.py). The writer moves the robot's URDF to each row's posture and
sends one `send_columns` per entity per batch (a per-tick `rr.log` costs 250-320 us, a batched
call about 250 us whatever its size), under its own interpreter lock rather than the loop's.

What a row holds, and only when it exists:
Rows are taken every `[telemetry] every`-th tick (default 10: 100 Hz, the learning step).
- always: the estimate (pitch, hip, knee and their rates, rad, rad/s), theta_m (rad, from the
  estimated posture), the torques sent (N m) and the enable bit, the loop's cycle time (SYNC
  sent to command sent), its wake-up lateness and the sensor latency (us), the robot (the
  model's URDF, logged once, moved by the estimated pitch and joint angles, foot centre at the
  origin) and its centre of mass; on the timelines "time" (t = k dt, s) and "tick" (k);
- from the controller: a posture sequence's or a PD hold's goal (`subgoal_hip`,
  `subgoal_knee`); a controller that defines `telemetry() -> dict[str, float]` adds its own
  fields (the learner: `td_error`, `value`, sub-goals), logged under state/<name> on the ticks
  it provides them. Nothing is logged for a field no controller provides.
Rows before the estimate is valid (INIT) are skipped. State transitions are text events
(events/state); a session's trial results are trials/... entities at the tick each was
published (daemon/telemetry/recording.py: `Recorder.trial`).

If the writer dies, the loop goes on: the rows from then on are counted as lost, and the
status reply says why.

Sinks (Rerun `set_sinks`): the .rrd file, a running viewer (`connect`), and/or a gRPC server a
viewer connects to (`serve_port`, headless: `rerun rerun+http://127.0.0.1:<port>/proxy`).
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from standup.config import default_path
from standup.daemon.controllers.base import Controller, PDHold, PostureSequence
from standup.daemon.runtime.config import TelemetryConfig
from standup.daemon.runtime.loop import Spine, TickSnapshot
from standup.daemon.runtime.states import Transition
from standup.daemon.telemetry.writer import Sinks, WriterProcess

log = logging.getLogger("standup.daemon")

SCALARS: dict[str, list[str]] = {
    "joints (rad)": ["hip", "knee", "subgoal_hip", "subgoal_knee"],
    "body (rad)": ["pitch", "theta_m"],
    "rates (rad/s)": ["pitch_rate", "hip_rate", "knee_rate"],
    "torque (N m)": ["tau_hip", "tau_knee", "enable"],
    "learning": ["td_error", "value"],
    "loop (us)": ["cycle_us", "lateness_us", "latency_us"],
}


def controller_fields(ctrl: Controller) -> dict[str, float] | None:
    """The controller's per-tick fields (control thread: a few attribute reads)."""
    fields = getattr(ctrl, "telemetry", None)
    if fields is not None:
        return fields()
    if isinstance(ctrl, PostureSequence):
        return {"subgoal_hip": ctrl.pd.hip_goal, "subgoal_knee": ctrl.pd.knee_goal}
    if isinstance(ctrl, PDHold):
        return {"subgoal_hip": ctrl.hip_goal, "subgoal_knee": ctrl.knee_goal}
    return None


@dataclass
class TelemetryStats:
    queued: int = 0          # rows appended by the control thread
    dropped: int = 0         # rows dropped because the queue was full
    recorded: int = 0        # rows handed to the writer (in its pipe, or written)
    lost: int = 0            # rows not handed over: the writer had gone
    batches: int = 0         # batches handed to the writer


class Telemetry:
    """Rows from the control thread to the Rerun writer. Made before the bus opens (the writer
    is started and its sinks opened, so a port in use stops start-up); `attach(spine)`, then
    `close()` after the run, which waits until the recording is on disk. `urdf`: the robot
    model's URDF the recording draws (None: the bundled config/robot.urdf)."""

    def __init__(self, cfg: TelemetryConfig, robot_id: str, path: Path | None = None,
                 urdf: str | Path | None = None) -> None:
        self.cfg = cfg
        self.stats = TelemetryStats()
        self.rows: collections.deque[tuple] = collections.deque()
        # writer messages ("trial", t, k, row) from the control thread, sent as they are
        self.events: collections.deque[tuple] = collections.deque(maxlen=1000)
        self.path = path
        if path is None and cfg.record:
            self.path = Path(cfg.dir) / f"{robot_id}-{time.strftime('%Y%m%d-%H%M%S')}.rrd"
        if self.path is None and not cfg.connect and not cfg.serve_port:
            raise ValueError("[telemetry]: enabled, but record is false, connect empty and serve_port 0")
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        sinks = Sinks(str(self.path) if self.path is not None else None, cfg.connect, cfg.serve_port,
                      f"standup-{robot_id}", str(urdf or default_path("robot.urdf")))
        self.writer = WriterProcess(sinks, SCALARS)
        self._batch: list[tuple] = []
        self._extra: dict[str, tuple[list[float], list[int], list[float]]] = {}
        self._spine: Spine | None = None
        self._seen: Transition | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="standup-telemetry", daemon=True)

    @property
    def viewer_url(self) -> str | None:
        return self.writer.viewer_url

    def attach(self, spine: Spine) -> None:
        self._spine = spine
        self._seen = spine.sm.history[-1] if spine.sm.history else None
        self._stats = spine.clock.stats
        spine.on_tick.append(self.on_tick)
        self._thread.start()
        log.info("telemetry: %s%s (writer pid %d)", self.path or "no file",
                 f", viewer gRPC at {self.viewer_url}" if self.viewer_url else "", self.writer.proc.pid)

    # ------------------------------------------------------------------ control thread
    def on_tick(self, snap: TickSnapshot) -> None:
        """O(1): one deque append on every `every`-th tick, or a counted drop when full."""
        if snap.readings.k % self.cfg.every:
            return
        if len(self.rows) >= self.cfg.queue:
            self.stats.dropped += 1
            return
        st = self._stats
        self.rows.append((snap, self._spine.cycle, st.lateness[(st.n - 1) % st.window] if st.n else 0.0,
                          controller_fields(self._spine.controller)))
        self.stats.queued += 1

    def trial(self, result: dict[str, Any]) -> None:
        """A SessionRunner listener (control thread): O(1). At the tick it is published on,
        the one the trial ended on (the row is JSON-able and not changed afterwards)."""
        k = max(self._spine.k, 0)
        self.events.append(("trial", k * self._spine.clock.dt, k, result))

    # ------------------------------------------------------------------ telemetry thread
    def _run(self) -> None:
        try:
            self._serve()
        except Exception as e:                  # the rows from here on are lost, the loop is not
            log.exception("telemetry thread stopped")
            self.writer.kill(f"stopped with the telemetry thread: {type(e).__name__}: {e}")

    def _serve(self) -> None:
        last_flush = time.monotonic()
        while True:
            stopping = self._stop.is_set()
            while self.rows:
                self._add(*self.rows.popleft())
                if len(self._batch) >= self.cfg.batch:
                    self._flush()
                    last_flush = time.monotonic()
            self._transitions()
            while self.events:
                self.writer.send(self.events.popleft())
            if self._batch and (stopping or time.monotonic() - last_flush >= self.cfg.flush_period):
                self._flush()
                last_flush = time.monotonic()
            if stopping:
                return
            self._stop.wait(0.01)

    def _add(self, snap: TickSnapshot, cycle: float, lateness: float, extra: dict[str, float] | None) -> None:
        e, r = snap.estimate, snap.readings
        if not e.valid:
            return
        c = snap.command
        # telemetry_writer.ROW's order
        self._batch.append((r.t, r.k, e.hip, e.knee, e.pitch, e.pitch_rate, e.hip_rate, e.knee_rate,
                            c.tau_hip, c.tau_knee, float(c.enable), cycle * 1e6, lateness * 1e6, r.latency * 1e6))
        if extra:
            for name, value in extra.items():
                ts, ks, vs = self._extra.setdefault(name, ([], [], []))
                ts.append(r.t)
                ks.append(r.k)
                vs.append(value)

    def _flush(self) -> None:
        n = len(self._batch)
        extras = {name: cols for name, cols in self._extra.items() if cols[0]}
        if self.writer.send(("rows", self._batch, extras)):
            self.stats.recorded += n
            self.stats.batches += 1
        else:
            self.stats.lost += n
        self._batch = []
        self._extra = {}

    def _transitions(self) -> None:
        history = self._spine.sm.history[-50:]
        new = []
        for tr in reversed(history):
            if tr is self._seen:
                break
            new.append(tr)
        for tr in reversed(new):
            k = max(tr.k, 0)
            self.writer.send(("event", k * self._spine.clock.dt, k, "state",
                              f"{tr.source.value} -> {tr.target.value}: {tr.reason}"))
        if history:
            self._seen = history[-1]

    def status(self) -> dict[str, Any]:
        return {"telemetry": {"path": str(self.path) if self.path else None, "viewer": self.viewer_url,
                              "queued": self.stats.queued, "dropped": self.stats.dropped,
                              "recorded": self.stats.recorded, "lost": self.stats.lost,
                              "batches": self.stats.batches, "backlog": len(self.rows),
                              "writer_error": self.writer.error}}

    def close(self, timeout: float = 5.0) -> None:
        """Detach, drain what is queued, and wait until the writer has ended the recording; a
        writer that has not within `timeout` s (it fits the unit's TimeoutStopSec) is killed."""
        if self._spine is not None and self.on_tick in self._spine.on_tick:
            self._spine.on_tick.remove(self.on_tick)
        if self.path is not None:
            log.info("telemetry: closing the recording %s", self.path)
        deadline = time.monotonic() + timeout
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=0.6 * timeout)
            if self._thread.is_alive():          # blocked on a full pipe: the writer is stuck
                log.error("telemetry: the writer takes no more rows; killed")
                self.writer.kill("killed: it took no more rows")
                self._thread.join(timeout=1.0)
        counts = self.writer.close(max(0.5, deadline - time.monotonic()))
        if counts is not None and counts["errors"]:
            log.warning("telemetry writer: %d messages skipped (see its stderr)", counts["errors"])
        if counts is not None and self.path is not None:
            log.info("telemetry: recording %s closed (%d rows)", self.path, counts["rows"])
