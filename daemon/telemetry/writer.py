"""The Rerun writer: a process of its own that owns the RecordingStream and its sinks.

Why a process: a flush of a batch is about 15 `send_columns` calls, some 4.5 ms of Python, and
a telemetry thread doing it in the daemon's process holds the interpreter lock the control
thread needs when it wakes for its tick. Here the daemon's telemetry thread only pickles rows of
floats into a pipe; the centre of mass, the robot's transforms, the columns and the Rerun calls
run under this process's own lock, at a lower priority (nice 10) than the loop's
(bench/RESULTS.md, "The Rerun writer in a process of its own").

Protocol (pickled tuples; the daemon writes to this process's stdin, this process answers on the
stdout it was started with, one answer outstanding at a time; its own fd 1 goes to stderr so that
nothing else can write into the answers):
  daemon -> ("open", Sinks, scalar groups)  answer ("ready", viewer_url | None) or
                                            ("error", text[, config key])
  daemon -> ("rows", rows, extras)          rows: tuples in ROW order; extras: {name: (ts, ks, vs)}
  daemon -> ("event", t, k, name, text)     a state transition at time t (s), tick k
  daemon -> ("trial", t, k, row)            a session's trial result (a JSON-able dict)
  daemon -> ("close",)                      answer ("closed", {"rows": n, "batches": n, "errors": n})
The end of input without "close" (the daemon died), even in the middle of a message, also ends
the recording properly; a message that fails is logged, counted and skipped. SIGINT and SIGTERM
are ignored: a Ctrl-C reaches the whole process group and a service stop the whole cgroup, and
the daemon closes this writer after the loop has stopped, so nothing queued is lost.
"""

from __future__ import annotations

import logging
import os
import pickle
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any, BinaryIO

log = logging.getLogger("standup.daemon")

# The fields of every row, in the order the daemon's telemetry thread packs them: t (s) and the
# tick k index it, the rest are scalar entities; theta_m and the robot's pose are computed here
# from pitch, hip and knee.
ROW = ("t", "k", "hip", "knee", "pitch", "pitch_rate", "hip_rate", "knee_rate", "tau_hip", "tau_knee", "enable",
       "cycle_us", "lateness_us", "latency_us")
ALWAYS = ROW[2:] + ("theta_m",)          # the scalar entities every recorded row has
_PITCH, _HIP, _KNEE = (ROW.index(n) for n in ("pitch", "hip", "knee"))


class TelemetryError(RuntimeError):
    """The writer could not start, or has stopped; `key`: the config key at fault."""

    def __init__(self, message: str, key: str = "telemetry") -> None:
        super().__init__(message)
        self.key = key


@dataclass(frozen=True)
class Sinks:
    """Where the recording goes (a .rrd file, a running viewer, a gRPC server a viewer reads),
    and the robot model's URDF it draws."""

    path: str | None
    connect: str
    serve_port: int
    application_id: str
    urdf: str


