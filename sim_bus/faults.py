"""Fault injection in the simulated robot's CAN nodes.

Faults are per device (`hip_encoder`, `knee_encoder`, `inclinometer`, `motor_driver`), from
config (probabilities per frame, and standing modes) or at run time (`inject`: the next `count`
frames, or ticks for a driver fault; count -1 lasts until `clear`). Each fault actually applied
is counted in `counts[device][kind]`, so a test can compare what was injected with what the
controller side detected.

A frame passes three stages: `before_encode` changes its values or counter (stuck,
out_of_range, counter_jump, counter_repeat), `after_encode` changes its bytes or id (corrupt,
short, unknown_id), and `transport` decides what goes on the wire when (drop, silent,
duplicate, delay).
"""

from __future__ import annotations

import dataclasses
import enum
import random
import threading
from collections import defaultdict
from dataclasses import dataclass

import can

from standup.config.loader import bounded
from standup.drivers.protocol import DEG, CounterSource, EncoderFrame, InclinometerFrame

DEVICES = ("hip_encoder", "knee_encoder", "inclinometer", "motor_driver")
_SENSORS = frozenset(DEVICES[:3])      # the devices whose frames `stuck` repeats
UNKNOWN_ID = 0x555            # not in the DBC


class FaultKind(str, enum.Enum):
    """What can go wrong with a device's frames."""

    DROP = "drop"                      # the frame is lost (the node's counter still advanced)
    DELAY = "delay"                    # the frame goes out `delay_ticks` ticks late
    DUPLICATE = "duplicate"            # the frame goes out twice
    CORRUPT = "corrupt"                # bad CRC
    STUCK = "stuck"                    # repeats the last value with fresh counters
    SILENT = "silent"                  # the device sends nothing
    DRIVER_FAULT = "driver_fault"      # motor driver: hardware fault bit, torque zero (ticks)
    SHORT = "short"                    # DLC one byte short
    COUNTER_JUMP = "counter_jump"      # rolling counter skips ahead
    COUNTER_REPEAT = "counter_repeat"  # rolling counter repeats the previous one
    UNKNOWN_ID = "unknown_id"          # sent under an id not in the DBC
    OUT_OF_RANGE = "out_of_range"      # a value outside the signal's valid range


@dataclass(frozen=True)
class DeviceFaults:
    """Standing faults of one device, from config: probabilities per frame, and modes."""

    drop: float = bounded(0.0, 1.0, default=0.0)
    duplicate: float = bounded(0.0, 1.0, default=0.0)
    corrupt: float = bounded(0.0, 1.0, default=0.0)
    delay_ticks: int = bounded(0, 1000, default=0)
    stuck: bool = False
    silent: bool = False


