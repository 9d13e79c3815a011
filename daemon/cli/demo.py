"""`standup demo`: the whole system on the bundled defaults, in one process.

The simulated robot answers on a private in-process bus (as in `standup run`); the daemon
drives it with the learned controller on the weights bundled in the package (config/
demo-weights.npz, made by `standup train`, see config/DEMO.md) and runs a learning session of
sec. 3.4: stand-up trials with on-line learning, the daemon's own reset in between, a
checkpoint after every trial. A line per trial shows progress as it goes; at the end a table of
the trials, the Rerun recording and the session directory. Ctrl-C (SIGINT) or SIGTERM stops
it cleanly: the trial in progress is cut short, zero torque, final checkpoint, the table of the
trials so far, exit 0.

Files under --out (default runs/demo/): standup-<time>.rrd (not with --no-recording),
sessions/<time>/ (daemon/sessions/session.py; none with --trials 0), demo.json (what the run
did: trials, stand-ups, turn-overs, how it ended, the calibration in force: the daemon's
status "calibration", offsets and bias in deg). `--resume` continues the newest session under
--out from its last checkpoint.

`--calibrate` first measures the robot's calibration as `standup ctl calibrate` does (the
daemon's calibration session from lying at rest, daemon/sessions/calibration.py), stores it in
the calibration file (`--calibration FILE`, else daemon.toml's [calibration] file) and applies
it, then runs the trials (`--trials 0`: none). A calibration refused or failed ends the demo,
saying why, exit 1, before any trial. Without it, a calibration file already there is loaded
at start, as the daemon does.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import queue
import sys
import threading
import time
from pathlib import Path
from typing import Any

from standup.config import default_path
from standup.daemon.cli.common import count
from standup.daemon.cli.view import DEMO_OUT
from standup.daemon.runtime.states import State

DEMO_WEIGHTS = "demo-weights.npz"
# The demo's exploration noise: sec. 3.4's final sigma2 from the first trial (`--schedule demo`).
# Sec. 3.4's own schedule starts at sigma1 = 0.3 (`--schedule thesis`, daemon.toml [learning]),
# which the bundled weights do not survive for long (bench/RESULTS.md, E5).
DEMO_SIGMA = 0.05
# Ticks the demo's "person" waits after turning the robot over before resuming, as a person
# would wait for it to lie still: the daemon's estimate must have seen the new pose (the
# sensors' latency and the estimate of the tick before), or the reset would judge the robot
# by where it lay before it was turned.
TURN_OVER_SETTLE_TICKS = 200
# Ticks `--calibrate` waits, asking again each tick, for the daemon to take the calibration
# (the robot settling where it starts lying, the estimate becoming valid) before giving up.
CALIBRATE_WAIT_TICKS = 5000


def configure(args) -> tuple[Any, Any, Any]:
    """(daemon Prepared, SimConfig, bus): the bundled configs with the demo's changes: no
    Zenoh (a daemon already serving the port would clash), armed at start, the learner
    loaded, files under --out, the noise schedule of --schedule. Raises ConfigError (file and
    key) before anything runs."""
    from standup.daemon.cli.sim_config import load_sim_config
    from standup.daemon.runtime import service as dmain

    sim, bus = load_sim_config(args.sim_config, "loopback", f"standup-demo-{os.getpid()}", "lockstep")
    prep = dmain.prepare(args.config, bus=bus, timing=args.timing)
    out = Path(args.out).resolve()
    c = prep.cfg
    weights = Path(args.weights).resolve() if args.weights else default_path(DEMO_WEIGHTS)
    learning = c.learning
    calibration = c.calibration
    if args.calibration:
        calibration = dataclasses.replace(calibration, file=str(Path(args.calibration).resolve()))
    if args.schedule != "thesis":
        sigma = DEMO_SIGMA if args.schedule == "demo" else 0.0
        learning = dataclasses.replace(learning, sigma1=sigma, sigma2=sigma, m1=0, m2=1)
    if args.frozen:
        learning = dataclasses.replace(learning, learn=False)
    cfg = dataclasses.replace(
        c,
        zenoh=dataclasses.replace(c.zenoh, enabled=False),
        controller=dataclasses.replace(c.controller, arm_on_start=True),
        telemetry=dataclasses.replace(c.telemetry, dir=str(out), enabled=c.telemetry.enabled and not args.no_recording),
        calibration=calibration,
        learning=dataclasses.replace(learning, weights=str(weights), sessions_dir=str(out / "sessions"),
                                     # --trials 0 (calibrate only) prepares a session it never begins
                                     trials=max(args.trials, 1), stop_after_successes=args.successes),
    )
    return dataclasses.replace(prep, cfg=cfg), sim, bus


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the simulated robot, the daemon and the bundled weights: stand-up trials "
                                    "with on-line learning",
                       description="Start the simulated robot on a private bus and the daemon with the weights "
                                   "bundled in the package; run a learning session (stand-up trials with on-line "
                                   "learning, the daemon's reset in between), one line per trial, a table at the "
                                   "end, a Rerun recording. Ctrl-C stops it cleanly.")
    p.add_argument("--out", default=DEMO_OUT, help="directory for the recording and the session (default: %(default)s)")
    p.add_argument("--trials", type=count(0), default=10,
                   help="trials at most; 0 with --calibrate: calibrate only (default: %(default)s)")
    p.add_argument("--successes", type=count(0), default=3,
                   help="end at this stand-up; 0: run all the trials (default: %(default)s)")
    p.add_argument("--timing", choices=("lockstep", "realtime"), default="lockstep",
                   help="lockstep: as fast as the machine goes; realtime: the robot's 1 kHz (default: %(default)s)")
    p.add_argument("--weights", help="weights to start from (default: the bundled config/demo-weights.npz)")
    p.add_argument("--schedule", choices=("demo", "thesis", "none"), default="demo",
                   help="exploration noise: demo = sigma 0.05 throughout; thesis = daemon.toml's [learning] "
                        "(sec. 3.4: sigma 0.3 -> 0.05 over 150 trials); none = sigma 0 (default: %(default)s)")
    p.add_argument("--frozen", action="store_true",
                   help="learn nothing: an evaluation of the weights ([learning] learn = false)")
    p.add_argument("--resume", action="store_true",
                   help="continue the newest session under --out from its last checkpoint")
    p.add_argument("--calibrate", action="store_true",
                   help="first measure the robot's calibration (encoder zero offsets, inclinometer bias) as "
                        "`standup ctl calibrate` does, store it in the calibration file and apply it; then the trials")
    p.add_argument("--calibration", metavar="FILE",
                   help="the robot's calibration file, loaded at start (and written by --calibrate); "
                        "default: daemon.toml's [calibration] file")
    p.add_argument("--no-recording", action="store_true",
                   help="write no Rerun recording ([telemetry] enabled = false); the session's files as ever")
    p.add_argument("--max-turnovers", type=count(0), default=1000,
                   help="times the demo turns a robot lying on its back over by hand (default: %(default)s)")
    p.add_argument("--config", help="daemon.toml (default: the bundled one)")
    p.add_argument("--sim-config", help="sim.toml of the simulated robot, e.g. config/sim-real.toml "
                                        "(default: the bundled one)")

    def run(args: argparse.Namespace) -> int:
        if args.trials == 0 and not args.calibrate:
            p.error("--trials: expected a number >= 1 (0 only with --calibrate: calibrate only)")
        return main(args)

    p.set_defaults(func=run)


class Printer:
    """Lines to stdout from a thread of their own: the control thread only queues them, so a
    slow terminal or a full pipe never holds up a tick."""

    def __init__(self) -> None:
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name="demo-print", daemon=True)
        self._thread.start()

    def __call__(self, line: str) -> None:
        self._q.put(line)

    def _run(self) -> None:
        while (line := self._q.get()) is not None:
            print(line, flush=True)

    def close(self) -> None:
        """Print what is queued, then stop."""
        self._q.put(None)
        self._thread.join(timeout=10.0)


class DemoSession:
    """Starts the learning session once the daemon is ARMED, prints each trial as it ends, and
    stops the loop when the session is over. Its hooks run on the control thread and only
    queue lines (`say`, a Printer); reading a checkpoint to resume happens on a thread of its own.

    A robot that fell forward over its foot lies on its back, and the daemon cannot turn it
    over (its reset fails and the session ends: on a real robot a person must). The demo plays
    that person: it puts the simulated robot back lying on its front with the test rig's reset,
    and resumes the session from its last checkpoint; each such turn-over is counted, and after
    `max_turnovers` the demo ends."""

    def __init__(self, services, stop: threading.Event, prepared, cfg, nodes, max_turnovers: int = 1000,
                 say=print, calibrate: bool = False, run_trials: bool = True) -> None:
        self.say = say
        self.calibrate = calibrate          # --calibrate, still to do before the session
        self.run_trials = run_trials        # False: calibrate only (--trials 0)
        self.calibration_run: int | None = None     # the calibrator's run id, once it took ours
        self.calibration_failed: str | None = None  # why, if it was refused or failed
        self._calibrate_asked = 0           # ticks the calibrator refused to start (not ready yet)
        self.services = services
        self.stop = stop
        self.cfg = cfg
        self.nodes = nodes
        self.max_turnovers = max_turnovers
        self.directory = prepared.directory
        self.session = self._session(prepared)    # the newest session begun (or about to be, at first)
        self.started = False
        self.turnovers = 0
        self._resuming = False
        self.t_wall = time.monotonic()

    def _session(self, prepared):
        from standup.daemon.sessions.session import LearningSession
        tel = self.services.telemetry
        return LearningSession(prepared, self.services.learner, self.cfg.learning,
                               recording=tel.path if tel is not None else None)

    def _start(self, session) -> None:
        """Begin `session` and hand it to the runner (control thread); RequestError if the
        daemon cannot take it (not ARMED)."""
        runner = self.services.runner
        spine = runner.spine
        last = spine.last
        session.begin(spine.controller, spine.k, last.readings.t if last is not None else 0.0)
        runner.start(session)
        self.session = session

    def _calibrating(self, snap) -> bool:
        """`--calibrate` on the control thread: ask the daemon's calibrator (as cmd/calibrate
        does) until it takes the run, then wait for its outcome. True while it is not done."""
        cal = self.services.calibrator
        if self.calibration_run is None:
            if snap.state is not State.ARMED:
                return True
            from standup.daemon.runtime.loop import RequestError
            try:
                out = cal.request()
            except RequestError as e:
                self._calibrate_asked += 1
                if self._calibrate_asked >= CALIBRATE_WAIT_TICKS:
                    self._calibration_ends(f"not taken within {CALIBRATE_WAIT_TICKS} ticks: {e}")
                return True
            self.calibration_run = out["run"]
            self.say(f"calibrating (run {self.calibration_run}): homing the joints against their stops, "
                     f"storing in {cal.path}")
            return True
        last = cal.last or {}
        if last.get("run") != self.calibration_run or last.get("outcome") == "measuring":
            return True
        if last.get("outcome") != "stored":
            self._calibration_ends(f"{last.get('outcome')}: {last.get('reason')}")
            return True
        if self.services.runner.session is not None or snap.state is not State.ARMED:
            return True
        self.say(f"calibrated: hip offset {last['hip_offset_deg']:+.3f} deg, knee offset "
                 f"{last['knee_offset_deg']:+.3f} deg, pitch bias {last['pitch_bias_deg']:+.3f} deg")
        self.calibrate = False
        if not self.run_trials:
            self.stop.set()
            return True
        return False

    def _calibration_ends(self, why: str) -> None:
        """`--calibrate` failed: said, and the demo ends before any trial (exit 1)."""
        self.calibration_failed = why
        self.say(f"calibration: {why}; no trials run")
        self.calibrate = False
        self.stop.set()

    def on_tick(self, snap) -> None:
        runner = self.services.runner
        if not self.started:
            if snap.state is State.FAULT:
                if self.calibrate:
                    why = (self.services.calibrator.last or {}).get("reason")
                    self._calibration_ends("the daemon went to FAULT" + (f": {why}" if why else ""))
                self.stop.set()
            elif self.calibrate and self._calibrating(snap):
                pass
            elif self.calibration_failed is not None or not self.run_trials:
                pass
            elif snap.state is State.ARMED:
                self._start(self.session)
                self.started = True
                self.say(f"session {self.directory}: up to {self.session.max_trials} trials, "
                         f"ending at stand-up {self.session.successes_needed or '-'}")
            return
        if runner.session is not None or self._resuming:
            return
        end = self.session.end or {}
        if (end.get("outcome") == "reset failed" and self.session.reset.on_back
                and self.turnovers < self.max_turnovers and runner.spine.sm.state is State.ARMED):
            self._resuming = True
            threading.Thread(target=self._turn_over, name="demo-turn-over", daemon=True).start()
        else:
            self.stop.set()

    def _turn_over(self) -> None:
        """Off the control thread: the rig puts the robot back, the session is resumed from its
        checkpoint and started on the control thread. Any failure ends the demo, saying why."""
        from standup.daemon.sessions.session import prepare_session
        try:
            old = self.session
            if old.writer is not None and not old.writer.join(timeout=60.0):
                raise RuntimeError("the session's files are still being written")
            self.nodes.reset()                     # the person: robot back lying on its front
            spine = self.services.runner.spine
            k0, give_up = spine.k, time.monotonic() + 30.0
            while spine.k < k0 + TURN_OVER_SETTLE_TICKS:
                if time.monotonic() > give_up or self.stop.is_set():
                    raise RuntimeError("the daemon's loop did not tick after the robot was turned over")
                time.sleep(0.005)
            self.turnovers += 1
            self.say(f"  (the robot lay on its back: turned over by hand, {self.turnovers}; resuming)")
            session = self._session(prepare_session(self.services.learner, self.cfg.learning,
                                                    resume=str(self.directory)))
        except Exception as e:                     # any failure: said, and the demo ends
            self._give_up(e)
            return

        def start() -> None:
            try:
                self._start(session)
            except Exception as e:                 # e.g. a fault came in between
                self._give_up(e)
            finally:
                self._resuming = False
        self.services.runner.spine.submit(start)

    def _give_up(self, e: Exception) -> None:
        print(f"standup demo: cannot resume the session: {e}", file=sys.stderr, flush=True)
        self.stop.set()

    def trial(self, row: dict[str, Any]) -> None:
        if "trial" not in row:                     # the end of a session, not a trial
            return
        self.say(f"trial {row['trial']:>3}: {row['outcome']:<10} {row['subgoals']:>2} sub-goals  "
                 f"{row['duration']:5.1f} s  stand-ups {row['successes']}  "
                 f"(wall {time.monotonic() - self.t_wall:5.0f} s)")


def table(rows: list[dict[str, Any]]) -> str:
    head = (f"{'trial':>5}  {'outcome':<10}  {'sub-goals':>9}  {'achieved':>8}  {'duration s':>10}  {'reset s':>7}  "
            "path (theta_m, theta1 deg)")
    lines = [head]
    for r in rows:
        path = " ".join(f"({p[0]:g},{p[1]:g})" for p in r.get("path", []))
        reset = r.get("reset_s")
        lines.append(f"{r['trial']:>5}  {r['outcome']:<10}  {r['subgoals']:>9}  {r.get('achieved', 0):>8}  "
                     f"{r['duration']:>10.1f}  {'-' if reset is None else f'{reset:.1f}':>7}  {path}")
    return "\n".join(lines)


def main(args) -> int:
    from standup.daemon.cli.common import setup_logging
    from standup.daemon.remote.server import Services
    from standup.daemon.runtime import service as dmain
    from standup.daemon.sessions.session import prepare_session
    from standup.drivers.bus import open_bus
    from standup.learning.weights import write_atomic
    from standup.sim_bus.nodes import SimNodes

    prep, sim, bus = configure(args)
    setup_logging(quiet=True)
    services = Services(prep.cfg, prep.path.parent)              # loads the weights (ConfigError if bad)
    try:
        prepared = prepare_session(services.learner, prep.cfg.learning, "latest" if args.resume else None)
        nodes = SimNodes(sim.make_robot(), open_bus(bus), sim.nodes)
    except BaseException:
        services.close()            # the Zenoh session and the Rerun writer
        raise
    stop = threading.Event()
    demo: DemoSession | None = None
    printer = Printer()

    def ready(spine) -> None:
        nonlocal demo
        services.attach(spine)
        demo = DemoSession(services, stop, prepared, prep.cfg, nodes, args.max_turnovers, say=printer,
                           calibrate=args.calibrate, run_trials=args.trials > 0)
        services.runner.listeners.append(demo.trial)
        spine.on_tick.append(demo.on_tick)

    agent = services.learner.controller.agent
    sim_path = Path(args.sim_config).resolve() if args.sim_config else default_path("sim.toml")
    print(f"standup demo: simulated robot ({sim_path.name}) on a private bus, {prep.cfg.loop.timing}; "
          f"learner {Path(prep.cfg.learning.weights).name} ({agent.trials} trials, {agent.successes} stand-ups "
          f"in simulation, {'one-joint' if agent.params.one_joint else 'two-joint'}); Ctrl-C stops", flush=True)
    t0 = time.monotonic()
    try:
        code = dmain.run_daemon(prep, stop=stop, spine_ready=ready, local=nodes)
    finally:
        services.close()
        nodes.port.close()
        printer.close()
    # The session's own record (services.close waits for its writer), a trial cut short included.
    log_file = prepared.directory / "trials.jsonl"
    rows = [json.loads(line) for line in log_file.read_text().splitlines()] if log_file.exists() else []
    print()
    print(table(rows))
    stood = sum(r["outcome"] == "stood" for r in rows)
    rec = services.telemetry.path if services.telemetry else None
    wall = time.monotonic() - t0
    turnovers = demo.turnovers if demo is not None else 0
    print(f"{stood} stand-ups in {len(rows)} trials, {wall:.0f} s wall; turned over by hand {turnovers} times")
    end = demo.session.end if demo is not None else None
    if end is not None:
        print(f"session {end['outcome']}: {end['reason']}; files: {prepared.directory}")
    summary = {"session": str(prepared.directory) if args.trials > 0 else None, "trials": len(rows), "stand_ups": stood,
               "turnovers": turnovers, "end": end, "wall_s": round(wall, 1),
               "weights": prep.cfg.learning.weights, "sim_config": str(sim_path),
               "timing": prep.cfg.loop.timing, "calibration": services.calibrator.status()}
    if demo is not None and demo.calibration_failed is not None:
        summary["calibration_failed"] = demo.calibration_failed
        code = code or 1
    Path(args.out).mkdir(parents=True, exist_ok=True)
    write_atomic(Path(args.out) / "demo.json", (json.dumps(summary, indent=1) + "\n").encode())
    if rec is not None:
        # bare `standup view` opens the newest recording under the default --out
        newest = Path(args.out).resolve() == Path(DEMO_OUT).resolve()
        print(f"recording: {rec}\nview it with: standup view" + (" (it opens the newest recording)" if newest else f" {rec}"))
    return code


if __name__ == "__main__":       # pragma: no cover
    sys.exit(main(None))
