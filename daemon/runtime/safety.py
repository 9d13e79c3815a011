"""The safety layer between every controller and the motors.

Each tick, in this order:
1. trips (latched by the state machine as FAULT until an explicit reset):
   - a sensor without a valid frame for `stale_ticks` consecutive ticks (missing, late, bad
     CRC, counter faults: whatever the devices refused); a tick the loop's own clock says
     started late (`host_late`: the host, not the robot, was slow) does not count towards it,
     and a trip says how many recent ticks were the host's;
   - a joint beyond the hard limit (the encoders disagree with the mechanics, or a stop broke);
   - a fault reported by the motor driver (two status frames in a row);
   - a bus conflict: two different frames of one device for one SYNC (a second node on its
     id, or spoofing: the bus is not authenticated, and which of the two is true is unknown);
   - a controller output that is not a number while the motors are driven;
   - the e-stop (latched here too, so a command racing it cannot re-enable the motors);
2. soft joint limits: past `soft_limit`, torque driving the joint further out is removed (while
   `stop_push` is set, by the calibration homing against the stops: capped at that instead);
3. saturation at `torque_limit` (u_max, sec. 3.2.3).
The joint limits are the mechanics': once the robot is calibrated (`set_zero_offsets`, the
encoders' zero offsets daemon/sessions/calibration.py measured) they are judged on the
encoders' readings less those offsets, the joints' true angles, as the estimator sees them; a
robot whose encoders read a few degrees off is not tripped at its own stops.
While tripped, or in a state that does not drive the motors, the output is zero torque with the
enable bit off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from standup.config.loader import bounded
from standup.drivers.devices import Readings


@dataclass(frozen=True)
class SafetyConfig:
    torque_limit: float = bounded(0.0, 24.0, lo_open=True, default=24.0)       # N m
    soft_limit_deg: float = bounded(0.0, 180.0, default=145.0)
    hard_limit_deg: float = bounded(0.0, 180.0, default=155.0)
    # 5, not 3: with 1 % independent loss per sensor, 3 lost in a row come once in 10^6 ticks per
    # sensor (a trip every 6 minutes on a bus that only loses frames); 5 once in 10^10.
    stale_ticks: int = bounded(1, 1000, default=5)

    def validate(self) -> None:
        if self.soft_limit_deg >= self.hard_limit_deg:
            raise ValueError("soft_limit_deg must be below hard_limit_deg")


@dataclass(slots=True)
class SafeCommand:
    tau_hip: float
    tau_knee: float
    enable: bool
    trip: str | None = None        # why the safety layer trips now, None if it does not


class Safety:
    def __init__(self, config: SafetyConfig) -> None:
        self.config = config
        self.soft = math.radians(config.soft_limit_deg)
        self.hard = math.radians(config.hard_limit_deg)
        self.missing = {"hip encoder": 0, "knee encoder": 0, "inclinometer": 0}
        self._missing_all = dict(self.missing)      # late ticks included
        self.estop_latched = False
        self.stop_push = 0.0              # N m let through past the soft limit (daemon/sessions/calibration.py)
        self.hip_zero = self.knee_zero = 0.0      # rad: the encoders' zero offsets (set_zero_offsets)
        self.soft_limit_hits = 0
        self.saturations = 0
        self.host_late_ticks = 0          # ticks a missing frame was not counted: the host was late
        self._late_recent = 0             # of those, since the counters last cleared

    def set_zero_offsets(self, hip: float, knee: float) -> None:
        """The encoders' zero offsets (rad, reading - true angle) the limits subtract."""
        self.hip_zero, self.knee_zero = hip, knee

    def joints(self, r: Readings) -> tuple[float, float]:
        """(hip, knee) as the mechanics see them: the readings less the zero offsets, rad (NaN:
        no reading yet)."""
        return r.hip.angle - self.hip_zero, r.knee.angle - self.knee_zero

    def beyond_hard_limit(self, r: Readings) -> str | None:
        """"<joint> angle <deg> deg beyond the hard limit" for the first joint past it (judged on
        joints()), or None; NaN (no reading yet) compares False."""
        for name, angle in zip(("hip", "knee"), self.joints(r)):
            if abs(angle) > self.hard:
                return f"{name} angle {math.degrees(angle):.1f} deg beyond the hard limit"
        return None

    def reset(self) -> None:
        """Clear the e-stop latch and the stale counters (the caller has checked it may)."""
        self.estop_latched = False
        self.reset_missing()

    def reset_missing(self) -> None:
        for name in self.missing:
            self.missing[name] = self._missing_all[name] = 0
        self._late_recent = 0

    def blocking_reset(self, r: Readings) -> str | None:
        """Why a fault may not be reset now (the cause is still there), or None."""
        for name, valid in (("hip encoder", r.hip.valid), ("knee encoder", r.knee.valid),
                            ("inclinometer", r.pitch.valid)):
            if not valid:
                return f"{name} has no valid frame this tick"
        if beyond := self.beyond_hard_limit(r):
            return beyond
        if r.conflict is not None:
            return f"bus conflict this tick: {r.conflict}"
        if r.driver.valid and r.driver.faults:
            return f"motor driver fault: {r.driver.faults!r}"
        return None

    def estop(self) -> None:
        self.estop_latched = True

    def check_sensors(self, r: Readings, host_late: bool = False) -> str | None:
        """Count missing frames per sensor; a trip reason once one is stale. `host_late`: this
        tick started late by the loop's own clock, so what is missing then is not counted
        (though a sensor missing for 10 x stale_ticks ticks, late ones included, trips all the
        same: a host that is always late must not hide a dead sensor)."""
        m, m_all = self.missing, self._missing_all
        if r.hip.valid and r.knee.valid and r.pitch.valid:     # the usual tick: nothing to count
            if self._late_recent or m["hip encoder"] or m["knee encoder"] or m["inclinometer"]:
                self.reset_missing()
        else:
            n = self.config.stale_ticks
            if host_late:
                self.host_late_ticks += 1
                self._late_recent += 1
            for name, reading in (("hip encoder", r.hip), ("knee encoder", r.knee), ("inclinometer", r.pitch)):
                if reading.valid:
                    m[name] = m_all[name] = 0
                    continue
                m_all[name] += 1
                if not host_late:
                    m[name] += 1
                if m[name] >= n or m_all[name] >= 10 * n:
                    late = (f"; the host, not the robot, was late on {self._late_recent} more of them "
                            f"(not counted)" if self._late_recent else "")
                    # frames that came but were refused say more than "stale": an implausible
                    # one is a joint faster than the configured limit (or a spoofed frame)
                    why = f"; its last frame was refused ({reading.refused})" if reading.refused else ""
                    return f"{name} stale: no valid frame for {m[name]} ticks (limit {n}){why}{late}"
        if r.conflict is not None:
            return f"bus conflict: {r.conflict}"
        if beyond := self.beyond_hard_limit(r):
            return f"{beyond} {self.config.hard_limit_deg:.1f} deg"
        d = r.driver
        if d.valid and d.faults:
            return f"motor driver fault: {d.faults!r}"
        return None

    def filter(self, r: Readings, tau_hip: float, tau_knee: float, drive: bool,
               host_late: bool = False) -> SafeCommand:
        """The command to send this tick given the controller's output (N m)."""
        trip = self.check_sensors(r, host_late)
        if trip is None and self.estop_latched:
            trip = "e-stop"
        if trip is None and drive and not (math.isfinite(tau_hip) and math.isfinite(tau_knee)):
            trip = f"controller output is not a number (hip {tau_hip}, knee {tau_knee})"
        if trip is not None or not drive:
            return SafeCommand(0.0, 0.0, False, trip)
        lim = self.config.torque_limit
        out = []
        for tau, angle in zip((tau_hip, tau_knee), self.joints(r)):
            if (angle > self.soft and tau > 0.0) or (angle < -self.soft and tau < 0.0):
                push = self.stop_push
                tau = (push if tau > 0.0 else -push) if abs(tau) > push else tau
                self.soft_limit_hits += 1
            if tau > lim or tau < -lim:
                tau = lim if tau > 0 else -lim
                self.saturations += 1
            out.append(tau)
        return SafeCommand(out[0], out[1], True, None)
