"""The robot's devices as the controller sees them, and the per-tick hardware interface.

Encoder, Inclinometer and MotorDriver turn received frames into typed readings (SI units) and
commands into frames. Each checks every frame it receives, in this order: length and CRC,
staleness (answers another SYNC than this tick's), conflict (a second, different frame for a
SYNC whose frame was already accepted: a second node on the id, or spoofing), value range (DBC
range, then the device's physical range) and plausibility (a value the robot cannot have
reached since the last accepted one: a joint faster than `max_joint_speed`, a pitch rate above
`max_pitch_rate`; such a jump is believed only when the next frame confirms it), then the
rolling counter (protocol.CounterCheck: it must continue the stream,
lost frames within a window allowed; a frame confirming a jump must continue the counter of
the frame it confirms). A frame failing a check is dropped and counted in the
device's `DeviceStats` and moves no counter; only accepted frames change a reading. So one
frame passing its CRC by chance changes nothing unless its counter continues the stream and
its value is plausible, and the motor driver's fault bits are believed once two status frames
in a row report them.

`RobotInterface` runs one tick: SYNC out, that tick's sensor frames in (until all arrived or the
deadline passed), one `Readings` back; `send_command` sends the torque frame answering it. It
states facts and counts; what to do about a missing or faulted device is the caller's policy.
"""

from __future__ import annotations

import collections
import math
import threading
import time
from copy import copy
from dataclasses import asdict, dataclass
from typing import Protocol as TypingProtocol

import can

from standup.drivers.bus import BusPort
from standup.drivers.protocol import (
    COUNTER_MODULO,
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
    TorqueCommand,
)

TWO_PI = 2.0 * math.pi
#: Ticks within which a second bus conflict is taken as evidence (RobotInterface.tick).
CONFLICT_WINDOW = 100
#: s: a tick's wait for frames longer than this looks at the stop event this often (lockstep).
STOP_POLL = 0.05


@dataclass
class DeviceStats:
    """What one device's frames have shown since start (counts of frames or ticks)."""

    received: int = 0        # frames with this device's id
    accepted: int = 0
    length: int = 0          # dropped: DLC not the DBC's
    crc: int = 0             # dropped: CRC-8 mismatch
    counter_jump: int = 0    # dropped: rolling counter jumped past the window
    counter_repeat: int = 0  # dropped: rolling counter repeated (duplicate)
    out_of_range: int = 0    # dropped: a value outside its range
    implausible: int = 0     # dropped: a value the robot cannot have reached since the last one
    conflict: int = 0        # dropped: a second, different frame for one SYNC
    stale: int = 0           # dropped: answers another SYNC
    lost: int = 0            # frames the rolling counters say never arrived (not dropped here)
    missing: int = 0         # ticks that ended without an accepted frame from this device
    error_flag: int = 0      # accepted frames whose own error or fault bits were set
    max_unchanged: int = 0   # longest run of accepted frames carrying an identical value

    @property
    def dropped(self) -> int:
        """Frames dropped by any check."""
        return (self.length + self.crc + self.counter_jump + self.counter_repeat
                + self.out_of_range + self.implausible + self.conflict + self.stale)

    def count(self, fault: FrameFault) -> None:
        """Count one frame dropped for `fault`."""
        setattr(self, fault.value, getattr(self, fault.value) + 1)


@dataclass(slots=True)
class JointReading:
    """One joint's angle at this tick. angle: rad (NaN before the first accepted frame)."""

    angle: float
    counts: int
    valid: bool        # a frame answering this tick's SYNC was accepted
    age: int           # ticks since the SYNC of the last accepted frame (0 when valid)
    error: bool        # the encoder's own error bit on the last accepted frame
    warning: bool
    unchanged: int     # consecutive accepted frames with the same counts, this one included
    refused: str | None = None   # not valid: why the last frame since the last accepted one was
                                 # dropped (a FrameFault value), None if none came


@dataclass(slots=True)
class PitchReading:
    """Link3 pitch from the vertical (rad) and pitch rate (rad/s) at this tick."""

    pitch: float
    pitch_rate: float
    valid: bool
    age: int
    error: bool
    rate_saturated: bool
    unchanged: int
    refused: str | None = None   # as JointReading's


