"""Learning sessions on the robot (sec. 3.4): trials of the loaded learner back to back.

The session takes the daemon's learner (`LearnerStore`: weights learned in simulation, loaded
with cmd/load or from `[learning] weights`), gives it sec. 3.4's learning parameters
(alpha_c = alpha_a = 0.05; eq. 3.21 with sigma1 = 0.3, sigma2 = 0.05, m1 = 0, m2 = 150, counted
in this session's trials) and runs trials with the learned controller (eq. 3.18 at 1 ms, the
agent learning at 10 ms, daemon/controllers/learned.py). Between trials the daemon itself brings the robot
back to the start posture (RESETTING, `ResetController`): a real robot has no reset button.

    RESETTING (lie down if up, straighten the joints, wait at rest) -> RUNNING (one trial) ->
    RESETTING -> ... until `trials` trials or `stop_after_successes` stand-ups; then ARMED.

Files, one directory per session, `<sessions_dir>/<UTC time>/`:
    source.json        the weights the session started from: path, fingerprints, checksum
    session.json       the configuration in force, and per daemon run (a resume is a new run)
                       the telemetry recording (.rrd) and the tick the run started at
    trials.jsonl       one row per trial: standup train's row (outcome, sub-goals, performance,
                       duration, path, successes) plus wall_time (UNIX s at the trial's end),
                       wall_s, tick_start, tick_end (ticks of the daemon run's .rrd) and
                       reset_s (the reset before it, s); a trial cut short has outcome
                       "aborted" and the reason
    checkpoint-NNNNNN.npz  the learner after trial NNNNNN (learning.weights, atomic), every
                       `checkpoint_every` trials and at the end; the newest `keep_checkpoints`
    best.npz           the best weights the session's guard has seen (daemon/sessions/guard.py), when
                       they are not the ones it started from; rows carry the guard's decisions
                       ("guard": start rate, best, fallback, drop best; summary.json's end: end on best)
    summary.json       at the end of each run: counts, stand-ups, how it ended, recordings
The .rrd: the daemon writes one recording per run (daemon/telemetry/publish.py); a session does not
write a second one (that would double the telemetry's work on the robot's computer) but
references the run's file and its tick range (session.json, summary.json, each row's ticks).

Ending. `stop`, a fault (e-stop) and SIGTERM end a session cleanly: a trial in progress is cut
short (`HierarchicalAgent.abort_trial`: counted, recorded as "aborted", no end-of-trial update)
and a final checkpoint of the learner as it then is is written, so the daemon's learner, the
checkpoint and trials.jsonl agree. A crash writes nothing more: the newest checkpoint holds
every trial up to it (`checkpoint_every = 1`: all but the one in progress). `start {"resume":
...}` continues from the newest checkpoint: trial counter, weights and random state exactly as
stored; trials.jsonl is cut back to the checkpoint's trial count.

Threads. Everything in `step` and `close` runs on the control thread and does no file I/O: at
each trial's end the learner's state is copied (`agent_state`: 0.3 ms for a fresh learner, 1.4 ms
median for bench/runs/E1 seed 0 after 1000 trials, 24 modules and 13,700 units: one late tick
per trial, while the servo holds the final posture) and handed with the row to a writer
thread, which writes files in order. Building a session (finding and reading a checkpoint to resume) happens before it is
started, on the thread that handles the command.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from standup.daemon.controllers.base import SERVO_B, SERVO_K, Controller
from standup.daemon.controllers.learned import LearnedController, LearnerStore
from standup.daemon.runtime.config import LearningConfig
from standup.daemon.runtime.loop import RequestError, TickSnapshot
from standup.daemon.runtime.states import State
from standup.daemon.sessions.guard import SessionGuard
from standup.drivers.estimator import StateEstimate
from standup.drivers.kinematics import Kinematics
from standup.learning.hierarchy import HierarchicalAgent, agent_state, with_learning_params
from standup.learning.weights import WeightsError, read_weights, save_state, write_atomic

log = logging.getLogger("standup.daemon")

D = math.pi / 180.0

# Lay-down from standing, (hip, knee) in deg, each reached at `reset_speed_deg_s` and held
# `reset_hold` s, then the joints go straight (0, 0). Designed and measured on the simulated
# robot (tests/daemon/test_session.py), upright at rest to lying on its front:
#  1. bow forward (hip -100): the head comes down in front of the toe and touches the floor
#     slowly (the centre of mass stays over the foot: theta_m < 10 deg);
#  2. lean the thigh forward (knee -30): the centre of mass passes the toe; the robot tips
#     forward about the toe, carried by the head on the floor (a "prop", sec. 3.3.1 backwards);
#  3. open the hip (-50, then 0) with the knee back to 0: the body lowers onto its front.
# Bending the knee the other way (> 0) tips the robot onto its back; bowing without the knee
# lean leaves it propped, and straightening then stands it up again.
LAY_DOWN_DEG: tuple[tuple[float, float], ...] = ((-100.0, 0.0), (-100.0, -30.0), (-50.0, -30.0))
# theta_m below this (deg) is lying on the back: the daemon cannot turn the robot over.
ON_BACK_THETA_M_DEG = -45.0
# s: the rates are averaged over about this long before the at-rest test. The estimated joint
# rate of a still joint dithers by +-7 deg/s when it sits on an encoder count's edge (one count,
# 0.022 deg, in 1 ms through the 80 Hz filter); that averages out, a real motion does not.
REST_AVERAGE = 0.1


# ---------------------------------------------------------------------- the reset controller
class ResetController(Controller):
    """Brings the robot to the start posture of a trial: lying on its front, joints straight,
    at rest. Each tick the PD servo of eq. 3.18 (no learned term) follows a goal that moves
    toward the current posture target at most `reset_speed_deg_s`:

    - lying (theta_m > `lying_theta_m_deg`): straighten the joints (0, 0);
    - otherwise (standing, or anywhere in between): the lay-down sequence `LAY_DOWN_DEG`, then
      straighten;
    then wait until the pitch, hip and knee rates (averaged over REST_AVERAGE) are all below
    `rest_rate_deg_s` for `rest_time` s, and check the robot is lying: `done`. If it is not, the lay-down is tried
    once more. On its back, or not done within `reset_timeout`, it gives up: `failed` says why
    (the session ends; a person must look). theta_m comes from the estimate through the URDF's
    kinematics, as the task rules take it."""

    name = "reset"

    def __init__(self, cfg: LearningConfig, kin: Kinematics, k: float = SERVO_K, b: float = SERVO_B) -> None:
        self.cfg = cfg
        self.kin = kin
        self.k, self.b = k, b
        self.speed = cfg.reset_speed_deg_s * D
        self.lying = cfg.lying_theta_m_deg * D
        self.rest_rate = cfg.rest_rate_deg_s * D
        self.phase = "new"
        self.failed: str | None = None
        self.lay_downs = 0
        self.goal = (0.0, 0.0)
        self.targets: list[tuple[float, float]] = []
        self._t = self._t0 = 0.0
        self._held_since: float | None = None
        self._rest_since: float | None = None
        self._rates = [0.0, 0.0, 0.0]           # pitch, hip, knee rates averaged over REST_AVERAGE, rad/s

    @property
    def done(self) -> bool:
        return self.phase == "done"

    def theta_m(self, est: StateEstimate) -> float:
        return self.kin.theta_m(est.pitch, est.hip, est.knee)

    def start(self, est: StateEstimate, t: float) -> None:
        self._t0 = self._t = t
        self.goal = (est.hip, est.knee)          # from where the joints are: no jump
        self.lay_downs = 0
        self.failed = None
        self.on_back = False           # failed because the robot lies on its back (a person must turn it)
        self._plan(est, t)

    def _plan(self, est: StateEstimate, t: float) -> None:
        theta_m = self.theta_m(est)
        if theta_m < ON_BACK_THETA_M_DEG * D:
            self.on_back = True
            self._fail(f"the robot lies on its back (theta_m {math.degrees(theta_m):.0f} deg); "
                       "the daemon cannot turn it over")
            return
        if theta_m > self.lying:
            self.targets = [(0.0, 0.0)]
            self.phase = "straighten"
        else:
            self.lay_downs += 1
            self.targets = [(h * D, k * D) for h, k in LAY_DOWN_DEG] + [(0.0, 0.0)]
            self.phase = "lay_down"
        self._held_since = self._rest_since = None

    def _fail(self, why: str) -> None:
        self.failed = why
        self.phase = "failed"
        self.targets = []
        log.warning("reset failed: %s", why)

    def compute(self, est: StateEstimate, t: float) -> tuple[float, float]:
        dt, self._t = t - self._t, t
        if self.phase not in ("done", "failed") and t - self._t0 > self.cfg.reset_timeout:
            self._fail(f"not at rest lying within {self.cfg.reset_timeout:g} s "
                       f"(phase {self.phase}, theta_m {math.degrees(self.theta_m(est)):.0f} deg)")
        a = min(1.0, max(dt, 0.0) / REST_AVERAGE)
        r = self._rates
        for i, v in enumerate((est.pitch_rate, est.hip_rate, est.knee_rate)):
            r[i] += a * (v - r[i])
        if self.targets:
            self._follow(est, t, dt)
        elif self.phase == "rest":
            self._wait_at_rest(est, t)
        gh, gk = self.goal
        return (self.k * (gh - est.hip) - self.b * est.hip_rate,
                self.k * (gk - est.knee) - self.b * est.knee_rate)

    def _follow(self, est: StateEstimate, t: float, dt: float) -> None:
        """Move the goal toward the first target; hold it `reset_hold` s once there."""
        th, tk = self.targets[0]
        step = self.speed * max(dt, 0.0)
        gh, gk = self.goal
        gh += max(-step, min(step, th - gh))
        gk += max(-step, min(step, tk - gk))
        self.goal = (gh, gk)
        if (gh, gk) != (th, tk):
            return
        if self._held_since is None:
            self._held_since = t
        last = len(self.targets) == 1
        # the last target (straight) is held by waiting at rest, not by the clock
        if last or t - self._held_since >= self.cfg.reset_hold:
            self.targets.pop(0)
            self._held_since = None
            if not self.targets:
                self.phase = "rest"

    def _wait_at_rest(self, est: StateEstimate, t: float) -> None:
        still = max(abs(v) for v in self._rates) < self.rest_rate
        if not still:
            self._rest_since = None
            return
        if self._rest_since is None:
            self._rest_since = t
        if t - self._rest_since < self.cfg.rest_time:
            return
        if self.theta_m(est) > self.lying:
            self.phase = "done"
        elif self.lay_downs < 2:
            self._plan(est, t)
        else:
            self._fail(f"at rest but not lying after {self.lay_downs} lay-downs "
                       f"(theta_m {math.degrees(self.theta_m(est)):.0f} deg)")

    def telemetry(self) -> dict[str, float]:
        return {"subgoal_hip": self.goal[0], "subgoal_knee": self.goal[1]}

    def describe(self) -> dict[str, object]:
        out: dict[str, object] = {"name": self.name, "phase": self.phase,
                                  "goal_deg": (math.degrees(self.goal[0]), math.degrees(self.goal[1]))}
        if self.failed:
            out["failed"] = self.failed
        return out


# ---------------------------------------------------------------------- files
def utc_stamp() -> str:
    return time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())


def write_json(path: Path, obj: Any) -> None:
    """Atomically (learning.weights.write_atomic), like every file a user would be sad to lose."""
    write_atomic(path, json.dumps(obj, indent=1, default=str).encode())


def checkpoints(directory: Path) -> list[Path]:
    """The session's checkpoints, oldest first (the name carries the trial count)."""
    return sorted(directory.glob("checkpoint-*.npz"))


