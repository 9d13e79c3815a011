"""The daemon's remote interface over Zenoh: commands, status, state, trials, faults, log.

Key space under `standup/<robot_id>/` (daemon/remote/REMOTE.md has every payload):

    status          queryable  the daemon's status                           -> {"ok": true, "status": {...}}
    schema          queryable  the commands' JSON Schema (daemon/remote/commands.schema.json)
    cmd/<name>      queryable  start stop arm disarm estop reset controller load save params calibrate
    state           publisher  the last tick's state, `zenoh.state_rate_hz` (SI units)
    trial           publisher  a trial's result when it ends
    faults          publisher  every transition into FAULT, with its reason
    log             publisher  the daemon's log records (INFO and up)
    alive           liveliness token: present while the daemon runs

Threads. The control thread never waits on Zenoh: a command is validated on the Zenoh thread
that delivers the query (decoded into its type, daemon/remote/commands.py), then submitted to the
spine (`Spine.submit`), whose control thread checks the state and applies it at the start of
the next tick. The query callback returns at once; a small worker pool waits on the Future
(at most `zenoh.command_timeout`) and replies, so a slow command never holds up Zenoh's
receive path and an e-stop behind it. `estop` is the exception to the queue: its callback
calls `Spine.estop()` directly (a flag the safety layer reads in the next tick). State, trial
results, faults and log records are published by a publisher thread from snapshots and
bounded deques the control thread fills in O(1).

Every reply is JSON: {"ok": true, ...} or {"ok": false, "error": "..."}; a refused command
changed nothing. Every reply and publication carries the encoding `application/json` (JSON
below), so that a client in any language can tell what the bytes are.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import logging
import math
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from pathlib import Path
from typing import Any, Callable

import msgspec
import zenoh

from standup.config.loader import ConfigError, from_dict
from standup.daemon.controllers import registry
from standup.daemon.controllers.base import ZeroTorque
from standup.daemon.controllers.learned import LearnerStore
from standup.daemon.controllers.registry import radians
from standup.daemon.remote import commands
from standup.daemon.remote.commands import COMMANDS, MAX_ERROR, CommandError
from standup.daemon.runtime.config import DaemonConfig, ZenohConfig
from standup.daemon.runtime.loop import RequestError, Spine
from standup.daemon.runtime.safety import Safety, SafetyConfig
from standup.daemon.runtime.states import State, Transition, TransitionError
from standup.daemon.sessions.calibration import Calibrator
from standup.daemon.sessions.session import LearningSession, prepare_session
from standup.daemon.sessions.trials import PostureTrial, SessionRunner
from standup.learning.hierarchy import agent_state
from standup.learning.weights import state_checksum

log = logging.getLogger("standup.daemon")

PREFIX = "standup"
MAX_PENDING = 16          # commands waiting on the control thread at once; more get "busy"
# Zenoh's default encoding is `zenoh/bytes` (opaque): every payload the daemon sends says JSON.
JSON = zenoh.Encoding.APPLICATION_JSON


def key_prefix(robot_id: str) -> str:
    return f"{PREFIX}/{robot_id}"


def session_config(zc: ZenohConfig, base: Path) -> zenoh.Config:
    """The daemon's Zenoh config: `zc.config` (relative to `base`, the daemon.toml's folder)
    with the listen endpoint tcp/127.0.0.1:<port> when `zc.port` is not 0."""
    path = Path(zc.config)
    path = path if path.is_absolute() else base / path
    if not path.is_file():
        raise ConfigError(path, "-", "Zenoh config file not found ([zenoh] config)")
    try:
        conf = zenoh.Config.from_file(str(path))
    except Exception as e:  # zenoh raises its own error type for bad JSON5 or unknown keys
        raise ConfigError(path, "-", f"not a valid Zenoh config ({e})") from None
    if zc.port:
        conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{zc.port}"]))
    return conf


def open_session(zc: ZenohConfig, base: Path) -> zenoh.Session:
    """The daemon's Zenoh session; ConfigError (naming the config) if it cannot be opened,
    e.g. because another daemon already listens on the port."""
    conf = session_config(zc, base)
    try:
        return zenoh.open(conf)
    except zenoh.ZError as e:
        where = f"port {zc.port}" if zc.port else "its listen endpoints"
        raise ConfigError(base / "daemon.toml", "zenoh", f"cannot open the Zenoh session on {where} "
                          f"(another daemon listening there?): {str(e).split('  at ')[0]}") from None


# ---------------------------------------------------------------------- payloads
SAFETY_KEYS = commands.SafetyParams.__struct_fields__


def payload_bytes(payload: Any) -> bytes:
    """A query's payload (zenoh.ZBytes or None) as bytes."""
    return b"" if payload is None else payload.to_bytes()