@dataclass(slots=True)
class DriverReading:
    """The motor driver's last status: measured torques (N m), temperature (degC), faults."""

    hip_torque: float
    knee_torque: float
    temperature: float
    faults: DriverFault
    output_enabled: bool
    command_rejected: bool
    valid: bool        # a status arrived within the last two status periods
    age: int           # ticks since that status arrived


@dataclass(slots=True)
class Readings:
    """Everything one tick gathered. t = k * dt (s); latency: SYNC sent to last sensor frame (s)."""

    k: int
    t: float
    sync_counter: int
    hip: JointReading
    knee: JointReading
    pitch: PitchReading
    driver: DriverReading
    latency: float     # NaN when a sensor frame did not arrive by the deadline
    conflict: str | None = None   # a second, different frame for one SYNC this tick, and another
                                  # such tick within CONFLICT_WINDOW: what was seen

    @property
    def complete(self) -> bool:
        """All three sensors answered this tick's SYNC."""
        return self.hip.valid and self.knee.valid and self.pitch.valid


class _Device:
    """Common checks: counter, staleness, plausibility, counting. Subclasses decode values and
    check ranges (`_check`), and say which values the robot can reach (`_value`, `_reachable`)."""

    name = "device"

    def __init__(self, protocol: Protocol, frame_id: int, max_counter_delta: int = 3) -> None:
        self.protocol = protocol
        self.frame_id = frame_id
        self.stats = DeviceStats()
        self._counter = CounterCheck(max_counter_delta)
        self._decode = protocol.decoder(frame_id)
        self.last_k = -1            # tick of the last accepted frame
        self.fresh_k = -1           # tick whose SYNC the last accepted frame answered
        self.conflict_k = -1        # tick of the last conflict seen
        self._seen_k = -1           # tick of the first intact frame answering its SYNC ...
        self._seen = b""            # ... and its bytes
        self._unchanged = 0         # run of accepted frames with an identical value
        self._odd: tuple[int, object, int] | None = None   # (tick, value, rolling counter) of an
                                                         # unconfirmed jump
        self.refused: str | None = None  # why the last frame since the last accepted one was dropped

    def receive(self, data: bytes | bytearray, sync_counter: int, k: int) -> bool:
        """Check one frame of this device received during tick `k` (SYNC `sync_counter`);
        True when accepted."""
        st = self.stats
        st.received += 1
        try:
            frame = self._decode(data)
        except BadFrame as e:
            self._counter.refused(e)
            st.count(e.fault)
            self.refused = e.fault.value
            return False
        raw = bytes(data)
        age = (sync_counter - getattr(frame, "sync_counter", sync_counter)) % SYNC_MODULO
        if age:
            # late: it answered an earlier SYNC, so it still moves the stream on if it continues
            # it (a robot stalled for a few ticks then costs those ticks, not a jump more); one
            # answering a SYNC not sent yet is nobody's and moves nothing
            if age < SYNC_MODULO // 2:
                self._counter.check(frame.rolling_counter)
            fault: FrameFault | None = FrameFault.STALE
        elif self._seen_k == k:
            # a frame for this SYNC came already (believed or not): an identical copy is a
            # duplicate, a different one a conflict, whichever of the two is the robot's
            if raw == self._seen:
                fault = FrameFault.COUNTER_REPEAT
            else:
                fault = FrameFault.CONFLICT
                self.conflict_k = k
        else:
            self._seen_k, self._seen = k, raw
            fault = self._check(frame, k)
            if fault is None:
                lost = self._counter.lost
                fault = self._continues(frame, k)
                st.lost += self._counter.lost - lost
        if fault is not None:
            st.count(fault)
            self.refused = fault.value
            return False
        st.accepted += 1
        self.refused = None
        self._accept(frame)
        self.last_k = k
        self.fresh_k = k
        return True

    def _check(self, frame: object, k: int) -> FrameFault | None:
        """The device's own range checks of a frame arriving in tick k."""
        return None

    def _continues(self, frame: object, k: int) -> FrameFault | None:
        """Plausibility, then the rolling counter, of a frame passing `_check` in tick k.

        A value the robot cannot have reached since the last accepted one (a re-referenced
        encoder, a robot moved by hand) is a jump: believed only once the next frame confirms
        it, a single odd frame never is. The odd frame moves no counter, yet it did arrive: a
        next frame continuing its counter is checked as the stream's continuation through it
        (CounterCheck.check_after), not as one frame after the last believed. Checked against
        the stream alone, the odd frame used up a place of the loss window, and two frames lost
        after a jump put the confirming one past it; refused for its counter, that frame was
        also forgotten as the jump's confirmation, so the frame after it was odd again. A
        robot moved by hand on a bus losing 1 % of the frames went stale (odd, two lost,
        refused, odd again: 5 ticks) about once in 10,000 sensor moves. What is accepted is
        still either reachable from the last accepted value or confirmed by the frame before
        it, so neither one odd frame nor one passing its CRC by chance moves a reading."""
        value, rc = self._value(frame), frame.rolling_counter   # type: ignore[attr-defined]
        counter = self._counter
        odd, self._odd = self._odd, None
        plausible = self.last_k < 0 or self._reachable(value, self._held(), k - self.last_k)
        confirms = odd is not None and self._reachable(value, odd[1], k - odd[0])
        if not (plausible or confirms):
            self._odd = (k, value, rc)
            return FrameFault.IMPLAUSIBLE
        if odd is not None and counter.continues(odd[2], rc):
            return counter.check_after(odd[2], rc)
        if plausible:
            return counter.check(rc)
        # the jump's value again, its counter not continuing the odd frame's: refused (the
        # stream resynchronises on it), and it is the jump the next frame may confirm
        self._odd = (k, value, rc)
        return counter.check_after(odd[2], rc)        # type: ignore[index]

    def _value(self, frame: object) -> object:
        """The value `_reachable` compares (None: the device has no plausibility check)."""
        return None

    def _held(self) -> object:
        """The value of the last accepted frame, as `_value` gives it."""
        return None

    def _reachable(self, value: object, since: object, ticks: int) -> bool:
        """Whether the robot can reach `value` from `since` in `ticks` ticks."""
        return True

    def _accept(self, frame: object) -> None:
        raise NotImplementedError

    def end_tick(self, k: int) -> None:
        """Count a tick that ended without an accepted frame."""
        if self.fresh_k != k:
            self.stats.missing += 1

    def _track_unchanged(self, same: bool) -> None:
        run = self._unchanged = self._unchanged + 1 if same else 1
        if run > self.stats.max_unchanged:
            self.stats.max_unchanged = run