def latest_session(sessions_dir: Path) -> Path:
    """The newest session directory (by name: the UTC time it started) that has a checkpoint."""
    found = sorted(d for d in sessions_dir.glob("*") if d.is_dir() and checkpoints(d)) if sessions_dir.is_dir() else []
    if not found:
        raise ValueError(f"resume: no session with a checkpoint under {sessions_dir}")
    return found[-1]


def newest_checkpoint(directory: Path) -> tuple[Path, dict]:
    """The newest checkpoint that reads back whole (checksum and all), with its header."""
    errors = []
    for path in reversed(checkpoints(directory)):
        try:
            meta, _ = read_weights(path)
            return path, meta
        except WeightsError as e:
            errors.append(str(e))
    raise ValueError(f"resume: no readable checkpoint in {directory}" + (f" ({'; '.join(errors)})" if errors else ""))


def source_info(path: str, header: dict) -> dict[str, Any]:
    """What source.json says of the weights a session started from."""
    agent = header.get("agent", {})
    return {"path": str(Path(path).resolve()), "robot_fingerprint": header.get("robot_fingerprint"),
            "params_fingerprint": header.get("params_fingerprint"), "checksum": header.get("checksum"),
            "trials": agent.get("trials"), "successes": agent.get("successes"), "extra": header.get("extra", {})}