# ---------------------------------------------------------------------- log records
class ZenohLogHandler(logging.Handler):
    """Queues log records for the publisher thread: O(1) in the logging thread, which may be
    the control thread; a full queue drops records and counts them."""

    def __init__(self, maxlen: int = 1000, level: int = logging.INFO) -> None:
        super().__init__(level)
        self.records: collections.deque[logging.LogRecord] = collections.deque()
        self.maxlen = maxlen
        self.dropped = 0

    def emit(self, record: logging.LogRecord) -> None:
        if len(self.records) >= self.maxlen:
            self.dropped += 1
        else:
            self.records.append(record)


# ---------------------------------------------------------------------- the server
class Remote:
    """Serves the key space for `spine` until `close()`."""

    def __init__(self, spine: Spine, session: zenoh.Session, runner: SessionRunner | None = None,
                 extra_status: Callable[[], dict[str, Any]] | None = None,
                 learner: LearnerStore | None = None, recording: Path | None = None,
                 calibrator: Calibrator | None = None) -> None:
        """Serve on `session` (open_session); `close()` closes it. `recording`: the run's
        telemetry .rrd, referenced by learning sessions. `calibrator`: cmd/calibrate's."""
        self.learner = learner
        self.calibrator = calibrator
        self.recording = recording
        cfg: DaemonConfig = spine.cfg
        self.spine = spine
        self.zc = cfg.zenoh
        self.prefix = key_prefix(cfg.robot_id)
        self.runner = runner or SessionRunner(spine)
        if runner is None:
            spine.on_tick.append(self.runner.on_tick)
        self.extra_status = extra_status
        self.trials: collections.deque[dict[str, Any]] = collections.deque(maxlen=1000)
        self.runner.listeners.append(self.trials.append)
        self.log_handler = ZenohLogHandler()
        self.counts = {"commands": 0, "refused": 0, "busy": 0}
        self.last_estop: dict[str, Any] | None = None
        self._pending = threading.BoundedSemaphore(MAX_PENDING)
        self._pool = ThreadPoolExecutor(max_workers=4, thread_name_prefix="standup-remote")
        self.session = session
        s, p = self.session, self.prefix
        self._queryables = [s.declare_queryable(f"{p}/status", self._on_status),
                            s.declare_queryable(f"{p}/schema", self._on_schema),
                            s.declare_queryable(f"{p}/cmd/*", self._on_command)]
        self.pub = {name: s.declare_publisher(f"{p}/{name}", encoding=JSON)
                    for name in ("state", "trial", "faults", "log")}
        self.token = s.liveliness().declare_token(f"{p}/alive")
        root = logging.getLogger("standup")
        root.addHandler(self.log_handler)
        if root.getEffectiveLevel() > logging.INFO:     # `log` promises INFO and up
            root.setLevel(logging.INFO)
        # Transitions before the remote came up are history, not news.
        self._seen: Transition | None = spine.sm.history[-1] if spine.sm.history else None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._publish_loop, name="standup-remote-pub", daemon=True)
        self._thread.start()
        log.info("remote interface on %s/** (zenoh id %s)", p, s.info.zid())

    # ------------------------------------------------------------------ queries
    def _on_status(self, query: zenoh.Query) -> None:
        query.reply(query.key_expr, dumps({"ok": True, "status": self.status()}), encoding=JSON)

    @staticmethod
    def _on_schema(query: zenoh.Query) -> None:
        """The schema from the daemon itself: a client needs no copy of the repository, and
        gets the one this daemon validates with."""
        query.reply(query.key_expr, commands.schema_text(), encoding=JSON)

    def _on_command(self, query: zenoh.Query) -> None:
        """Runs on a Zenoh thread: validate, then e-stop at once or hand the rest to a worker.
        Every query is answered, whatever its payload: a failure of the handler itself is
        logged and replied as an error."""
        name = str(query.key_expr).rsplit("/", 1)[-1]
        self.counts["commands"] += 1
        if name == "estop":
            self._reply(query, self._estop(query.payload))
            return
        try:
            self._command(query, name)
        except Exception as e:                       # a defect: still answered, never silent
            log.exception("cmd/%s: unexpected error", name)
            self._refuse(query, f"{name}: internal error ({type(e).__name__}: {e})")

    def _command(self, query: zenoh.Query, name: str) -> None:
        try:
            params = commands.decode(name, payload_bytes(query.payload))
            if name in ("load", "save"):
                self._reply(query, self._weights(name, params))
                return
            work = self._request(name, COMMANDS[name], params)
        except (CommandError, ConfigError) as e:
            self._refuse(query, str(e))
            return
        if not self._pending.acquire(blocking=False):
            self.counts["busy"] += 1
            self._refuse(query, f"busy: {MAX_PENDING} commands already waiting for the control thread")
            return
        fut = self.spine.submit(work)
        self._pool.submit(self._await, query, name, fut)

    def _estop(self, payload: Any) -> dict[str, Any]:
        """E-stop on any payload: the latch is set before the payload is looked at; a malformed
        payload is reported, never a reason not to stop."""
        self.spine.safety.estop()                # zero torque from the next tick, whatever follows
        k = self.spine.k
        warning = None
        try:
            reason = commands.decode("estop", payload_bytes(payload)).reason
        except Exception as e:                   # CommandError, or anything a hostile payload provokes
            reason, warning = commands.Estop().reason, f"payload ignored: {e}"[:MAX_ERROR]
        self.spine.estop(reason)
        self.last_estop = {"tick_at_arrival": k, "time": time.time(), "reason": reason}
        log.warning("remote e-stop at tick %d: %s", k, reason)
        reply = {"ok": True, "command": "estop", "estop": "latched", "tick_at_arrival": k}
        if warning:
            reply["warning"] = warning
        return reply

    def _weights(self, name: str, params: commands.WeightsFile) -> dict[str, Any]:
        """Load or save the learner's weights here, on a Zenoh thread: file I/O never reaches
        the control thread. Only files named in `[learning] weights_dir` are read or written;
        save never replaces a file that is not a weights file. A refused load leaves the loaded
        learner as it was."""
        from standup.learning.weights import read_weights

        folder = Path(self.spine.cfg.learning.weights_dir)
        path = folder / params.name
        if self.learner is None:
            return {"ok": False, "error": f"{name}: not available: the daemon has no robot model for weights"}
        if name == "load" and not (path.is_file() and not path.is_symlink()):
            return {"ok": False, "error": f"load: {path}: no such file in the weights directory"}
        if name == "save":
            if path.exists() or path.is_symlink():
                try:
                    if path.is_symlink() or not path.is_file():
                        raise ValueError("not a regular file")
                    read_weights(path)
                except (ValueError, OSError) as e:
                    return {"ok": False, "error": f"save: {path} exists and is not a weights file: "
                                                  f"not replaced ({e})"[:MAX_ERROR]}
            try:
                folder.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                return {"ok": False, "error": f"save: {folder}: cannot make the weights directory ({e})"}
        try:
            op = self.learner.load if name == "load" else self.learner.save
            return {"ok": True, "command": name, **op(path, self.spine.controller)}
        except (ValueError, OSError) as e:          # WeightsError among them
            return {"ok": False, "error": f"{name}: {e}"}

    def _request(self, name: str, cmd: commands.Command, params: Any) -> Callable[[], dict[str, Any]]:
        """The function the control thread runs for `name`; it checks the state first."""
        spine, runner = self.spine, self.runner
        action: Callable[[], dict[str, Any]]
        if name == "arm":
            action = lambda: {"state": spine.arm()}
        elif name == "disarm":
            action = lambda: {"state": spine.disarm()}
        elif name == "reset":
            action = lambda: {"state": spine.reset_fault()}
        elif name == "start" and isinstance(params, (commands.NewSession, commands.ResumedSession)):
            action = self._learning_start(params)
        elif name == "start":
            trial = PostureTrial(radians(params.sequence_deg), reach=math.radians(params.reach_deg),
                                 time_limit=params.time_limit, final_time=params.final_time)
            action = lambda: {"state": runner.start(trial), "session": trial.describe()}
        elif name == "stop":
            action = lambda: {"result": runner.stop(), "state": spine.sm.state.value}
        elif name == "controller":
            if isinstance(params, commands.Learned):
                if self.learner is None or self.learner.controller is None:
                    raise CommandError("controller learned: no learner loaded (cmd/load first)")
                ctrl = self.learner.controller
            else:
                ctrl = registry.build(params.__struct_config__.tag, params)
            action = lambda: {"controller": (spine.switch(ctrl), ctrl.describe())[1]}
        elif name == "calibrate":
            if self.calibrator is None:
                raise CommandError("calibrate: not available: the daemon has no calibration set up")
            action = self.calibrator.request
        elif name == "params":
            current = spine.cfg.safety
            merged = {k: getattr(current, k) for k in SAFETY_KEYS}
            merged.update((k, v) for k, v in msgspec.structs.asdict(params).items() if v is not msgspec.UNSET)
            new = from_dict(SafetyConfig, merged, "params payload")
            action = lambda: self._apply_safety(new)
        else:
            raise CommandError(f"command {name!r} has no handler")

        def run() -> dict[str, Any]:
            state = spine.sm.state
            if state not in cmd.states:
                raise RequestError(f"{name} is not allowed in state {state.value} "
                                   f"(allowed in: {', '.join(s.value for s in State if s in cmd.states)})")
            return action()
        return run

    def _learning_start(self, params: commands.NewSession | commands.ResumedSession) -> Callable[[], dict[str, Any]]:
        """Here, on the command thread: find and read what the session starts from (a resumed
        session's checkpoint). On the control thread: take the learner and start."""
        if self.learner is None:
            raise CommandError("start: not available: the daemon has no robot model for weights")
        cfg = self.spine.cfg.learning
        try:
            prepared = prepare_session(self.learner, cfg, getattr(params, "resume", None))
        except (ValueError, OSError) as e:           # WeightsError among them
            raise CommandError(f"start: {e}") from None
        trials = None if params.trials is msgspec.UNSET else params.trials
        session = LearningSession(prepared, self.learner, cfg, trials=trials, recording=self.recording)
        spine, runner = self.spine, self.runner

        def start() -> dict[str, Any]:
            if spine.sm.state is not State.ARMED:          # checked before the learner is taken
                raise RequestError(f"start needs ARMED (state {spine.sm.state.value})")
            last = spine.last
            session.begin(spine.controller, spine.k, last.readings.t if last is not None else 0.0)
            out = {"state": runner.start(session), "session": session.describe()}
            if prepared.resumed_from is not None:
                # the learner as resumed: its arrays' checksum is the checkpoint header's iff identical
                out["resumed"] = {"checkpoint": str(prepared.resumed_from), "trials": session.agent.trials,
                                  "checksum": state_checksum(agent_state(session.agent)[1])}
            return out
        return start

    def _apply_safety(self, new: SafetyConfig) -> dict[str, Any]:
        """Control thread: the new limits from this tick on; the e-stop latch and the stale
        counters carry over (a parameter change must not clear a trip in progress)."""
        spine = self.spine
        old = spine.safety
        spine.safety = Safety(new)
        spine.safety.estop_latched = old.estop_latched
        spine.safety.missing, spine.safety._missing_all = old.missing, old._missing_all
        spine.cfg = dataclasses.replace(spine.cfg, safety=new)
        log.info("safety parameters set: %s", {k: getattr(new, k) for k in SAFETY_KEYS})
        return {"safety": {k: getattr(new, k) for k in SAFETY_KEYS}}

    def _await(self, query: zenoh.Query, name: str, fut: Future) -> None:
        try:
            try:
                out = fut.result(timeout=self.zc.command_timeout)
                reply = {"ok": True, "command": name, **out}
            except FutureTimeout:
                if fut.cancel():
                    reply = {"ok": False, "error": f"{name}: withdrawn, the control thread did not take it "
                                                   f"within {self.zc.command_timeout} s"}
                else:                      # it is running now: its answer comes within a tick
                    reply = {"ok": True, "command": name, **fut.result(timeout=1.0)}
            except (RequestError, TransitionError, CommandError, ValueError) as e:
                reply = {"ok": False, "error": f"{name}: {e}"}
            if not reply["ok"]:
                self.counts["refused"] += 1
            self._reply(query, reply)
        finally:
            self._pending.release()

    def _refuse(self, query: zenoh.Query, error: str) -> None:
        self.counts["refused"] += 1
        self._reply(query, {"ok": False, "error": error})

    @staticmethod
    def _reply(query: zenoh.Query, reply: dict[str, Any]) -> None:
        error = reply.get("error")
        if isinstance(error, str) and len(error) > MAX_ERROR:
            reply = {**reply, "error": error[:MAX_ERROR] + "..."}
        query.reply(query.key_expr, dumps(reply), encoding=JSON)
        query.drop()                       # Zenoh sends the final reply when the query is dropped

    # ------------------------------------------------------------------ status and publishers
    def status(self) -> dict[str, Any]:
        out = self.spine.status()
        out.update(robot_id=self.spine.cfg.robot_id, session=self.runner.describe(),
                   trials=self.runner.trials, remote=dict(self.counts, log_dropped=self.log_handler.dropped),
                   last_estop=self.last_estop)
        if self.extra_status is not None:
            out.update(self.extra_status())
        return out

    def _publish_loop(self) -> None:
        period = 1.0 / self.zc.state_rate_hz
        next_t = time.monotonic()
        last_k = None
        while not self._stop.is_set():
            snap = self.spine.last
            if snap is not None and snap.readings.k != last_k:
                last_k = snap.readings.k
                self.pub["state"].put(dumps(state_message(snap)))
            self._publish_faults()
            while self.trials:
                self.pub["trial"].put(dumps(self.trials.popleft()))
            self._publish_log()
            next_t += period
            delay = next_t - time.monotonic()
            if delay < 0:                         # fell behind (VM stall): skip, do not burst
                next_t = time.monotonic()
                delay = 0.0
            self._stop.wait(delay)

    def _publish_faults(self) -> None:
        """Transitions into FAULT since the last one seen (found by identity: the control
        thread may trim the history meanwhile)."""
        history = self.spine.sm.history[-50:]
        new: list[Transition] = []
        for tr in reversed(history):
            if tr is self._seen:
                break
            new.append(tr)
        for tr in reversed(new):
            if tr.target is State.FAULT:
                self.pub["faults"].put(dumps({"tick": tr.k, "time": tr.wall_time, "from": tr.source.value,
                                                   "reason": tr.reason}))
        if history:
            self._seen = history[-1]

    def _publish_log(self) -> None:
        h = self.log_handler
        while h.records:
            r = h.records.popleft()
            self.pub["log"].put(dumps({"time": r.created, "level": r.levelname, "logger": r.name,
                                            "message": r.getMessage()}))

    def close(self) -> None:
        """Publish what is queued, withdraw the token and the keys, close the session."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        logging.getLogger("standup").removeHandler(self.log_handler)
        self._pool.shutdown(wait=True, cancel_futures=False)
        snap = self.spine.last
        if snap is not None:
            self.pub["state"].put(dumps(state_message(snap)))
        self._publish_faults()
        self._publish_log()
        self.token.undeclare()
        for q in self._queryables:
            q.undeclare()
        self.session.close()


def state_message(snap) -> dict[str, Any]:
    """The `state` payload: tick, time (s), state, controller, estimate (rad, rad/s), command (N m)."""
    e, c = snap.estimate, snap.command
    return {"tick": snap.readings.k, "t": snap.readings.t, "state": snap.state.value, "controller": snap.controller,
            "valid": e.valid, "pitch": e.pitch, "hip": e.hip, "knee": e.knee, "pitch_rate": e.pitch_rate,
            "hip_rate": e.hip_rate, "knee_rate": e.knee_rate,
            "tau_hip": c.tau_hip, "tau_knee": c.tau_knee, "enable": c.enable}


def dumps(obj: Any) -> str:
    """JSON with NaN and infinities as null (strict JSON for any client's parser)."""
    return json.dumps(_finite(obj), allow_nan=False)


def _finite(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


class Services:
    """What `standup daemon` / `standup run` attach to the spine before it runs (run_daemon's
    `spine_ready` hook): the session runner, Zenoh remote and Rerun telemetry as configured."""

    def __init__(self, cfg: DaemonConfig, config_dir: Path, telemetry_path: Path | None = None) -> None:
        self.cfg = cfg
        self.config_dir = config_dir
        self.telemetry_path = telemetry_path
        # Opened here, before the bus, so a bad Zenoh config or a port in use stops start-up
        # like a bad daemon.toml does.
        self.session = open_session(cfg.zenoh, config_dir) if cfg.zenoh.enabled else None
        self.runner: SessionRunner | None = None
        self.remote: Remote | None = None
        self.telemetry = None
        try:
            # the stored calibration is read here: a bad file stops start-up like a bad config
            self.calibrator = Calibrator(cfg, config_dir)
            self.learner = LearnerStore(config_dir / cfg.robot)
            if cfg.learning.weights:
                path = Path(cfg.learning.weights).expanduser()
                path = path if path.is_absolute() else config_dir / path
                try:
                    self.learner.load(path, ZeroTorque())
                except (ValueError, OSError) as e:        # WeightsError among them
                    raise ConfigError(config_dir / "daemon.toml", "learning.weights", str(e)) from None
            if cfg.telemetry.enabled:
                # The Rerun writer starts here too, so that a viewer port in use stops start-up.
                from standup.daemon.telemetry.publish import Telemetry
                from standup.daemon.telemetry.writer import TelemetryError
                try:
                    self.telemetry = Telemetry(cfg.telemetry, cfg.robot_id, telemetry_path, urdf=self.learner.urdf)
                except TelemetryError as e:
                    raise ConfigError(config_dir / "daemon.toml", e.key, str(e)) from None
                except (ValueError, OSError) as e:
                    raise ConfigError(config_dir / "daemon.toml", "telemetry", str(e)) from None
        except BaseException:
            self.close()                 # the Zenoh session, opened above
            raise

    def attach(self, spine: Spine) -> None:
        self.runner = SessionRunner(spine)
        spine.on_tick.append(self.runner.on_tick)
        self.calibrator.attach(spine, self.runner)
        if self.telemetry is not None:
            self.telemetry.attach(spine)
            self.runner.listeners.append(self.telemetry.trial)
        if self.session is not None:
            self.remote = Remote(spine, self.session, self.runner,
                                 extra_status=self.telemetry.status if self.telemetry else None,
                                 learner=self.learner,
                                 recording=self.telemetry.path if self.telemetry else None,
                                 calibrator=self.calibrator)

    def close(self) -> None:
        """After the loop has stopped: end a learning session (final checkpoint, summary; waits
        for its writer), then the remote and telemetry."""
        if self.runner is not None:
            self.runner.shutdown()
            # The newest session, ended now or by itself earlier: its files are on disk before
            # the process goes (the writer is a daemon thread).
            last = self.runner.last
            if (isinstance(last, LearningSession) and last.writer is not None
                    and not last.writer.join(timeout=60.0)):
                log.error("learning session: files still being written at exit")
            if not self.calibrator.join(timeout=10.0):
                log.error("calibration: still being stored at exit")
        if self.remote is not None:
            self.remote.close()
        elif self.session is not None:
            self.session.close()
        if self.telemetry is not None:
            self.telemetry.close()