class Encoder(_Device):
    """A joint encoder: multi-turn counts -> angle in rad.

    counts_per_rev: counts per joint revolution. max_abs_angle: rad; a count beyond it is
    physically impossible for this joint and is dropped as out of range. max_speed: rad/s; an
    angle further from the last accepted one than the joint can move since (plus two counts)
    is dropped as implausible. dt: s per tick.
    """

    def __init__(self, protocol: Protocol, node: Node, counts_per_rev: int,
                 max_abs_angle: float = math.pi, max_speed: float = 40.0, dt: float = 0.001,
                 max_counter_delta: int = 3) -> None:
        frame_id = FrameId.HIP_ENCODER if node is Node.HIP_ENCODER else FrameId.KNEE_ENCODER
        if node not in (Node.HIP_ENCODER, Node.KNEE_ENCODER):
            raise ValueError(f"not an encoder node: {node!r}")
        if counts_per_rev <= 0:
            raise ValueError(f"counts_per_rev: expected a positive count, got {counts_per_rev}")
        super().__init__(protocol, frame_id, max_counter_delta)
        self.node = node
        self.name = "hip encoder" if node is Node.HIP_ENCODER else "knee encoder"
        self.max_step = max_speed * dt
        self.rad_per_count = TWO_PI / counts_per_rev
        self.max_counts = int(max_abs_angle / self.rad_per_count)
        self.counts = 0
        self.angle = math.nan
        self.error = False
        self.warning = False

    def _check(self, frame: EncoderFrame, k: int) -> FrameFault | None:  # type: ignore[override]
        if abs(frame.position_counts) > self.max_counts:
            return FrameFault.OUT_OF_RANGE
        return None

    def _value(self, frame: EncoderFrame) -> int:  # type: ignore[override]
        return frame.position_counts

    def _held(self) -> int:
        return self.counts

    def _reachable(self, counts: int, since: int, ticks: int) -> bool:  # type: ignore[override]
        return abs(counts - since) * self.rad_per_count <= self.max_step * max(1, ticks) + 2.0 * self.rad_per_count

    def _accept(self, frame: EncoderFrame) -> None:  # type: ignore[override]
        self._track_unchanged(self.last_k >= 0 and frame.position_counts == self.counts)
        self.counts = frame.position_counts
        self.angle = frame.position_counts * self.rad_per_count
        self.error, self.warning = frame.error, frame.warning
        if frame.error:
            self.stats.error_flag += 1

    def reading(self, k: int) -> JointReading:
        """The joint at the end of tick `k`."""
        valid = self.fresh_k == k
        age = k - self.last_k if self.last_k >= 0 else k + 1
        return JointReading(self.angle, self.counts, valid, 0 if valid else age, self.error,
                            self.warning, self._unchanged, None if valid else self.refused)