class Writer:
    """The session's file writer: a thread running jobs in order. `put` is O(1) and never
    blocks (the control thread calls it); a failed job is logged and counted, the session
    goes on (the robot must not stop because a disk filled up)."""

    def __init__(self, name: str) -> None:
        self.jobs: queue.SimpleQueue[Callable[[], None] | None] = queue.SimpleQueue()
        self.errors: list[str] = []
        self.done = 0
        self._thread = threading.Thread(target=self._run, name=f"standup-{name}-writer", daemon=True)
        self._thread.start()

    def put(self, job: Callable[[], None]) -> None:
        self.jobs.put(job)

    def close(self) -> None:
        """No more jobs; the thread finishes the queued ones and exits."""
        self.jobs.put(None)

    def join(self, timeout: float | None = None) -> bool:
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def _run(self) -> None:
        while True:
            job = self.jobs.get()
            if job is None:
                return
            try:
                job()
                self.done += 1
            except Exception as e:          # keep writing the rest; the error is reported in status
                self.errors.append(repr(e))
                log.exception("learning session: a file write failed")


# ---------------------------------------------------------------------- the session
@dataclass
class Prepared:
    """What `prepare_session` found, before the control thread starts the session."""

    directory: Path
    learned: LearnedController
    source: dict[str, Any]                   # source.json's contents
    resumed_from: Path | None = None         # the checkpoint, when resuming
    header: dict | None = None               # its header
    rows: list[dict[str, Any]] = dataclasses.field(default_factory=list)   # trials.jsonl so far
    runs: list[dict[str, Any]] = dataclasses.field(default_factory=list)   # session.json's runs so far
    trials_max: int | None = None            # the trials the resumed session was asked for
    guard_best: tuple[dict, dict] | None = None   # the guard's best weights (agent meta, arrays)
    ended_on_best: bool = False              # the run before ended on the guard's best weights