class FaultInjector:
    """Applies configured and injected faults to one node set's frames; thread-safe."""

    def __init__(self, config: dict[str, DeviceFaults] | None = None, seed: int = 0) -> None:
        config = config or {}
        unknown = set(config) - set(DEVICES)
        if unknown:
            raise ValueError(f"faults: unknown device {', '.join(sorted(unknown))} "
                             f"(known: {', '.join(DEVICES)})")
        self.config = {d: config.get(d, DeviceFaults()) for d in DEVICES}
        self._rng = random.Random(seed)
        self._lock = threading.Lock()
        self._pending: dict[str, dict[FaultKind, int]] = {d: {} for d in DEVICES}
        self._delay: dict[str, int] = {d: self.config[d].delay_ticks for d in DEVICES}
        self._last_frame: dict[str, EncoderFrame | InclinometerFrame] = {}
        self.counts: dict[str, dict[str, int]] = {d: defaultdict(int) for d in DEVICES}
        # Devices with nothing to apply skip the checks (and the lock): 4 frames a tick at
        # 1 kHz spent about 50 us in them.
        self._quiet: dict[str, bool] = {d: self.config[d] == DeviceFaults() for d in DEVICES}

    # run-time control

    def inject(self, device: str, kind: FaultKind | str, count: int = 1, delay_ticks: int = 1) -> None:
        """Apply `kind` to the next `count` frames of `device` (driver_fault: ticks); -1 = until
        cleared. delay_ticks: how late a delayed frame goes out."""
        if device not in DEVICES:
            raise ValueError(f"device: {device!r} is not one of {', '.join(DEVICES)}")
        kind = FaultKind(kind)
        if kind is FaultKind.DRIVER_FAULT and device != "motor_driver":
            raise ValueError("driver_fault applies to motor_driver only")
        if count == 0 or count < -1:
            raise ValueError(f"count: expected a positive count or -1, got {count}")
        with self._lock:
            self._pending[device][kind] = count
            self._quiet[device] = False
            if kind is FaultKind.DELAY:
                self._delay[device] = delay_ticks

    def clear(self, device: str | None = None) -> None:
        """Stop the run-time faults of `device` (default: all); config faults stay."""
        with self._lock:
            for d in DEVICES if device is None else (device,):
                self._pending[d].clear()
                self._delay[d] = self.config[d].delay_ticks
                self._quiet[d] = self.config[d] == DeviceFaults()

    def take(self, device: str, kind: FaultKind) -> bool:
        """True (and counted, and used up once) if `kind` applies to this frame or tick."""
        if self._quiet[device]:
            return False
        with self._lock:
            return self._use(device, kind)

    # the three stages

    def all_quiet(self) -> bool:
        """No fault can apply to any device's next frame."""
        return all(self._quiet.values())

    def passes(self, device: str, frame: object) -> bool:
        """True when no fault can apply to `device`: `frame` goes out as it is (a sensor frame
        is remembered, for a `stuck` injected later). False: it takes the three stages below,
        which are called for such frames only."""
        if not self._quiet[device]:
            return False
        if device in _SENSORS:
            self._last_frame[device] = frame
        return True

    def before_encode(self, device: str, frame: EncoderFrame | InclinometerFrame,
                      source: CounterSource, counts_per_rev: int) -> EncoderFrame | InclinometerFrame:
        """Values and counter: stuck, out_of_range, counter_jump, counter_repeat."""
        with self._lock:
            if self._use(device, FaultKind.STUCK) and device in self._last_frame:
                frame = dataclasses.replace(frame, **_values(self._last_frame[device]))
            else:
                self._last_frame[device] = frame
            if self._use(device, FaultKind.OUT_OF_RANGE):
                if isinstance(frame, EncoderFrame):
                    frame = dataclasses.replace(frame, position_counts=counts_per_rev)   # a full turn
                else:
                    frame = dataclasses.replace(frame, pitch=200.0 * DEG)
            if self._use(device, FaultKind.COUNTER_JUMP):
                # skip ahead and carry on from there: one jump, then a clean sequence again
                source.value = (frame.rolling_counter + 5) % 16
                frame = dataclasses.replace(frame, rolling_counter=source.value)
            elif self._use(device, FaultKind.COUNTER_REPEAT):
                source.value = (frame.rolling_counter - 1) % 16
                frame = dataclasses.replace(frame, rolling_counter=source.value)
        return frame

    def after_encode(self, device: str, msg: can.Message) -> can.Message:
        """Bytes and id: corrupt, short, unknown_id."""
        with self._lock:
            if self._use(device, FaultKind.CORRUPT):
                data = bytearray(msg.data)
                data[-1] ^= 0x5A
                msg = can.Message(arbitration_id=msg.arbitration_id, data=data, is_extended_id=False)
            if self._use(device, FaultKind.SHORT):
                msg = can.Message(arbitration_id=msg.arbitration_id, data=msg.data[:-1],
                                  is_extended_id=False)
            if self._use(device, FaultKind.UNKNOWN_ID):
                msg = can.Message(arbitration_id=UNKNOWN_ID, data=msg.data, is_extended_id=False)
        return msg

    def transport(self, device: str, msg: can.Message) -> tuple[int, list[can.Message]]:
        """(ticks to hold back, frames to send): drop/silent -> none, duplicate -> two."""
        with self._lock:
            if self._use(device, FaultKind.SILENT) or self._use(device, FaultKind.DROP):
                return 0, []
            delay = self._delay[device] if self._use(device, FaultKind.DELAY) else 0
            if self._use(device, FaultKind.DUPLICATE):
                return delay, [msg, msg]
            return delay, [msg]

    # internals (call with the lock held)

    def _standing(self, device: str, kind: FaultKind) -> bool:
        cfg = self.config[device]
        if kind is FaultKind.STUCK:
            return cfg.stuck
        if kind is FaultKind.SILENT:
            return cfg.silent
        if kind is FaultKind.DELAY:
            return cfg.delay_ticks > 0
        p = {FaultKind.DROP: cfg.drop, FaultKind.DUPLICATE: cfg.duplicate,
             FaultKind.CORRUPT: cfg.corrupt}.get(kind, 0.0)
        return p > 0.0 and self._rng.random() < p

    def _use(self, device: str, kind: FaultKind) -> bool:
        pending = self._pending[device]
        n = pending.get(kind, 0)
        if n != 0:
            if n > 0:
                if n == 1:
                    del pending[kind]
                else:
                    pending[kind] = n - 1
            hit = True
        else:
            hit = self._standing(device, kind)
        if hit:
            self.counts[device][kind.value] += 1
        return hit

    def snapshot(self) -> dict[str, dict[str, int]]:
        """Counts of applied faults per device and kind."""
        with self._lock:
            return {d: dict(c) for d, c in self.counts.items()}


def _values(frame: EncoderFrame | InclinometerFrame) -> dict[str, object]:
    if isinstance(frame, EncoderFrame):
        return {"position_counts": frame.position_counts}
    return {"pitch": frame.pitch, "pitch_rate": frame.pitch_rate}