class Inclinometer(_Device):
    """The inclinometer on link3: pitch (rad) and pitch rate (rad/s).

    max_rate: rad/s; a pitch rate above it, or a pitch further from the last accepted one than
    that rate allows since (plus `slack` rad for the sensor's noise), is dropped as implausible.
    """

    name = "inclinometer"

    def __init__(self, protocol: Protocol, max_rate: float = 30.0, dt: float = 0.001,
                 slack: float = math.radians(2.0), max_counter_delta: int = 3) -> None:
        super().__init__(protocol, FrameId.INCLINOMETER, max_counter_delta)
        self.max_rate, self.dt, self.slack = max_rate, dt, slack
        self.pitch = math.nan
        self.pitch_rate = math.nan
        self.error = False
        self.rate_saturated = False

    def _check(self, frame: InclinometerFrame, k: int) -> FrameFault | None:  # type: ignore[override]
        if abs(frame.pitch_rate) > self.max_rate:
            return FrameFault.IMPLAUSIBLE
        return None

    def _value(self, frame: InclinometerFrame) -> float:  # type: ignore[override]
        return frame.pitch

    def _held(self) -> float:
        return self.pitch

    def _reachable(self, pitch: float, since: float, ticks: int) -> bool:  # type: ignore[override]
        return abs(pitch - since) <= self.max_rate * self.dt * max(1, ticks) + self.slack

    def _accept(self, frame: InclinometerFrame) -> None:  # type: ignore[override]
        same = frame.pitch == self.pitch and frame.pitch_rate == self.pitch_rate
        self._track_unchanged(same)
        self.pitch, self.pitch_rate = frame.pitch, frame.pitch_rate
        self.error, self.rate_saturated = frame.error, frame.rate_saturated
        if frame.error:
            self.stats.error_flag += 1

    def reading(self, k: int) -> PitchReading:
        """The pitch at the end of tick `k`."""
        valid = self.fresh_k == k
        age = k - self.last_k if self.last_k >= 0 else k + 1
        return PitchReading(self.pitch, self.pitch_rate, valid, 0 if valid else age, self.error,
                            self.rate_saturated, self._unchanged, None if valid else self.refused)