def prepare_session(store: LearnerStore, cfg: LearningConfig, resume: str | None = None) -> Prepared:
    """A new session on the store's learner, or (`resume`: a session directory, or "latest":
    the newest under `sessions_dir`) the continuation of one from its newest checkpoint.
    Reads files: call it off the control thread. ValueError says what is wrong."""
    sessions = Path(cfg.sessions_dir)
    if resume is None:
        if store.controller is None or store.source is None:
            raise ValueError("no learner loaded (cmd/load, or [learning] weights)")
        directory = sessions / utc_stamp()
        n = 1
        while directory.exists():                 # two sessions in one second
            n += 1
            directory = sessions / f"{utc_stamp()}-{n}"
        return Prepared(directory, store.controller, source_info(store.source, store.header or {}))
    directory = latest_session(sessions) if resume == "latest" else Path(resume).expanduser()
    if not directory.is_dir():
        raise ValueError(f"resume: {directory}: not a session directory")
    ckpt, header = newest_checkpoint(directory)
    learned, _ = store.open(ckpt)                  # fingerprint checked: WeightsError is a ValueError
    trials = learned.agent.trials
    rows: list[dict[str, Any]] = []
    log_path = directory / "trials.jsonl"
    if log_path.exists():
        for line in log_path.read_text().splitlines():
            if len(rows) == trials:
                break
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:         # a line cut short by a crash: nothing after it counts
                break
    src = directory / "source.json"
    source = json.loads(src.read_text()) if src.exists() else {}
    sess = directory / "session.json"
    meta = json.loads(sess.read_text()) if sess.exists() else {}
    asked = meta.get("trials_max")
    summary = directory / "summary.json"
    end = (json.loads(summary.read_text()).get("end") or {}) if summary.exists() else {}
    return Prepared(directory, learned, source, ckpt, header, rows, meta.get("runs", []),
                    asked if isinstance(asked, int) and not isinstance(asked, bool) and asked > 0 else None,
                    guard_best(directory, source), (end.get("guard") or {}).get("event") == "end on best")


