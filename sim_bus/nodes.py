"""The simulated robot's CAN nodes: hip and knee encoders, inclinometer, motor driver.

`SimNodes` sits on a bus in place of the real robot and speaks config/robot.dbc (see
drivers/PROTOCOL.md). On each SYNC the sensor nodes sample the `SimRobot` and answer with frames
carrying that SYNC's counter; the motor driver checks each TORQUE_CMD as the real one would and
applies the latest valid one, zeroing torque when valid commands stop for `watchdog_timeout`.

Timing modes:
- lockstep: one physics step per SYNC received (the step comes first, then the sample), as fast
  as the controller sends SYNC; deterministic. On the controller's own thread, `advance()`
  does the step and the sample just before the SYNC goes out, `pump()` answers it.
- realtime: physics at 1 kHz on the simulator's own clock (sleep to 150 us before each absolute
  deadline, then spin); SYNC from the controller is answered with the latest state, or with
  `send_sync` the simulator sends SYNC itself (no controller on the bus).

Timeouts count physics steps, so both modes behave alike. `SimNodes.start()` runs the nodes in
a thread; `run_sim` runs them as the body of a process, stopping on SIGINT/SIGTERM. The test-rig
methods (`reset`, `set_params`, `pause`, `resume`, `truth`) are outside the robot's protocol.
"""

from __future__ import annotations

import collections
import dataclasses
import gc
import math
import signal
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from standup.config.loader import bounded, choice
from standup.drivers.bus import BusConfig, BusPort, open_bus
from standup.drivers.protocol import (
    DEG,
    HEARTBEAT_IDS,
    SYNC_MODULO,
    BadFrame,
    CounterCheck,
    CounterSource,
    DriverFault,
    DriverStatusFrame,
    EncoderFrame,
    FrameFault,
    FrameId,
    Heartbeat,
    InclinometerFrame,
    NmtState,
    Node,
    Protocol,
    Sync,
)
from standup.sim_bus.config import RobotConfig, load_robot_config
from standup.sim_bus.faults import DeviceFaults, FaultInjector, FaultKind
from standup.sim_bus.robot import GroundTruth, SimRobot
from standup.sim_bus.sensors import SensorSample

RATE_LIMIT = 1000.0 * DEG   # rad/s, the inclinometer's rate range (INCLINOMETER.PitchRate)
SPIN = 150e-6     # s before a deadline to stop sleeping and spin (sleep alone is ~100 us late)


@dataclass(frozen=True)
class NodesConfig:
    """The simulated nodes. Keys as in the `[nodes]` table of the simulator's config.

    timing: "lockstep" or "realtime". send_sync: realtime only, the simulator sends SYNC itself.
    watchdog_timeout: s without a valid command before the driver zeroes torque.
    heartbeat_period: s between each node's heartbeats. status_period: SYNCs between driver
    status frames. temperature: degC the driver reports. faults: per device, from config.
    sensor_latency_ticks: the sensor frames answering a SYNC carry what the sensors measured
    this many ticks (periods) earlier. command_latency_ticks: a torque command reaches the
    motors this many ticks after it arrives. Both model the conversion and transport delays of
    a real robot's electronics (0: none), and change neither the frames' timing nor their
    counters, so the controller's checks see a healthy bus. command_drop: the probability that
    a torque command is lost on its way to the driver (a lossy bus; the controller's counter
    still advanced, as for a frame lost on the wire).
    """

    timing: str = choice("lockstep", "realtime", default="lockstep")
    send_sync: bool = False
    watchdog_timeout: float = bounded(0.001, 10.0, default=0.02)
    heartbeat_period: float = bounded(0.01, 60.0, default=1.0)
    status_period: int = bounded(1, 1000, default=10)
    temperature: float = bounded(-40.0, 215.0, default=30.0)
    seed: int = 0
    sensor_latency_ticks: int = bounded(0, 100, default=0)
    command_latency_ticks: int = bounded(0, 100, default=0)
    command_drop: float = bounded(0.0, 1.0, default=0.0)
    faults: dict[str, DeviceFaults] = field(default_factory=dict)