# ---------------------------------------------------------------------- the daemon's side
class WriterProcess:
    """The daemon's handle on the writer. Only the telemetry thread calls `send`; a writer that
    has died makes `send` return False (the caller counts the rows lost), never raise.
    Timeouts (s): `timeout` for the writer to start; `close(timeout)` for it to end the recording."""

    def __init__(self, sinks: Sinks, scalar_groups: dict[str, list[str]], timeout: float = 60.0) -> None:
        # -P: the daemon's working directory is not put first on the writer's sys.path
        self.proc = subprocess.Popen([sys.executable, "-P", "-m", "standup.daemon.telemetry.writer"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self.error: str | None = None
        self._lock = threading.Lock()        # close() may come from another thread than send()
        try:
            if not self.send(("open", sinks, scalar_groups)):
                raise TelemetryError(self.error)
            reply = self._reply(timeout)
            if reply[0] != "ready":
                raise TelemetryError(*reply[1:])
        except BaseException:
            self.kill("failed to start")
            raise
        self.viewer_url: str | None = reply[1]

    def _reply(self, timeout: float) -> tuple:
        # select() sees the pipe, not the reader's buffer: safe because one answer at most is
        # outstanding, and it is read whole
        out: BinaryIO = self.proc.stdout         # type: ignore[assignment]
        if not select.select([out], [], [], timeout)[0]:
            raise TelemetryError(f"telemetry writer: no answer within {timeout:g} s")
        try:
            return pickle.load(out)
        except (EOFError, pickle.UnpicklingError):
            raise TelemetryError(f"telemetry writer exited ({self.proc.poll()}) without an answer") from None

    def send(self, msg: tuple) -> bool:
        with self._lock:
            if self.error is not None:
                return False
            try:
                pickle.dump(msg, self.proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
                self.proc.stdin.flush()          # type: ignore[union-attr]
                return True
            except Exception as e:               # BrokenPipeError when it died; ValueError: closed
                if self.error is None:           # not killed on purpose: say what happened
                    self.error = f"telemetry writer gone ({self.proc.poll()}): {type(e).__name__}: {e}"
                    log.error("%s; telemetry rows are counted as lost from now on", self.error)
                return False

    def kill(self, reason: str = "killed") -> None:
        """Stop the writer now (a blocked `send` then fails and returns) and release its pipes."""
        if self.error is None:
            self.error = f"telemetry writer {reason}"
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()
        for f in (self.proc.stdin, self.proc.stdout):
            try:
                f.close()                        # type: ignore[union-attr]
            except OSError:
                pass                             # a write still buffered for a dead pipe

    def close(self, timeout: float = 3.0) -> dict[str, int] | None:
        """Ask the writer to end the recording and wait up to `timeout` s; its counts, or None
        if it had died or had to be killed."""
        deadline = time.monotonic() + timeout
        stats = None
        # a send blocked on a full pipe holds the lock; after the deadline the writer is killed
        if self._lock.acquire(timeout=timeout):
            self._lock.release()
            if self.send(("close",)):
                try:
                    reply = self._reply(max(0.0, deadline - time.monotonic()))
                    stats = reply[1] if reply[0] == "closed" else None
                except TelemetryError as e:
                    self.error = str(e)
                    log.error("%s; the recording's end may be lost", e)
        try:
            self.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            log.error("telemetry writer: still running %g s after close; killed", timeout)
            self.kill(f"killed: still running {timeout:g} s after close")
        self.kill("closed")
        return stats


# ---------------------------------------------------------------------- the writer's side
def _port_free(port: int) -> str | None:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    # as a server binds: a port left in TIME_WAIT by a viewer of the last run is free, one that
    # something listens on is not
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        s.bind(("127.0.0.1", port))
        return None
    except OSError as e:
        return f"cannot listen on 127.0.0.1:{port}: {e.strerror}"
    finally:
        s.close()


class _Writer:
    def __init__(self, sinks: Sinks, scalar_groups: dict[str, list[str]]) -> None:
        import numpy as np
        import rerun as rr

        from standup.daemon.telemetry.recording import Recorder, blueprint
        from standup.drivers.kinematics import Kinematics
        self.np, self.rr = np, rr
        self.kin = Kinematics(sinks.urdf)
        self.recorder = Recorder(sinks.urdf, application_id=sinks.application_id)
        out: list[Any] = []
        if sinks.path is not None:
            out.append(rr.FileSink(sinks.path))
        if sinks.connect:
            out.append(rr.GrpcSink(sinks.connect))
        self.server = None
        if sinks.serve_port:
            self.server = rr.GrpcServerSink(bind_ip="127.0.0.1", port=sinks.serve_port)
            out.append(self.server)
        self.recorder.rec.set_sinks(*out, default_blueprint=blueprint(scalar_groups))
        self.recorder.robot()
        self.batches = self.errors = 0

    def rows_in(self, rows: list[tuple], extras: dict[str, tuple[list[float], list[int], list[float]]]) -> None:
        np = self.np
        if rows:
            a = np.asarray(rows, dtype=np.float64)          # one conversion, then a column per field
            if a.ndim != 2 or a.shape[1] != len(ROW):
                raise ValueError(f"rows of {a.shape[1:] or 'no'} fields, expected {len(ROW)}")
            pitch, hip, knee = a[:, _PITCH], a[:, _HIP], a[:, _KNEE]
            # the centre of mass from the foot centre through the robot's one kinematics model
            # (Pinocchio, as the daemon's task judge uses it): theta_m and robot/com
            com_offset = self.kin.com_offset
            com = np.array([com_offset(p, h, q) for p, h, q in zip(pitch.tolist(), hip.tolist(), knee.tolist())])
            scalars = {n: a[:, i] for i, n in enumerate(ROW) if i >= 2}
            scalars["theta_m"] = np.arctan2(com[:, 0], com[:, 1])
            self.recorder.send(a[:, 0], a[:, 1].astype(np.int64), scalars, pitch, com)
        for name, (ts, ks, vs) in extras.items():
            self.recorder.scalars(name, ts, ks, vs)
        self.batches += 1

    def serve(self, inp: BinaryIO) -> None:
        """Messages until "close" or the end of input (a truncated message included)."""
        while True:
            try:
                msg = pickle.load(inp)
            except (EOFError, pickle.UnpicklingError):
                return
            try:
                if msg[0] == "rows":
                    self.rows_in(msg[1], msg[2])
                elif msg[0] == "event":
                    self.recorder.event(*msg[1:])
                elif msg[0] == "trial":
                    self.recorder.trial(*msg[1:])
                elif msg[0] == "close":
                    return
                else:
                    raise ValueError(f"unknown message {msg[0]!r}")
            except Exception as e:               # one bad message costs itself, not the recording
                self.errors += 1
                print(f"telemetry writer: {type(e).__name__}: {e} (message skipped)", file=sys.stderr)


def main() -> int:
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)                  # Rerun's or anyone's prints go to stderr, not into the answers
    os.nice(10)                    # the loop's CPU time first: this is bookkeeping
    inp = sys.stdin.buffer

    def answer(msg: tuple) -> None:
        pickle.dump(msg, out)
        out.flush()

    try:
        _, sinks, groups = pickle.load(inp)
        busy = _port_free(sinks.serve_port) if sinks.serve_port else None
        if busy:
            answer(("error", busy, "telemetry.serve_port"))
            return 1
        writer = _Writer(sinks, groups)
    except Exception as e:                     # whatever stops the recording's start: the daemon says it
        answer(("error", f"telemetry writer: {type(e).__name__}: {e}"))
        return 1
    answer(("ready", writer.server.uri if writer.server is not None else None))
    try:
        writer.serve(inp)
    finally:
        writer.recorder.close(timeout=1.0)
    try:
        answer(("closed", {"rows": writer.recorder.rows, "batches": writer.batches, "errors": writer.errors}))
    except OSError:
        pass                                   # the daemon is gone; the file is complete anyway
    # The recording is flushed and its sinks closed: the interpreter's own teardown (Rerun's
    # and numpy's, 0.15-0.3 s) would only hold up the daemon's exit, which waits for this one.
    sys.stderr.flush()
    os._exit(0)


if __name__ == "__main__":
    sys.exit(main())