def apply_learning_config(agent: HierarchicalAgent, c: LearningConfig) -> None:
    """Sec. 3.4's on-robot parameters from daemon.toml's [learning] onto a loaded learner:
    alpha_c, alpha_a, eq. 3.21's sigma1, sigma2, m1, m2, the linear term's exploration capped at
    `linear_spread` (the final option's own spread, HRLParams.final_linear_sigma, too); with
    `learn` off an evaluation (frozen, no noise at all, the final sub-goal's sigma0 included).
    The rest stays as learned in simulation."""
    ac = agent.params.actor_critic
    noise = {"sigma1": c.sigma1, "sigma2": c.sigma2} if c.learn else {"sigma0": 0.0, "sigma1": 0.0, "sigma2": 0.0}
    if any(agent.params.final_linear_sigma):       # the final option's own spread is capped too
        agent.params = dataclasses.replace(agent.params, final_linear_sigma=tuple(
            min(v, c.linear_spread) for v in agent.params.final_linear_sigma))
    with_learning_params(
        agent,
        actor_critic=dataclasses.replace(ac, alpha_c=c.alpha_c, alpha_a=c.alpha_a,
                                         linear_sigma_min=min(ac.linear_sigma_min, c.linear_spread)),
        noise=dataclasses.replace(agent.params.noise, m1=c.m1, m2=c.m2, **noise))
    if c.learn:                                    # the linear term explores at most linear_spread
        for m in agent.modules.values():
            np.minimum(m.ac.linear_spread, c.linear_spread, out=m.ac.linear_spread)
    agent.frozen = not c.learn


def guard_best(directory: Path, source: dict[str, Any]) -> tuple[dict, dict] | None:
    """The best weights a resumed session's guard had: its best.npz, else the weights it started
    from if that file is still what source.json says (its checksum); None if neither reads back
    (the guard then starts from the checkpoint, and says so in the log)."""
    best = directory / "best.npz"
    try:
        if best.exists():
            header, arrays = read_weights(best)
            return header["agent"], arrays
        path = source.get("path")
        if path and Path(path).is_file():
            header, arrays = read_weights(path)
            if header.get("checksum") == source.get("checksum"):
                return header["agent"], arrays
    except (WeightsError, OSError, KeyError) as e:
        log.warning("resume: the guard's best weights do not read back (%s); it starts from the checkpoint", e)
        return None
    log.warning("resume: neither %s nor the source weights read back; the guard starts from the checkpoint", best)
    return None