class MotorDriver(_Device):
    """The dual-axis motor driver: torque commands out, status in.

    status_period: ticks between two DRIVER_STATUS frames (every 10th SYNC). Its fault bits are
    believed (`DriverReading.faults`) once two accepted status frames in a row report faults, so
    no single frame, one passing its CRC by chance among them, trips the robot: a real fault is
    seen one status period later.
    """

    name = "motor driver"

    def __init__(self, protocol: Protocol, status_period: int = 10, max_counter_delta: int = 3) -> None:
        super().__init__(protocol, FrameId.DRIVER_STATUS, max_counter_delta)
        self.status_period = status_period
        self.confirmed = DriverFault.NONE     # faults of two status frames in a row
        self._tx_counter = CounterSource()
        self.status = DriverStatusFrame(math.nan, math.nan, math.nan, DriverFault.NONE,
                                        False, False)
        self.fault_reports = 0     # status frames with any fault bit set
        self.commands_sent = 0

    def command(self, tau_hip: float, tau_knee: float, enable: bool, sync_counter: int) -> can.Message:
        """The TORQUE_CMD frame for torques in N m (NaN: not commanded) answering `sync_counter`."""
        self.commands_sent += 1
        return self.protocol.encode(TorqueCommand(tau_hip, tau_knee, enable, sync_counter,
                                                  self._tx_counter.next()))

    @property
    def next_rolling_counter(self) -> int:
        """The rolling counter the next command will carry (for tests that forge frames)."""
        return (self._tx_counter.value + 1) % COUNTER_MODULO

    def _accept(self, frame: DriverStatusFrame) -> None:  # type: ignore[override]
        before = self.status.faults
        self.status = frame
        self.confirmed = frame.faults if (frame.faults and before) else DriverFault.NONE
        if frame.faults:
            self.fault_reports += 1
            self.stats.error_flag += 1

    def end_tick(self, k: int) -> None:
        """Missing is counted per status period, not per tick."""
        if k % self.status_period == self.status_period - 1 and k - self.last_k >= self.status_period:
            self.stats.missing += 1

    def reading(self, k: int) -> DriverReading:
        """The driver's last status as of tick `k`."""
        s = self.status
        age = k - self.last_k if self.last_k >= 0 else k + 1
        valid = self.last_k >= 0 and age < 2 * self.status_period
        return DriverReading(s.hip_torque, s.knee_torque, s.temperature, self.confirmed,
                             s.output_enabled, s.command_rejected, valid, age)


@dataclass
class HeartbeatState:
    """A node's last heartbeat: state, and the tick it arrived (-1: never)."""

    state: NmtState | None = None
    last_k: int = -1


@dataclass(frozen=True)
class InterfaceConfig:
    """How the controller runs the bus.

    counts_per_rev: encoder counts per joint revolution. dt: tick period, s. deadline: s after
    SYNC to wait for that tick's sensor frames. heartbeat_period: s between the controller's
    heartbeats. max_abs_joint_angle: rad beyond which an encoder count is impossible.
    status_period: ticks between motor-driver status frames. max_joint_speed, max_pitch_rate:
    rad/s, beyond which a reading is implausible. max_counter_delta: how far a rolling counter
    may advance and still continue its stream (frames lost between). straggle: s to wait for
    the rest of a tick's sensor frames once one has come (None: the whole deadline): a robot
    that answers its SYNC at once, as the simulated one in lockstep, sends them back to back,
    so a long lockstep deadline (a stalled robot process is waited for) does not make every
    lost frame cost the whole of it.
    """

    counts_per_rev: int
    dt: float = 0.001
    deadline: float = 0.0008
    heartbeat_period: float = 1.0
    max_abs_joint_angle: float = math.pi
    status_period: int = 10
    max_joint_speed: float = 40.0
    max_pitch_rate: float = 30.0
    max_counter_delta: int = 3
    straggle: float | None = None


@dataclass
class InterfaceStats:
    """Counts per device and for the bus as a whole."""

    ticks: int
    hip_encoder: DeviceStats
    knee_encoder: DeviceStats
    inclinometer: DeviceStats
    motor_driver: DeviceStats
    heartbeats: DeviceStats
    unknown_id: int = 0          # frames with an id this side does not expect
    echoes: int = 0              # own frames the bus delivered back (udp_multicast)
    send_errors: int = 0
    incomplete_ticks: int = 0    # ticks that ended before all sensors answered
    driver_fault_reports: int = 0

    def as_dict(self) -> dict[str, object]:
        """Plain dict (for JSON status replies)."""
        return asdict(self)

    def format(self) -> str:
        """A small table for people: one row per device, one column per check."""
        cols = ["received", "accepted", "length", "crc", "counter_jump", "counter_repeat",
                "out_of_range", "implausible", "conflict", "stale", "lost", "missing", "error_flag",
                "max_unchanged"]
        rows = [f"{'device':<14}" + "".join(f"{c:>15}" for c in cols)]
        for name in ("hip_encoder", "knee_encoder", "inclinometer", "motor_driver", "heartbeats"):
            st = getattr(self, name)
            rows.append(f"{name:<14}" + "".join(f"{getattr(st, c):>15}" for c in cols))
        rows.append(f"ticks {self.ticks}, incomplete {self.incomplete_ticks}, unknown id "
                    f"{self.unknown_id}, echoes {self.echoes}, send errors {self.send_errors}, "
                    f"driver fault reports {self.driver_fault_reports}")
        return "\n".join(rows)


