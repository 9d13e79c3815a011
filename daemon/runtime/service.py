"""`standup daemon`: configuration, real-time set-up, signals, and the spine's life cycle.

Order of start-up: load and validate every config file (a bad one stops here, before the bus
is opened), open the bus, set up real-time scheduling, tick until the robot answers (READY=1),
then run. SIGTERM / SIGINT stop the loop gracefully (zero torque, STOPPING=1, exit 0); SIGHUP
reloads [controller] and [safety]; a failed reload keeps the running settings.
"""

from __future__ import annotations

import dataclasses
import gc
import logging
import math
import signal
import threading
from dataclasses import dataclass
from pathlib import Path

from standup.config.loader import ConfigError
from standup.daemon.runtime import realtime
from standup.daemon.runtime.config import DaemonConfig, load_daemon_config
from standup.daemon.runtime.loop import Spine, initial_controller
from standup.daemon.runtime.safety import Safety
from standup.daemon.runtime.sdnotify import Notifier
from standup.drivers.bus import BusConfig, open_bus
from standup.drivers.devices import InterfaceConfig, LocalRobot, RobotInterface
from standup.model.robot import load_robot_model

log = logging.getLogger("standup.daemon")


@dataclass
class Prepared:
    cfg: DaemonConfig
    path: Path
    counts_per_rev: int


def prepare(config: str | Path | None, bus: BusConfig | None = None, timing: str | None = None) -> Prepared:
    """Load and check everything the daemon needs, touching no hardware."""
    cfg, path = load_daemon_config(config)
    if bus is not None:
        cfg = _replace(cfg, bus=bus)
    if timing is not None:
        cfg = _replace(cfg, loop=_replace(cfg.loop, timing=timing))
    robot = load_robot_model(path.parent / cfg.robot)
    return Prepared(cfg, path, robot.counts_per_rev)


def _replace(obj, **changes):
    return dataclasses.replace(obj, **changes)


def apply_realtime(cfg: DaemonConfig) -> list[str]:
    """daemon.toml's [realtime] for the calling thread (daemon.runtime.realtime.apply)."""
    return realtime.apply(cfg.realtime)


def run_daemon(prep: Prepared, stop: threading.Event | None = None, spine_ready=None,
               local: LocalRobot | None = None) -> int:
    """Run until stopped; returns the exit code (0 on a requested stop). `local`: a simulated
    robot answering on the control thread (see RobotInterface), as `standup run` uses."""
    cfg = prep.cfg
    stop = stop or threading.Event()
    notifier = Notifier()
    bus = open_bus(cfg.bus)
    deadline = (cfg.loop.lockstep_deadline if cfg.loop.timing == "lockstep"
                else cfg.loop.sensor_deadline_us * 1e-6)
    pl = cfg.plausibility
    iface = RobotInterface(bus, InterfaceConfig(counts_per_rev=prep.counts_per_rev, dt=cfg.loop.dt, deadline=deadline,
                                                max_joint_speed=math.radians(pl.max_joint_speed_deg_s),
                                                max_pitch_rate=math.radians(pl.max_pitch_rate_deg_s),
                                                max_counter_delta=pl.max_counter_delta,
                                                straggle=0.02 if cfg.loop.timing == "lockstep" else None),
                           local=local, stop=stop)
    spine = Spine(cfg, iface, prep.counts_per_rev, notifier)
    in_main = threading.current_thread() is threading.main_thread()
    previous = {}

    def on_stop(signum, _frame):
        spine.stop_reason = f"signal {signal.Signals(signum).name}"
        stop.set()

    def on_hup(_signum, _frame):
        threading.Thread(target=reload, args=(spine, prep.path), daemon=True).start()

    if in_main:
        for sig in (signal.SIGTERM, signal.SIGINT):
            previous[sig] = signal.signal(sig, on_stop)
        previous[signal.SIGHUP] = signal.signal(signal.SIGHUP, on_hup)
    apply_realtime(cfg)
    if not spine.clock.lockstep and realtime.is_fifo():
        # Under SCHED_FIFO a loop spinning most of the period meets the kernel's RT throttling
        # (95 % of each second by default), which stalls it for the rest: at most half spins.
        high = spine.clock.margin.high
        if spine.clock.cap_spin(0.5 * cfg.loop.dt) < high:
            log.warning("SCHED_FIFO: spin margin capped at %.0f us (spin_max_us %g), half the period",
                        spine.clock.margin.high * 1e6, cfg.loop.spin_max_us)
    if cfg.realtime.gc_freeze:
        gc.collect()
        gc.freeze()          # start-up objects leave the collector's view: no 18 ms pauses
    if spine_ready is not None:
        spine_ready(spine)
    try:
        spine.run(stop)
        code = 0
    except Exception as e:
        log.error("daemon stopped: %s", e)
        code = 1
    finally:
        iface.close()
        notifier.close()
        for sig, h in previous.items():
            signal.signal(sig, h)
    return code


def reload(spine: Spine, path: Path) -> bool:
    """SIGHUP: re-read the config; apply [safety] and [controller] between two ticks. A changed
    [controller] table switches to the controller it configures (`initial`, its gains and
    posture) at once; an unchanged one leaves the running controller alone."""
    try:
        new, _ = load_daemon_config(path)
    except ConfigError as e:
        log.error("reload refused, keeping the running settings: %s", e)
        return False

    def apply() -> str:
        changed = new.controller != spine.cfg.controller
        spine.cfg = _replace(spine.cfg, safety=new.safety, controller=new.controller)
        estop = spine.safety.estop_latched
        spine.safety = Safety(new.safety)
        spine.safety.estop_latched = estop
        if changed:
            spine.switch(initial_controller(spine.cfg))
        return "reloaded"

    spine.submit(apply).result(timeout=5.0)
    log.info("reloaded [safety] and [controller] from %s", path)
    return True