@dataclass(frozen=True)
class SimConfig:
    """What `run_sim` needs: the robot (None: the bundled config/robot.toml), the nodes, the
    test-rig channel (None: no Zenoh channel), and the physics engine ("builtin" or "mujoco",
    with MuJoCo's own settings: `sim_bus.mujoco_physics.MujocoConfig`, None: its defaults), and
    sim.toml's [realtime] (daemon.runtime.realtime.RealtimeConfig; `standup sim` applies it in its own
    process; its gc_freeze is honoured here, None: freeze)."""

    robot: RobotConfig | None = None
    nodes: NodesConfig = NodesConfig()
    rig: Any = None        # standup.sim_bus.rig.RigConfig
    physics: str = "builtin"
    mujoco: Any = None
    realtime: Any = None

    def make_robot(self) -> SimRobot:
        """The simulated robot this config describes, on its engine, seeded by the nodes' seed."""
        cfg = self.robot if self.robot is not None else load_robot_config()
        return SimRobot(cfg, seed=self.nodes.seed, engine=self.physics, mujoco=self.mujoco)


@dataclass
class NodeStats:
    """What the simulated nodes did: counts since start."""

    syncs: int = 0
    steps: int = 0
    frames_sent: int = 0
    commands_accepted: int = 0
    commands_lost: int = 0         # dropped on the way by `command_drop`
    commands_rejected: dict[str, int] = field(default_factory=dict)   # by FrameFault value
    watchdog_trips: int = 0        # times the watchdog zeroed torque
    send_errors: int = 0


@dataclass(slots=True)
class _Prepared:
    """What `advance` readied for the SYNC it expects: its counter, the sample, and the frames
    answering it with the counter state from before they were built (None: none prepared)."""

    sc: int
    sample: SensorSample
    frames: list[can.Message] | None
    counters: tuple[tuple[int, ...], bool] | None