class LearningSession:
    """Trials of the learned controller with resets in between (module docstring). Built from
    `prepare_session` on a command thread; `begin` on the control thread; then driven by the
    SessionRunner (`step` every tick, `close` at the end)."""

    name = "learning"

    def __init__(self, prepared: Prepared, store: LearnerStore, cfg: LearningConfig,
                 trials: int | None = None, recording: Path | None = None) -> None:
        self.p = prepared
        self.store = store
        self.cfg = cfg
        self.directory = prepared.directory
        self.learned = prepared.learned
        self.agent = prepared.learned.agent
        # a resumed session keeps the trial count it was started with unless told another
        self.max_trials = trials if trials is not None else (prepared.trials_max or cfg.trials)
        self.recording = recording
        self.rows = list(prepared.rows)
        self.successes_needed = cfg.stop_after_successes
        self.reset = ResetController(cfg, self.learned.kin)
        self.controller: Controller = self.reset
        self.phase = State.RESETTING
        self.writer: Writer | None = None
        self.checkpoint: Path | None = prepared.resumed_from
        self.snapshot_ms: list[float] = []       # control-thread cost of each state copy
        self.end: dict[str, Any] | None = None
        self.started_trials = 0                  # trials started in this run
        self._finished = False
        self._wall0 = 0.0
        self._trial_tick = self._trial_wall = 0.0
        self._reset_t0 = 0.0
        self._reset_s = 0.0
        self.guard: SessionGuard | None = None
        self._noise_before = None                # a frozen session's noise schedule before it

    # ------------------------------------------------------------------ control thread
    def begin(self, active: Controller, k: int, t: float) -> None:
        """Take the learner (RequestError, nothing changed, if it is busy): apply sec. 3.4's
        parameters, count from 0 in a new session, start the writer. `active` is the daemon's
        controller, `k` and `t` (s) the current tick."""
        store = self.store
        if store.session is not None:
            raise RequestError(f"the learner is in use by session {store.session}")
        if isinstance(active, LearnedController) and active in (self.learned, store.controller):
            raise RequestError("the learned controller is driving the robot; switch controller first")
        if self.p.resumed_from is None and store.controller is not self.learned:
            raise RequestError("the loaded learner changed since the command was checked; start again")
        self.agent.abort_trial()     # one cut short by a controller switch learns nothing more (as in save)
        c = self.cfg
        self._noise_before = None if c.learn else self.agent.params.noise      # given back at the end
        apply_learning_config(self.agent, c)
        if self.p.resumed_from is None:
            # m1, m2 of eq. 3.21 count this session's trials (sec. 3.4), as standup train --init does.
            self.agent.trials = self.agent.successes = 0
        else:
            store.install(self.learned, self.p.resumed_from, self.p.header or {})
        if c.learn and c.guard_window:
            # A resumed session's guard goes on as it was (its rows, best.npz or the source).
            self.guard = SessionGuard(c.guard_window, c.guard_margin, c.guard_shrink, c.guard_min_stand_ups,
                                      c.guard_drop_after)
            if self.p.resumed_from is None:
                self.guard.start(self.agent)
            else:
                self.guard.resume(self.agent, self.rows, self.p.guard_best, self.p.ended_on_best)
        store.session = self.directory.name
        self.learned.cmd, self.learned.record = None, None
        self._wall0 = time.time()
        self._reset_t0 = t
        self.writer = Writer(self.name)
        self.writer.put(self._open_files(k))
        log.info("learning session %s: %s at trial %d", self.directory,
                 "resumed" if self.p.resumed_from else "started", self.agent.trials)

    def step(self, snap: TickSnapshot) -> dict[str, Any] | None:
        t = snap.readings.t
        if self.phase is State.RESETTING:
            if self.reset.failed:
                self._finish("reset failed", self.reset.failed)
            elif self.reset.done:
                self._reset_s = t - self._reset_t0
                self._trial_tick, self._trial_wall = snap.readings.k + 1, time.time()
                self.controller, self.phase = self.learned, State.RUNNING
                self.started_trials += 1
            return None
        if not self.learned.done:
            return None
        row = self._row(snap, dataclasses.asdict(self.learned.record))
        if self.guard is not None:
            decision = self.guard.after_trial(self.agent, row["outcome"] == "stood")
            if decision is not None:
                row["guard"] = self._apply(decision)
        self._record(row)
        if self.agent.trials % self.cfg.checkpoint_every == 0:
            self._checkpoint()
        if self.agent.trials >= self.max_trials:
            self._finish("trials done", f"{self.agent.trials} trials")
        elif self.successes_needed and self.agent.successes >= self.successes_needed:
            self._finish("successes reached", f"{self.agent.successes} stand-ups")
        else:
            self._new_reset(t)
        return row

    def close(self, snap: TickSnapshot | None, outcome: str, reason: str) -> dict[str, Any]:
        """End the session: cut a trial in progress short (recorded "aborted"), write the final
        checkpoint and the summary (on the writer), release the learner."""
        result: dict[str, Any]
        if self.phase is State.RUNNING and self.agent._active:
            self.agent.abort_trial()
            result = self._row(snap, dataclasses.asdict(self.agent.record)) | {"reason": f"{outcome}: {reason}"}
            self._record(result)
        else:
            result = {"session": self.name, "outcome": outcome, "reason": reason, "trials": self.agent.trials}
        self.learned.cmd, self.learned.record = None, None
        if self.end is None:
            self.end = {"outcome": outcome, "reason": reason}
        if self.guard is not None and (decision := self.guard.finish(self.agent)) is not None:
            self.end["guard"] = self._apply(decision)
        if self._noise_before is not None:
            with_learning_params(self.agent, noise=self._noise_before)
        self._checkpoint()       # the final one (same name as a periodic one of the same trial: replaced, equal)
        k = snap.readings.k if snap is not None else None
        summary = self._summary(k)
        if self.writer is not None:
            self.writer.put(lambda: write_json(self.directory / "summary.json", summary))
            self.writer.close()
        self.store.session = None
        self.agent.frozen = False                 # a run-time mode of this session only
        self._finished = True
        log.info("learning session %s ended (%s: %s) at trial %d", self.directory, outcome, reason, self.agent.trials)
        return result

    @property
    def finished(self) -> bool:
        return self._finished

    def describe(self) -> dict[str, Any]:
        a = self.agent
        out: dict[str, Any] = {"name": self.name, "dir": str(self.directory), "phase": self.phase.value,
                               "trial": a.trials, "successes": a.successes, "trials_max": self.max_trials,
                               "checkpoint": str(self.checkpoint) if self.checkpoint else None,
                               "resumed_from": str(self.p.resumed_from) if self.p.resumed_from else None,
                               "reset": self.reset.describe()}
        if self.writer is not None:
            out["writer"] = {"done": self.writer.done, "errors": self.writer.errors[-3:]}
        if self.guard is not None:
            g = self.guard
            out["guard"] = {"rate": g.rate, "best_rate": g.best_rate, "best_trial": g.best_trial,
                            "fallbacks": g.fallbacks, "noise_scale": g.noise_scale, "luckless": g.luckless}
        return out

    # ------------------------------------------------------------------ internals (control thread)
    def _new_reset(self, t: float) -> None:
        self.reset = ResetController(self.cfg, self.learned.kin)
        self.controller, self.phase = self.reset, State.RESETTING
        self._reset_t0 = t

    def _apply(self, decision) -> dict[str, Any]:
        """Drive with the agent the guard gave (a fallback); keep its best weights on disk."""
        info = decision.info
        if decision.agent is not None:
            self.agent = self.learned.agent = decision.agent
            log.warning("learning session %s: %s", self.directory.name, info)
        if info["event"] in ("best", "drop best"):        # a drop's best is the weights it learns on from
            self._write_best()
        return info

    def _write_best(self) -> None:
        meta, arrays = self.guard.best
        path, params, fp = self.directory / "best.npz", self.agent.params, self.store.fingerprint
        extra = {"session": self.directory.name, "source": self.p.source.get("path"),
                 "rate": self.guard.best_rate, "window": self.guard.window}
        self.writer.put(lambda: save_state(path, params, meta, arrays, fp, extra))

    def _finish(self, outcome: str, reason: str) -> None:
        self.end = {"outcome": outcome, "reason": reason}
        self._finished = True

    def _row(self, snap: TickSnapshot | None, record: dict[str, Any]) -> dict[str, Any]:
        now = time.time()
        return record | {"successes": self.agent.successes, "wall_time": round(now, 3),
                         "wall_s": round(now - self._trial_wall, 3), "tick_start": int(self._trial_tick),
                         "tick_end": snap.readings.k if snap is not None else None,
                         "reset_s": round(self._reset_s, 3)}

    def _record(self, row: dict[str, Any]) -> None:
        self.rows.append(row)
        line = json.dumps(row) + "\n"
        path = self.directory / "trials.jsonl"

        def append() -> None:
            with path.open("a") as f:
                f.write(line)
                f.flush()
                os.fsync(f.fileno())
        self.writer.put(append)

    def _checkpoint(self) -> None:
        """Copy the learner's state here (between trials), write it on the writer."""
        t0 = time.perf_counter()
        meta, arrays = agent_state(self.agent)
        params = self.agent.params
        self.snapshot_ms.append((time.perf_counter() - t0) * 1e3)
        path = self.directory / f"checkpoint-{self.agent.trials:06d}.npz"
        extra = {"session": self.directory.name, "source": self.p.source.get("path")}
        keep, fp = self.cfg.keep_checkpoints, self.store.fingerprint

        def write() -> None:
            save_state(path, params, meta, arrays, fp, extra)
            for old in checkpoints(path.parent)[:-keep]:
                old.unlink()
        self.checkpoint = path
        self.writer.put(write)

    def _open_files(self, k: int) -> Callable[[], None]:
        d, p, cfg = self.directory, self.p, self.cfg
        runs = p.runs + [{"rrd": str(self.recording.resolve()) if self.recording else None, "tick_start": k,
                          "started": utc_stamp(), "trial_at_start": self.agent.trials,
                          "resumed_from": str(p.resumed_from) if p.resumed_from else None}]
        self._runs = runs
        session = {"source": p.source, "learning": dataclasses.asdict(cfg), "trials_max": self.max_trials,
                   "agent_params": dataclasses.asdict(self.agent.params), "runs": runs}
        rows = [json.dumps(r) + "\n" for r in self.rows]

        def open_files() -> None:
            d.mkdir(parents=True, exist_ok=True)
            for tmp in d.glob(".*.tmp"):          # a write killed midway (never under a file's own name)
                tmp.unlink()
            if p.resumed_from is None:
                write_json(d / "source.json", p.source)
            write_json(d / "session.json", session)
            # trials.jsonl holds exactly the checkpoint's trials (a crash may have left more)
            write_atomic(d / "trials.jsonl", "".join(rows).encode())
        return open_files

    def _summary(self, k: int | None) -> dict[str, Any]:
        stood = [r["trial"] for r in self.rows if r.get("outcome") == "stood"]
        runs = [dict(r) for r in getattr(self, "_runs", [])]
        if runs:
            runs[-1]["tick_end"] = k
        return {"dir": str(self.directory), "source": self.p.source, "end": self.end,
                "trials": self.agent.trials, "successes": self.agent.successes,
                "trials_this_run": self.started_trials, "stood_trials": stood,
                "trial_of_5th_success": stood[4] if len(stood) >= 5 else None,
                "checkpoint": str(self.checkpoint) if self.checkpoint else None,
                "wall_s_this_run": round(time.time() - self._wall0, 1),
                "snapshot_ms_max": round(max(self.snapshot_ms), 3) if self.snapshot_ms else None,
                "runs": runs}