class LocalRobot(TypingProtocol):
    """A simulated robot answering on the controller's own thread (sim_bus.nodes.SimNodes):
    `advance()` just before each SYNC goes out (it takes the frames waiting, the last command,
    and moves the robot through the period that ends at this SYNC), `pump()` right after (the
    sensors answer the SYNC). A lockstep loop in one process then needs no thread hand-offs.
    `advance` may also build the answer's frames, so the SYNC-to-command time holds their
    sends but neither the robot's motion nor their encoding: on the real robot these cost
    the controller nothing either."""

    def advance(self) -> object: ...

    def pump(self) -> object: ...


class RobotInterface:
    """The robot over CAN, one tick at a time: `tick()` then `send_command(...)`.

    tick k sends SYNC with counter k mod 256, gathers the frames answering it until all three
    sensors are in or `config.deadline` has passed, and returns `Readings`; frames that arrive
    at other times (driver status, heartbeats, late or duplicate sensor frames) are checked and
    counted when they are read. Blocking I/O is CAN only.
    """

    def __init__(self, port: BusPort | can.BusABC, config: InterfaceConfig,
                 protocol: Protocol | None = None, local: LocalRobot | None = None,
                 stop: threading.Event | None = None) -> None:
        """`local`: a simulated robot on this thread, run around each SYNC (see LocalRobot).
        `stop`: once set, a tick waits no longer for frames (a stop must not sit out a long
        lockstep deadline on a robot that does not answer)."""
        self.protocol = protocol or Protocol()
        self.local = local
        self.stop = stop or threading.Event()
        self.config = config
        own = {FrameId.SYNC, FrameId.TORQUE_CMD, FrameId.HEARTBEAT_CONTROLLER}
        self.port = port if isinstance(port, BusPort) else BusPort(port, own)
        p = self.protocol
        c = config
        self.hip, self.knee = (Encoder(p, node, c.counts_per_rev, c.max_abs_joint_angle, c.max_joint_speed, c.dt,
                                       c.max_counter_delta) for node in (Node.HIP_ENCODER, Node.KNEE_ENCODER))
        self.inclinometer = Inclinometer(p, c.max_pitch_rate, c.dt, max_counter_delta=c.max_counter_delta)
        self.driver = MotorDriver(p, c.status_period, c.max_counter_delta)
        self._sensors: dict[int, _Device] = {FrameId.HIP_ENCODER: self.hip,
                                             FrameId.KNEE_ENCODER: self.knee,
                                             FrameId.INCLINOMETER: self.inclinometer}
        self._others: dict[int, _Device] = {FrameId.DRIVER_STATUS: self.driver}
        self.heartbeats: dict[Node, HeartbeatState] = {n: HeartbeatState() for n in HEARTBEAT_IDS
                                                       if n is not Node.CONTROLLER}
        self._hb_ids = {int(fid): n for n, fid in HEARTBEAT_IDS.items() if n is not Node.CONTROLLER}
        self._hb_counters = {n: CounterCheck(c.max_counter_delta) for n in self.heartbeats}
        self._hb_stats = DeviceStats()
        self._hb_source = CounterSource()
        self._hb_every = max(1, round(config.heartbeat_period / config.dt))
        # SYNC frames depend on their counter alone: all 256 are built once.
        self._syncs = tuple(p.encode(Sync(sc)) for sc in range(SYNC_MODULO))
        self.k = -1
        self.sync_counter = 0
        self.t_sync = math.nan      # perf_counter() when this tick's SYNC went out, s
        self.unknown_id = 0
        self.send_errors = 0
        self.incomplete_ticks = 0
        self._conflicts: collections.deque[int] = collections.deque()   # ticks with a conflict

    # the tick

    def tick(self) -> Readings:
        """Start tick k+1: SYNC out, gather its sensor frames, return the readings."""
        k = self.k = self.k + 1
        sc = self.sync_counter = k % SYNC_MODULO
        if k % self._hb_every == 0:
            self._send(self.protocol.encode(Heartbeat(Node.CONTROLLER, NmtState.OPERATIONAL,
                                                      self._hb_source.next())))
        local = self.local
        if local is not None:
            local.advance()
        t_sync = self.t_sync = time.perf_counter()
        self._send(self._syncs[sc])
        if local is not None:
            local.pump()
        deadline = t_sync + self.config.deadline
        straggle = self.config.straggle
        pending = 3
        t_last = math.nan
        recv = self.port.recv
        while pending:
            # past the deadline, frames already queued still count (a stall of this thread
            # between the SYNC and here is not a late robot): recv(0) only polls. A wait longer
            # than STOP_POLL is cut into slices that look at `stop` in between.
            left = deadline - time.perf_counter()
            msg = recv(min(max(0.0, left), STOP_POLL))
            if msg is None:
                if left > STOP_POLL and not self.stop.is_set():
                    continue
                break
            dev = self._sensors.get(msg.arbitration_id)
            if dev is not None:
                if dev.receive(msg.data, sc, k) and dev.fresh_k == k:
                    pending -= 1
                    t_last = time.perf_counter()
                    if straggle is not None and pending:
                        deadline = min(deadline, t_last + straggle)
            else:
                self._other(msg, sc, k)
        self._drain(sc, k)
        for dev in (self.hip, self.knee, self.inclinometer, self.driver):
            dev.end_tick(k)
        if pending:
            self.incomplete_ticks += 1
        conflict = None
        for dev in (self.hip, self.knee, self.inclinometer, self.driver):
            if dev.conflict_k == k:
                self._conflicts.append(k)
                conflict = dev.name
        while self._conflicts and self._conflicts[0] <= k - CONFLICT_WINDOW:
            self._conflicts.popleft()
        if conflict is not None:
            # one conflict may be a frame that passed its CRC by chance; a second within the
            # window is evidence
            n = len(self._conflicts)
            conflict = (f"two different {conflict} frames for SYNC {sc}, {n} such ticks in the last "
                        f"{CONFLICT_WINDOW} (a second node on its id, or spoofed frames)") if n >= 2 else None
        return Readings(k, k * self.config.dt, sc, self.hip.reading(k), self.knee.reading(k),
                        self.inclinometer.reading(k), self.driver.reading(k),
                        t_last - t_sync if not pending else math.nan, conflict)

    def send_command(self, tau_hip: float, tau_knee: float, enable: bool) -> bool:
        """Send the torque frame (N m; NaN: not commanded) answering this tick's SYNC.

        Returns False (and counts a send error) when the bus refused the frame.
        """
        return self._send(self.driver.command(tau_hip, tau_knee, enable, self.sync_counter))

    # the rest

    def _drain(self, sc: int, k: int) -> None:
        # Frames already queued (duplicates, driver status) are read now, without waiting, so
        # that they are counted in the tick they belong to.
        while True:
            msg = self.port.recv(0.0)
            if msg is None:
                return
            dev = self._sensors.get(msg.arbitration_id)
            if dev is not None:
                dev.receive(msg.data, sc, k)
            else:
                self._other(msg, sc, k)

    def _other(self, msg: can.Message, sc: int, k: int) -> None:
        fid = msg.arbitration_id
        dev = self._others.get(fid)
        if dev is not None:
            dev.receive(msg.data, sc, k)
            return
        node = self._hb_ids.get(fid)
        if node is None:
            self.unknown_id += 1
            return
        st = self._hb_stats
        st.received += 1
        try:
            hb = self.protocol.decode_data(fid, msg.data)
        except BadFrame as e:
            st.count(e.fault)
            return
        fault = self._hb_counters[node].check(hb.rolling_counter)
        if fault is not None:
            st.count(fault)
            return
        st.accepted += 1
        self.heartbeats[node] = HeartbeatState(hb.state, k)

    def _send(self, msg: can.Message) -> bool:
        try:
            self.port.send(msg)
        except (can.CanError, OSError):
            self.send_errors += 1
            return False
        return True

    def stats(self) -> InterfaceStats:
        """A snapshot of every count."""
        return InterfaceStats(self.k + 1, copy(self.hip.stats), copy(self.knee.stats),
                              copy(self.inclinometer.stats), copy(self.driver.stats),
                              copy(self._hb_stats), self.unknown_id, self.port.echoes,
                              self.send_errors, self.incomplete_ticks, self.driver.fault_reports)

    def close(self) -> None:
        """Shut the bus down."""
        self.port.close()