class SimNodes:
    """The robot's four CAN nodes on `port`, driving `robot`. Thread-safe rig methods."""

    def __init__(self, robot: SimRobot, port: BusPort | can.BusABC,
                 config: NodesConfig = NodesConfig(), protocol: Protocol | None = None) -> None:
        self.robot = robot
        self.config = config
        self.protocol = protocol or Protocol()
        own = {FrameId.HIP_ENCODER, FrameId.KNEE_ENCODER, FrameId.INCLINOMETER,
               FrameId.DRIVER_STATUS, *(fid for n, fid in HEARTBEAT_IDS.items()
                                        if n is not Node.CONTROLLER)}
        if config.send_sync:
            own.add(FrameId.SYNC)
        self.port = port if isinstance(port, BusPort) else BusPort(port, own)
        self.faults = FaultInjector(config.faults, config.seed)
        self._cmd_rng = np.random.default_rng([config.seed, 0xC0DE])   # command_drop's
        self.stats = NodeStats()
        self.dt = robot.dt
        self.counts_per_rev = robot.cfg.sensors.encoder.counts_per_rev
        self.torque_limit = robot.cfg.torque_limit
        self._watchdog_ticks = max(1, round(config.watchdog_timeout / self.dt))
        self._hb_ticks = max(1, round(config.heartbeat_period / self.dt))
        self._lock = threading.RLock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._paused = False
        self._counters = {name: CounterSource() for name in
                          ("hip_encoder", "knee_encoder", "inclinometer", "motor_driver")}
        self._hb_counters = {n: CounterSource() for n in HEARTBEAT_IDS if n is not Node.CONTROLLER}
        self._all_counters = (*self._counters.values(), *self._hb_counters.values())
        self._cmd_check = CounterCheck()
        self._delayed: list[tuple[int, can.Message]] = []
        self._ahead: _Prepared | None = None       # by advance(), for the next SYNC
        self._sync_data = tuple(self.protocol.encode_data(Sync(sc))[1] for sc in range(SYNC_MODULO))
        self._own_sync = 0
        # Latency lines: the newest entry is pushed on the right, the one due leaves the left.
        self._samples: collections.deque = collections.deque(maxlen=config.sensor_latency_ticks + 1)
        self._taus: collections.deque = collections.deque(maxlen=config.command_latency_ticks + 1)
        self._reset_driver()

    # --- the protocol --------------------------------------------------------------------------

    def handle(self, msg: can.Message) -> None:
        """React to one received frame (SYNC, TORQUE_CMD; others are ignored)."""
        fid = msg.arbitration_id
        with self._lock:
            if fid == FrameId.SYNC:
                ahead = self._ahead
                if ahead is not None and msg.data == self._sync_data[ahead.sc]:
                    sc = ahead.sc   # the SYNC expected, byte for byte (so its CRC is good)
                else:
                    try:
                        sc = self.protocol.decode_data(fid, msg.data).sync_counter
                    except BadFrame:
                        return      # a bad SYNC is not answered; the controller sees the silence
                self._answer_sync(sc)
            elif fid == FrameId.TORQUE_CMD:
                self._command(msg.data)

    def _physics_step(self) -> None:
        self._ticks_since_cmd += 1
        if self._had_command and self._ticks_since_cmd > self._watchdog_ticks and not self._watchdog:
            self._watchdog = True
            self.stats.watchdog_trips += 1
        hw_fault = self.faults.take("motor_driver", FaultKind.DRIVER_FAULT)
        self._faults = (DriverFault.WATCHDOG if self._watchdog else DriverFault.NONE) | \
                       (DriverFault.HARDWARE if hw_fault else DriverFault.NONE)
        # The command (torque and enable) goes through the latency line; a fault cuts the
        # output at once, as a driver's own protection does.
        tau, enabled = self._tau, self._enabled
        if self._taus.maxlen > 1:
            self._taus.append((tau, enabled))
            tau, enabled = self._taus[0]
        if self._faults or not enabled:
            tau = (0.0, 0.0)
        lim = self.torque_limit
        self._applied = (max(-lim, min(lim, tau[0])), max(-lim, min(lim, tau[1])))
        if not self._paused:
            self.robot.step(*self._applied)
            self.stats.steps += 1

    def _answer_sync(self, sc: int) -> None:
        """SYNC `sc` arrived: send the frames answering it. `advance` may have prepared them
        for the SYNC it expected; for any other SYNC (one was lost, the controller restarted)
        the counters those frames took are handed back and the frames are built afresh, so
        the controller sees what it would have seen had nothing been prepared."""
        ahead, self._ahead = self._ahead, None
        self.stats.syncs += 1
        self._sync_seen = sc
        if ahead is not None and ahead.frames is not None and ahead.sc == sc:
            msgs = ahead.frames
        else:
            if ahead is None:
                if self.config.timing == "lockstep":
                    self._physics_step()
                s = self._measure()
            else:
                s = ahead.sample
                if ahead.frames is not None:
                    self._restore(ahead.counters)
            msgs = self._frames(sc, s, self.stats.syncs)
        for m in msgs:
            self._send(m)

    def _counter_state(self) -> tuple[tuple[int, ...], bool]:
        """What building a tick's frames changes, when no fault applies: the rolling counters
        and the driver's "command rejected" flag."""
        return tuple(c.value for c in self._all_counters), self._rejected

    def _restore(self, state: tuple[tuple[int, ...], bool]) -> None:
        values, self._rejected = state
        for c, v in zip(self._all_counters, values):
            c.value = v

    def _measure(self) -> SensorSample:
        """What the sensors report now: this tick's sample, or an older one through the
        sensor latency line."""
        s = self.robot.sample_sensors()
        if self._samples.maxlen > 1:
            self._samples.append(s)
            s = self._samples[0]
        return s

    def _frames(self, sc: int, s: SensorSample, tick: int) -> list[can.Message]:
        """The frames answering SYNC `sc`, the nodes' `tick`-th: frames held back (delay
        fault) now due, the three sensor frames of sample `s`, every status_period-th SYNC
        the driver's status, and the heartbeats when due. Rolling counters advance and
        faults are drawn here."""
        out: list[can.Message] = []
        if self._delayed:
            out += [m for t, m in self._delayed if t <= tick]
            self._delayed = [(t, m) for t, m in self._delayed if t > tick]
        counters = self._counters
        self._emit("hip_encoder", EncoderFrame(Node.HIP_ENCODER, s.hip_counts, sc,
                                               counters["hip_encoder"].next()), tick, out)
        self._emit("knee_encoder", EncoderFrame(Node.KNEE_ENCODER, s.knee_counts, sc,
                                                counters["knee_encoder"].next()), tick, out)
        # A real inclinometer reports pitch wrapped to +-180 deg and saturates its rate sensor.
        pitch = (s.pitch + math.pi) % (2.0 * math.pi) - math.pi
        rate = max(-RATE_LIMIT, min(RATE_LIMIT, s.pitch_rate))
        self._emit("inclinometer", InclinometerFrame(pitch, rate, sc, counters["inclinometer"].next(),
                                                     rate_saturated=rate != s.pitch_rate), tick, out)
        if sc % self.config.status_period == 0:
            status = DriverStatusFrame(self._applied[0], self._applied[1], self.config.temperature,
                                       self._faults, self._enabled and not self._faults,
                                       self._rejected, counters["motor_driver"].next())
            self._rejected = False
            self._emit("motor_driver", status, tick, out)
        if tick % self._hb_ticks == 1 or self._hb_ticks == 1:
            p = self.protocol
            for node, src in self._hb_counters.items():
                out.append(p.encode(Heartbeat(node, NmtState.OPERATIONAL, src.next())))
        return out

    def _emit(self, device: str, frame: Any, tick: int, out: list[can.Message]) -> None:
        f = self.faults
        if f.passes(device, frame):
            out.append(self.protocol.encode(frame))
            return
        if isinstance(frame, (EncoderFrame, InclinometerFrame)):
            frame = f.before_encode(device, frame, self._counters[device], self.counts_per_rev)
        msg = f.after_encode(device, self.protocol.encode(frame))
        delay, msgs = f.transport(device, msg)
        if delay:
            self._delayed.extend((tick + delay, m) for m in msgs)
        else:
            out += msgs

    def _command(self, data: bytes | bytearray) -> None:
        if self.config.command_drop and self._cmd_rng.random() < self.config.command_drop:
            self.stats.commands_lost += 1
            return
        try:
            cmd = self.protocol.decode_data(FrameId.TORQUE_CMD, data)
        except BadFrame as e:
            self._cmd_check.refused(e)
            self._reject(e.fault.value)
            return
        fault = self._cmd_check.check(cmd.rolling_counter)
        if fault is None and cmd.sync_counter != self._sync_seen:
            fault = FrameFault.STALE
        if fault is not None:
            self._reject(fault.value)
            return
        self.stats.commands_accepted += 1
        self._had_command = True
        self._ticks_since_cmd = 0
        self._watchdog = False
        self._enabled = cmd.enable
        self._tau = (0.0 if math.isnan(cmd.hip_torque) else cmd.hip_torque,
                     0.0 if math.isnan(cmd.knee_torque) else cmd.knee_torque)

    def _reject(self, kind: str) -> None:
        rejected = self.stats.commands_rejected
        rejected[kind] = rejected.get(kind, 0) + 1
        self._rejected = True

    def _send(self, msg: can.Message) -> None:
        try:
            self.port.send(msg)
            self.stats.frames_sent += 1
        except (can.CanError, OSError):
            self.stats.send_errors += 1

    def _reset_driver(self) -> None:
        self._tau = (0.0, 0.0)
        self._applied = (0.0, 0.0)
        self._enabled = False
        self._had_command = False
        self._ticks_since_cmd = 0
        self._watchdog = False
        self._faults = DriverFault.NONE
        self._rejected = False
        self._sync_seen = -1
        self._ahead = None
        self._samples.clear()
        self._taus.clear()

    # --- running -------------------------------------------------------------------------------

    def advance(self) -> int:
        """On the controller's thread, just before it sends SYNC (RobotInterface(local=nodes)):
        handle the frames waiting (the last command), then, in lockstep, step the physics,
        sample the sensors and, when no fault can apply, build the frames answering the SYNC
        expected next, which is then answered with sends alone. Returns the frames handled.
        Commands, steps, samples, counters and fault draws come in the order of `handle` doing
        it all at SYNC (tests/sim_bus/test_local_robot.py); only the robot's motion and the frames'
        encoding leave the SYNC-to-command time. Two exceptions: a fault injected or a rig
        call made from another thread between this and the SYNC takes effect one tick later
        (`reset` excepted: it drops what was prepared and hands its counters back),
        and the step of a SYNC that never arrives is taken before it rather than at the next
        SYNC (which then takes none)."""
        n = self.pump()
        if self.config.timing == "lockstep":
            with self._lock:
                if self._ahead is None and self._sync_seen >= 0:
                    self._physics_step()
                    s = self._measure()
                    sc = (self._sync_seen + 1) % SYNC_MODULO
                    frames, counters = None, None
                    # Frames are prepared only when no fault can apply and nothing is held
                    # back: fault draws then happen at the SYNC, as they would without this.
                    if not self._delayed and self.faults.all_quiet():
                        counters = self._counter_state()
                        frames = self._frames(sc, s, self.stats.syncs + 1)
                    self._ahead = _Prepared(sc, s, frames, counters)
        return n

    def pump(self) -> int:
        """Handle every frame already waiting on the bus, without blocking; returns how many.
        With RobotInterface(local=nodes) the robot answers on the controller's own thread
        (lockstep, one process)."""
        n = 0
        while True:
            msg = self.port.recv(0.0)
            if msg is None:
                return n
            self.handle(msg)
            n += 1

    def run(self, stop: threading.Event) -> None:
        """Serve the bus until `stop` is set."""
        if self.config.timing == "lockstep":
            while not stop.is_set():
                msg = self.port.recv(0.05)
                if msg is not None:
                    self.handle(msg)
            return
        next_t = time.perf_counter() + self.dt
        while not stop.is_set():
            while True:                        # frames until the next deadline, then spin
                remaining = next_t - time.perf_counter()
                if remaining <= 0:
                    break
                msg = self.port.recv(remaining - SPIN if remaining > SPIN else 0.0)
                if msg is not None:
                    self.handle(msg)
                elif remaining <= SPIN:
                    while time.perf_counter() < next_t:
                        pass
            next_t += self.dt
            with self._lock:
                self._physics_step()
                if self.config.send_sync:
                    sc = self._own_sync
                    self._own_sync = (sc + 1) % SYNC_MODULO
                    self._send(self.protocol.encode(Sync(sc)))
                    self._answer_sync(sc)

    def start(self) -> SimNodes:
        """Serve the bus in a daemon thread (stop with `stop()`)."""
        self._stop.clear()
        self._thread = threading.Thread(target=self.run, args=(self._stop,), name="sim-nodes",
                                        daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread started by `start()` and wait for it."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None

    # --- the test rig (outside the robot's protocol) -------------------------------------------

    def reset(self) -> None:
        """Robot back to lying, settled; driver back to power-on (no command, output off)."""
        with self._lock:
            # The frames advance() prepared for the next SYNC are dropped (that SYNC is answered
            # afresh, from the robot put back): their counters go back, as _answer_sync hands
            # them back for an unexpected SYNC. Kept, every stream skipped a frame at each reset:
            # a loss the controller counted on top of the jump, as no real robot moved by hand has.
            ahead = self._ahead
            if ahead is not None and ahead.counters is not None:
                self._restore(ahead.counters)
            self.robot.reset()
            self._reset_driver()
            self._cmd_check.reset()
            self._delayed.clear()

    def set_params(self, **changes: Any) -> None:
        """Change the robot's physical parameters (SimRobot.set_params)."""
        with self._lock:
            self.robot.set_params(**changes)     # from the next step on

    def pause(self) -> None:
        """Freeze the physics; the nodes keep answering SYNC with the frozen state."""
        with self._lock:
            self._paused = True

    def resume(self) -> None:
        """Let the physics run again."""
        with self._lock:
            self._paused = False

    @property
    def paused(self) -> bool:
        """Whether the physics is frozen."""
        return self._paused

    def truth(self) -> GroundTruth:
        """The simulator's ground truth now."""
        with self._lock:
            return self.robot.truth()

    @property
    def applied_torque(self) -> tuple[float, float]:
        """Torques (N m) the driver is applying now (hip, knee)."""
        return self._applied


def stats_dict(nodes: SimNodes) -> dict[str, Any]:
    """Node counts and applied-fault counts as plain data (for JSON and for a parent process)."""
    d = dataclasses.asdict(nodes.stats)
    d["faults"] = nodes.faults.snapshot()
    return d


def run_sim(config: SimConfig, bus_config: BusConfig,
            stop_event: threading.Event | None = None) -> dict[str, Any]:
    """Run the simulated robot on the bus `bus_config` until `stop_event` is set or the process
    gets SIGINT/SIGTERM; return the final counts (`stats_dict`)."""
    stop = stop_event or threading.Event()
    robot = config.make_robot()
    bus = open_bus(bus_config)
    nodes = SimNodes(robot, bus, config.nodes)
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, lambda *_: stop.set())
    if threading.current_thread() is threading.main_thread() and getattr(config.realtime, "gc_freeze", True):
        # In a process of its own (`standup sim`), as the daemon does: the start-up's objects
        # leave the collector's view, so its full collections do not pause the robot's answers
        # (a real robot's nodes have no collector).
        gc.collect()
        gc.freeze()
    rig = None
    try:
        if config.rig is not None:
            from standup.sim_bus.rig import RigServer
            rig = RigServer(nodes, config.rig)
        nodes.run(stop)
    finally:
        if rig is not None:
            rig.close()
        nodes.port.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return stats_dict(nodes)
