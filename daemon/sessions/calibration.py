"""The robot's calibration: encoder zero offsets and the inclinometer's bias at rest.

A real robot's encoders read some angle, not 0, when a joint is straight (the zero set off when
the encoder was mounted), and its inclinometer reads the pitch plus a bias. `cmd/calibrate`
(`standup ctl calibrate`) measures both on the robot, from lying at rest (ARMED, no session;
refused otherwise, saying why), as a session of its own on the control thread (RUNNING, session
"calibration"; `stop`, a fault and the watchdogs end it like any other):

    rest       hold the posture; at rest for settle_time (averaged rates below rest_rate_deg_s)
    hip_seek   the hip's goal moves towards +150 deg at seek_speed_deg_s (past it), the servo's
               torque capped at push_torque; the knee held. The upper body folds up and back,
               the thigh and shank stay on the floor
    hip_hold   the hip stalled there (pressing, at rest): push_torque exactly, settle_time, then
               its angle (and the posture) averaged over average_time
    hip_back   the hip's goal back to straight as just measured
    knee_seek  the knee's goal towards +150 deg: the shank folds up behind, the thigh and upper
               body stay lying
    knee_hold  as hip_hold, on the knee
    return     both goals back to straight as measured
    relax      zero torque; at rest for settle_time, then pitch and joints averaged over
               average_time; the session ends with zero torque

Every torque is capped at push_torque (4 N m), the joints move at the reset's 20 deg/s, and the
safety layer's trips and watchdogs apply as to any controller; past the soft joint limits (145
deg) it lets push_torque through while a calibration runs (`Safety.stop_push`), and a hold
whose torque it changed ends the run. Measured on the simulated robot: the order matters. The
knee to -150 deg with the hip on its +150 stop (both folded) lifts the robot onto its toe and
hip, then tips it over onto its hip and head, striking the hip's stop past the hard limit (155
deg); the knee to +150 with the hip straight folds only the 0.46 kg shank and keeps the robot
lying (tests/daemon/test_calibration.py).

What follows from the measurements (off the control thread, `compute`):

- The stops are one-sided springs at the URDF's joint limits +-L (robot.toml [joint_stops],
  stiffness k = 300 N m/rad). At rest against a stop, the motor's torque tau_m, the stop's and
  gravity's balance: tau_m - k (q - L) = g_j(q), so the true angle there is
      q = L + (tau_m - g_j(q)) / k
  with g_j the torque that holds the joint's lifted side against gravity (the daemon's robot
  model, for the posture measured, corrected): the upper body for the hip (Pinocchio's g(q)),
  the shank for the knee. 4 N m presses 0.76 deg into a stop; gravity changes that by 0.3 deg
  on the hip (-1.5 N m measured), 0.06 on the knee, hence g_j. Joint friction at rest (up to
  0.4 N m on the perturbed robots: 0.08 deg) is not modelled.
  The encoder's zero offset is then   offset_j = measured_j - q.
- Lying at rest, the body rests on its lowest contact points (toe, heel, knee, hip, head): a
  rigid body on a flat floor settles where its centre of mass is lowest above its lowest point,
  so the expected pitch is the local minimum of h(theta0) = z_com - min_i z_i nearest the
  measured pitch (drivers/kinematics.py, for the joint angles measured, corrected). The bias is
      bias = measured pitch (mean at rest) - expected pitch.
  The contacts' penetration (about 1 mm under the robot's weight at 5e4 N/m, shared unevenly
  between toe and head) is left out: under 0.05 deg over the 0.7 m body.

The result is stored per robot (`[calibration] file`, written atomically) and applied by the
estimator (drivers/estimator.py: offsets subtracted from the encoder angles, the bias from the
pitch) once it is plausible: |offset| <= max_offset_deg, |bias| <= max_bias_deg; an implausible
one is refused, naming what, and changes nothing. The file is loaded at start-up; a bad one
(not JSON, a missing or unknown key, another robot's, implausible) stops start-up naming the
file and the key. `status` shows the calibration in force and the last run's outcome.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from standup.config.loader import ConfigError, bounded, choice, from_dict
from standup.daemon.controllers.base import SERVO_B, SERVO_K, Controller
from standup.daemon.runtime.config import DaemonConfig
from standup.daemon.runtime.loop import RequestError, Spine, TickSnapshot
from standup.daemon.runtime.states import State
from standup.daemon.sessions.session import REST_AVERAGE, Writer, utc_stamp
from standup.drivers.estimator import StateEstimate
from standup.drivers.kinematics import Kinematics
from standup.learning.weights import write_atomic
from standup.model.robot import load_robot_model

log = logging.getLogger("standup.daemon")

D = math.pi / 180.0
FORMAT = "standup-calibration"
#: deg/s: a joint or the pitch moving faster than this when calibrate is asked is not at rest
#: (a still joint's estimated rate dithers by up to 7 deg/s on an encoder count's edge).
MOVING_DEG_S = 30.0
#: deg: a seek's goal ends this far beyond the stop plus max_offset_deg and push_torque / k_servo.
SEEK_BEYOND_DEG = 10.0


# ---------------------------------------------------------------------- the file
@dataclass(frozen=True)
class Calibration:
    """A calibration file's contents (JSON). Angles in deg: what a joint's encoder reads when it
    is straight (offset), what the inclinometer reads above the true pitch at rest (bias)."""

    format: str = choice(FORMAT)
    version: int = bounded(1, 1)
    robot_id: str
    time: str                                    # UTC, when measured
    hip_offset_deg: float = bounded(-180.0, 180.0)
    knee_offset_deg: float = bounded(-180.0, 180.0)
    pitch_bias_deg: float = bounded(-180.0, 180.0)
    measured: dict[str, float] = field(default_factory=dict)   # what they were computed from, deg and N m

    def implausible(self, max_offset_deg: float, max_bias_deg: float) -> tuple[str, str] | None:
        """(key, why) of the first value beyond its bound, or None."""
        for key, bound, name in (("hip_offset_deg", max_offset_deg, "max_offset_deg"),
                                 ("knee_offset_deg", max_offset_deg, "max_offset_deg"),
                                 ("pitch_bias_deg", max_bias_deg, "max_bias_deg")):
            v = getattr(self, key)
            if abs(v) > bound:
                return key, (f"{v:.2f} deg is implausible (beyond +-{bound:g} deg, [calibration] {name}): "
                             "a loose encoder or inclinometer, or the robot was not where it was assumed")
        return None


def calibration_path(cfg: DaemonConfig) -> Path:
    """The robot's calibration file: `[calibration] file`, {robot_id} replaced."""
    return Path(cfg.calibration.file.replace("{robot_id}", cfg.robot_id)).expanduser()


def load_calibration(path: Path, cfg: DaemonConfig) -> Calibration | None:
    """The calibration stored at `path` (None: no file, the robot is uncalibrated). ConfigError
    naming the file and the key for anything else that is wrong with it."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        return None
    except OSError as e:
        raise ConfigError(path, "-", f"cannot read the calibration file ({e})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise ConfigError(path, "-", f"not valid JSON ({e})") from None
    cal = from_dict(Calibration, data, path)
    if cal.robot_id != cfg.robot_id:
        raise ConfigError(path, "robot_id", f"the calibration of robot {cal.robot_id!r}, this daemon is "
                                            f"{cfg.robot_id!r}")
    bad = cal.implausible(cfg.calibration.max_offset_deg, cfg.calibration.max_bias_deg)
    if bad is not None:
        raise ConfigError(path, *bad)
    return cal


def save_calibration(path: Path, cal: Calibration) -> None:
    """Atomically (a crash leaves the old file or the new one, never half of one)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, (json.dumps(asdict(cal), indent=1) + "\n").encode())


# ---------------------------------------------------------------------- the model
@dataclass(frozen=True)
class Stops:
    """The mechanical stops of the daemon's robot model: hip and knee limits L (rad, the URDF's,
    symmetric) and the stops' stiffness k (N m/rad, robot.toml [joint_stops])."""

    hip: float
    knee: float
    stiffness: float


def hip_gravity(kin: Kinematics, data: Any, pitch: float, hip: float, knee: float) -> float:
    """N m the hip must apply to hold the upper body (link1, in the air) against gravity in this
    posture (rad): Pinocchio's g(q), the model rooted at the foot, so link1 is the hip's far side."""
    g = pin.computeGeneralizedGravity(kin.model, data, np.array([0.0, 0.0, pitch, knee, hip]))
    return float(g[4])


def knee_gravity(kin: Kinematics, pitch: float, hip: float, knee: float, h: float = 1e-5) -> float:
    """N m the knee must apply to hold the shank (link3, in the air, the thigh lying still)
    against gravity in this posture (rad): dV3/dtheta2 with the thigh fixed, V3 link3's
    potential energy about the knee. (The model is rooted at the foot, so its g(q) would hold
    the thigh and upper body instead.) The thigh stays fixed when theta0 and theta2 change alike."""
    inertia = kin.model.inertias[1]                # the root joint's body: link3
    m3, (cx, _, cz) = inertia.mass, inertia.lever
    g = -float(kin.model.gravity.linear[2])

    def v3(dq: float) -> float:
        pl = kin.places(pitch + dq, hip, knee + dq)
        (ax, az), (kx, kz), (tx, tz), (hx, hz) = pl["ankle"], pl["knee_point"], pl["toe"], pl["heel"]
        uz = (kz - az) / math.hypot(kx - ax, kz - az)     # link3's z axis (ankle to knee), then x axis
        wz = (tz - hz) / math.hypot(tx - hx, tz - hz)
        return m3 * g * (az + cz * uz + cx * wz - kz)

    return float(v3(h) - v3(-h)) / (2.0 * h)


def resting_pitch(kin: Kinematics, hip: float, knee: float, near: float, span: float = 10 * D,
                  step: float = 0.005 * D) -> float:
    """The pitch (rad) a body with these joint angles (rad) rests at on a flat floor, nearest
    `near`: the local minimum of the centre of mass's height above the lowest contact point."""
    pitches = near + np.arange(-span, span + step / 2, step)
    h = np.empty(len(pitches))
    for i, p in enumerate(pitches):
        places = kin.places(float(p), hip, knee)
        _, cz = kin.com_offset(float(p), hip, knee)
        foot = 0.5 * (places["toe"][1] + places["heel"][1])
        h[i] = cz + foot - min(places[n][1] for n in ("toe", "heel", "knee_point", "hip_point", "head"))
    minima = [i for i in range(1, len(h) - 1) if h[i] <= h[i - 1] and h[i] <= h[i + 1]]
    if not minima:
        raise ValueError(f"no resting pitch within {span / D:.0f} deg of {near / D:.2f} deg "
                         f"(hip {hip / D:.1f}, knee {knee / D:.1f} deg): the robot was not lying at rest")
    return float(pitches[min(minima, key=lambda i: abs(pitches[i] - near))])


def hip_offset(m: dict[str, float], stops: Stops, kin: Kinematics, push: float, knee_off: float = 0.0,
               bias: float = 0.0) -> tuple[float, float, float]:
    """The hip encoder's offset (rad) from its stop measurement in `m` (raw readings, rad), the
    knee and the pitch corrected by `knee_off` and `bias`: q = L + (tau_m - g) / k; with g (N m)
    and the true stop angle q (rad)."""
    data = kin.model.createData()
    off = 0.0
    for _ in range(3):          # g of the corrected posture: converged to 1e-6 deg in three
        g = hip_gravity(kin, data, m["hip_hold_pitch"] - bias, m["hip_hold_hip"] - off, m["hip_hold_knee"] - knee_off)
        true = stops.hip + (push - g) / stops.stiffness
        off = m["hip_hold_hip"] - true
    return off, g, true


def knee_offset(m: dict[str, float], stops: Stops, kin: Kinematics, push: float, hip_off: float = 0.0,
                bias: float = 0.0) -> tuple[float, float, float]:
    """The knee encoder's offset (rad) from its stop measurement, as `hip_offset`."""
    off = 0.0
    for _ in range(3):
        g = knee_gravity(kin, m["knee_hold_pitch"] - bias, m["knee_hold_hip"] - hip_off, m["knee_hold_knee"] - off)
        true = stops.knee + (push - g) / stops.stiffness
        off = m["knee_hold_knee"] - true
    return off, g, true


def compute(m: dict[str, float], stops: Stops, kin: Kinematics, robot_id: str, push: float) -> Calibration:
    """The calibration from a run's measurements `m` (raw readings in rad: what the encoders
    and the inclinometer said, before any calibration), module docstring's equations.
    ValueError when they do not describe a robot lying at rest."""
    bias = knee_off = 0.0
    for _ in range(3):          # each correction wants the others' true posture
        hip_off, g_h, hip_true = hip_offset(m, stops, kin, push, knee_off, bias)
        knee_off, g_k, knee_true = knee_offset(m, stops, kin, push, hip_off, bias)
        expected = resting_pitch(kin, m["rest_hip"] - hip_off, m["rest_knee"] - knee_off, m["rest_pitch"] - bias)
        bias = m["rest_pitch"] - expected
    measured = {k: v / D for k, v in m.items()} | {
        "push_torque": push, "hip_gravity_torque": g_h, "knee_gravity_torque": g_k,
        "hip_stop_true": hip_true / D, "knee_stop_true": knee_true / D, "rest_pitch_expected": expected / D}
    return Calibration(FORMAT, 1, robot_id, utc_stamp(), hip_off / D, knee_off / D, bias / D,
                       {k: round(v, 5) for k, v in measured.items()})


# ---------------------------------------------------------------------- the procedure
class Homing(Controller):
    """The calibration's measurement on the control thread (module docstring): a Controller and
    a Session of the SessionRunner at once. `measured` holds the raw means (rad) once done;
    `failed` says why it gave up."""

    name = "calibration"
    phase = State.RUNNING

    def __init__(self, cal: "Calibrator", offsets0: tuple[float, float, float], run: int) -> None:
        c = cal.cfg.calibration
        self.c = c
        self.cal = cal
        self.stops = cal.stops
        self.kin = cal.kin
        self.offsets0 = offsets0          # the estimator's (hip, knee, pitch) in force: raw = estimate + these
        self.run = run
        self.push = c.push_torque
        self.speed = c.seek_speed_deg_s * D
        self.rest_rate = cal.cfg.learning.rest_rate_deg_s * D
        self.step_name = "rest"
        self.failed: str | None = None
        self.measured: dict[str, float] = {}
        self.controller = self
        self.goal = (0.0, 0.0)
        self.target: tuple[float, float] | None = None
        self._t = self._t0 = self._since = 0.0
        self._rest_since: float | None = None
        self._rates = [0.0, 0.0, 0.0]
        self._sums: list[float] = []
        self._n = 0
        self._done = False
        self._intended = (0.0, 0.0)

    # Controller
    def start(self, est: StateEstimate, t: float) -> None:
        self._t = self._t0 = self._since = t
        self.goal = (est.hip, est.knee)

    def compute(self, est: StateEstimate, t: float) -> tuple[float, float]:
        dt, self._t = max(t - self._t, 0.0), t
        a = min(1.0, dt / REST_AVERAGE)
        r = self._rates
        for i, v in enumerate((est.pitch_rate, est.hip_rate, est.knee_rate)):
            r[i] += a * (v - r[i])
        if self.failed is None and not self._done and t - self._t0 > self.c.timeout:
            self._fail(f"not done within {self.c.timeout:g} s (step {self.step_name})")
        if self.failed is not None or self._done:
            self._intended = (0.0, 0.0)
        else:
            self._intended = getattr(self, f"_{self.step_name}")(est, t, dt)
        return self._intended

    @property
    def done(self) -> bool:
        return self._done

    def describe(self) -> dict[str, Any]:
        out: dict[str, Any] = {"name": self.name, "step": self.step_name, "run": self.run,
                               "goal_deg": (self.goal[0] / D, self.goal[1] / D)}
        if self.failed:
            out["failed"] = self.failed
        return out

    # Session
    def step(self, snap: TickSnapshot) -> None:
        """The measurement assumes the torques it asked for: a hold whose command the safety
        layer changed (a soft limit without the calibration's allowance) ends it."""
        c = snap.command
        if (self.step_name.endswith("_hold") and self.failed is None
                and (c.tau_hip, c.tau_knee) != self._intended):
            self._fail(f"{self.step_name}: the safety layer sent ({c.tau_hip:.2f}, {c.tau_knee:.2f}) N m, "
                       f"not the ({self._intended[0]:.2f}, {self._intended[1]:.2f}) asked for")
        return None

    @property
    def finished(self) -> bool:
        return self._done or self.failed is not None

    def close(self, snap: TickSnapshot | None, outcome: str, reason: str) -> dict[str, Any]:
        self.cal.spine.safety.stop_push = 0.0
        if outcome == "finished" and self.failed is None:
            self.cal.finish(self)
            return {"session": self.name, "outcome": "measured", "run": self.run}
        why = self.failed or f"{outcome}: {reason}"
        self.cal.record({"run": self.run, "outcome": "failed", "reason": why, "step": self.step_name})
        log.warning("calibration failed: %s", why)
        return {"session": self.name, "outcome": "failed", "reason": why, "run": self.run}

    # the steps (each returns the torques)
    def _servo(self, est: StateEstimate) -> tuple[float, float]:
        """Eq. 3.18's PD servo to the goal, each torque capped at push_torque."""
        cap = self.push
        tau_h = SERVO_K * (self.goal[0] - est.hip) - SERVO_B * est.hip_rate
        tau_k = SERVO_K * (self.goal[1] - est.knee) - SERVO_B * est.knee_rate
        return max(-cap, min(cap, tau_h)), max(-cap, min(cap, tau_k))

    def _at_rest(self, t: float) -> bool:
        """At rest (every averaged rate below rest_rate) for settle_time."""
        if max(abs(v) for v in self._rates) >= self.rest_rate:
            self._rest_since = None
            return False
        if self._rest_since is None:
            self._rest_since = t
        return t - self._rest_since >= self.c.settle_time

    def _next(self, name: str, t: float) -> None:
        log.info("calibration: %s -> %s", self.step_name, name)
        self.step_name, self._since, self._rest_since = name, t, None
        self._sums, self._n = [], 0

    def _average(self, t: float, values: tuple[float, ...]) -> bool:
        """Add this tick's angles (rad); True once they have been averaged over average_time.
        Each is taken about its first value, wrapped to +-pi: the shank folded up puts the
        pitch near 180 deg, where the reading wraps."""
        if not self._sums:
            self._sums = [0.0] * len(values)
            self._first = values
            self._avg_t0 = t
        for i, v in enumerate(values):
            self._sums[i] += math.remainder(v - self._first[i], 2.0 * math.pi)
        self._n += 1
        return t - self._avg_t0 >= self.c.average_time

    def _mean(self, i: int) -> float:
        return self._first[i] + self._sums[i] / self._n

    def _fail(self, why: str) -> None:
        self.failed = why
        log.warning("calibration: %s", why)

    def _rest(self, est, t, dt):
        if self._at_rest(t):
            self._next("hip_seek", t)
        elif t - self._since > 5.0 * self.c.settle_time + 2.0:
            self._fail(f"not at rest lying within {5.0 * self.c.settle_time + 2.0:g} s")
        return self._servo(est)

    def _ramp(self, joint: int, target: float, dt: float) -> bool:
        """Move the goal of `joint` (0 hip, 1 knee) towards `target` at the seek speed; True there."""
        g = list(self.goal)
        g[joint] += max(-self.speed * dt, min(self.speed * dt, target - g[joint]))
        self.goal = (g[0], g[1])
        return g[joint] == target

    def _seek(self, est, t, dt, joint: int, name: str, nxt: str):
        """The joint's goal past its +L stop; the stop is found when the servo presses with
        push_torque and the joint is at rest."""
        limit = self.stops.hip if joint == 0 else self.stops.knee
        # past the stop by the largest plausible offset, a margin, and what the servo needs to
        # press with push_torque (15 deg at 4 N m): else a small max_offset_deg never presses
        beyond = (self.c.max_offset_deg + SEEK_BEYOND_DEG) * D + self.push / SERVO_K
        self._ramp(joint, limit + beyond - self.offsets0[joint], dt)
        angle = est.hip if joint == 0 else est.knee
        pressing = (self.goal[joint] - angle) * SERVO_K >= self.push
        if pressing and self._at_rest(t):
            raw = angle + self.offsets0[joint]
            # far past any plausible offset: blocked (an obstacle, a fold), not the stop. Within
            # 10 deg of the bound the run goes on and the measured offset itself is refused by
            # name if it is beyond max_offset_deg
            if abs(raw - limit) > (self.c.max_offset_deg + 10.0) * D:
                self._fail(f"the {name} stalled at {raw / D:.1f} deg (as read), {abs(raw - limit) / D:.1f} deg from "
                           f"its stop at {limit / D:.0f}: blocked, or an offset beyond max_offset_deg")
            else:
                self._next(nxt, t)
        elif not pressing:
            self._rest_since = None
        return self._servo(est)

    def _hip_seek(self, est, t, dt):
        return self._seek(est, t, dt, 0, "hip", "hip_hold")

    def _knee_seek(self, est, t, dt):
        return self._seek(est, t, dt, 1, "knee", "knee_hold")

    def _hold(self, est, t, joint: int, nxt: str):
        """push_torque exactly on `joint`, the other one servoed; averaged once settled."""
        torques = self._servo(est)
        torques = (self.push, torques[1]) if joint == 0 else (torques[0], self.push)
        if t - self._since >= self.c.settle_time:
            o = self.offsets0
            if self._average(t, (est.pitch + o[2], est.hip + o[0], est.knee + o[1])):
                name = "hip_hold" if joint == 0 else "knee_hold"
                for i, key in enumerate(("pitch", "hip", "knee")):
                    self.measured[f"{name}_{key}"] = self._mean(i)
                self.goal = (est.hip, est.knee)
                self._next(nxt, t)
        return torques

    def _hip_hold(self, est, t, dt):
        return self._hold(est, t, 0, "hip_back")

    def _knee_hold(self, est, t, dt):
        return self._hold(est, t, 1, "return")

    def _straight(self) -> tuple[float, float]:
        """The joints' true zero as measured so far, in the estimate's coordinates (rad)."""
        o, m = self.offsets0, self.measured
        hip = hip_offset(m, self.stops, self.kin, self.push, o[1], o[2])[0]
        knee = knee_offset(m, self.stops, self.kin, self.push, hip, o[2])[0] if "knee_hold_knee" in m else o[1]
        return hip - o[0], knee - o[1]

    def _hip_back(self, est, t, dt):
        # the hip straight again before the knee folds the shank up (both folded, the shank and
        # the upper body would meet behind the thigh)
        if self.target is None:
            self.target = self._straight()
        if self._ramp(0, self.target[0], dt) and self._at_rest(t):
            self.target = None
            self._next("knee_seek", t)
        return self._servo(est)

    def _return(self, est, t, dt):
        if self.target is None:
            self.target = self._straight()
        there = self._ramp(0, self.target[0], dt) & self._ramp(1, self.target[1], dt)
        if there and self._at_rest(t):
            self._next("relax", t)
        return self._servo(est)

    def _relax(self, est, t, dt):
        if self._sums or self._at_rest(t):
            o = self.offsets0
            if self._average(t, (est.pitch + o[2], est.hip + o[0], est.knee + o[1])):
                for i, key in enumerate(("pitch", "hip", "knee")):
                    self.measured[f"rest_{key}"] = self._mean(i)
                self._done = True
                log.info("calibration: measured %s", {k: round(v / D, 3) for k, v in self.measured.items()})
        elif t - self._since > 5.0 * self.c.settle_time + 2.0:
            self._fail(f"not at rest after the return within {5.0 * self.c.settle_time + 2.0:g} s")
        return 0.0, 0.0


# ---------------------------------------------------------------------- the daemon's side
class Calibrator:
    """The robot's calibration in the daemon: loads the file (start-up), applies it to the
    spine's estimator, runs cmd/calibrate and stores what it measured. `config_dir`: where
    daemon.toml is (its `robot` is relative to it)."""

    def __init__(self, cfg: DaemonConfig, config_dir: Path) -> None:
        self.cfg = cfg
        robot = load_robot_model(config_dir / cfg.robot)
        knee, hip = robot.urdf.joint_limit
        self.stops = Stops(hip, knee, robot.stop_stiffness)
        self.urdf = robot.urdf.path
        self.kin = Kinematics(self.urdf)             # the control thread's (theta_m, the return's g)
        self.path = calibration_path(cfg)
        self.current = load_calibration(self.path, cfg)        # ConfigError: start-up stops
        self.spine: Spine | None = None
        self.runner = None
        self.last: dict[str, Any] | None = None
        self._writer: Writer | None = None

    def attach(self, spine: Spine, runner) -> None:
        """Before the loop runs (or on the control thread): the stored calibration in force."""
        self.spine, self.runner = spine, runner
        if self.current is not None:
            self._apply(self.current)
            log.info("calibration from %s: hip offset %.3f deg, knee offset %.3f deg, pitch bias %.3f deg",
                     self.path, self.current.hip_offset_deg, self.current.knee_offset_deg,
                     self.current.pitch_bias_deg)
        else:
            log.warning("no calibration at %s: encoder angles and pitch as read (standup ctl calibrate)", self.path)
        self._publish()

    def status(self) -> dict[str, Any]:
        """`status`'s "calibration": the calibration in force, and the last run's outcome."""
        c = self.current
        out: dict[str, Any] = {"state": "calibrated" if c else "uncalibrated", "file": str(self.path)}
        if c is not None:
            out.update(time=c.time, hip_offset_deg=c.hip_offset_deg, knee_offset_deg=c.knee_offset_deg,
                       pitch_bias_deg=c.pitch_bias_deg)
        if self.last is not None:
            out["last"] = self.last
        return out

    def _publish(self) -> None:
        if self.spine is not None:
            self.spine.calibration = self.status()      # a new dict: other threads read it whole

    def _apply(self, cal: Calibration) -> None:
        """Control thread (or before the loop runs)."""
        self.spine.estimator.calibrate(cal.hip_offset_deg * D, cal.knee_offset_deg * D, cal.pitch_bias_deg * D)
        self.spine.safety.set_zero_offsets(cal.hip_offset_deg * D, cal.knee_offset_deg * D)
        self.current = cal
        self._publish()

    def record(self, last: dict[str, Any]) -> None:
        """A run's outcome (any thread)."""
        self.last = last
        self._publish()

    def request(self) -> dict[str, Any]:
        """cmd/calibrate on the control thread: start a run from lying at rest (ARMED), or
        RequestError saying why not (nothing changed)."""
        spine, runner = self.spine, self.runner
        if spine is None or runner is None:
            raise RequestError("calibrate: not attached to the daemon")
        if spine.sm.state is not State.ARMED or runner.session is not None:
            raise RequestError(f"calibrate needs ARMED with no session running (state {spine.sm.state.value})")
        snap = spine.last
        if snap is None or not snap.estimate.valid:
            raise RequestError("calibrate: no valid estimate yet")
        e = snap.estimate
        theta_m = self.kin.theta_m(e.pitch, e.hip, e.knee)
        lying = self.cfg.learning.lying_theta_m_deg * D
        if theta_m <= lying:
            raise RequestError(f"calibrate needs the robot lying on its front at rest (theta_m "
                               f"{theta_m / D:.0f} deg, lying beyond {lying / D:.0f}): reset it first")
        rates = (e.pitch_rate, e.hip_rate, e.knee_rate)
        if max(abs(v) for v in rates) > MOVING_DEG_S * D:
            raise RequestError("calibrate needs the robot at rest: rates (pitch, hip, knee) "
                               + ", ".join(f"{v / D:.0f}" for v in rates) + f" deg/s, above {MOVING_DEG_S:g}")
        est = spine.estimator
        homing = Homing(self, (est.hip_offset, est.knee_offset, est.pitch_bias), snap.readings.k)
        state = runner.start(homing)
        spine.safety.stop_push = homing.push          # the stops are past the soft limits
        self.record({"run": homing.run, "outcome": "measuring"})
        return {"state": state, "run": homing.run, "session": homing.describe()}

    def finish(self, homing: Homing) -> None:
        """Control thread, the measurement done: compute, check and store it on a worker thread;
        the estimator takes it between two ticks once it is on disk."""
        m, run = dict(homing.measured), homing.run
        cfg, spine = self.cfg, self.spine

        def job() -> None:
            try:
                cal = compute(m, self.stops, Kinematics(self.urdf), cfg.robot_id, homing.push)
            except Exception as e:          # ValueError: not lying at rest; anything else is a defect
                log.warning("calibration: the measurement gives no calibration: %s", e,
                            exc_info=not isinstance(e, ValueError))
                self.record({"run": run, "outcome": "failed", "reason": f"{type(e).__name__}: {e}"})
                return
            found = {"hip_offset_deg": cal.hip_offset_deg, "knee_offset_deg": cal.knee_offset_deg,
                     "pitch_bias_deg": cal.pitch_bias_deg}
            bad = cal.implausible(cfg.calibration.max_offset_deg, cfg.calibration.max_bias_deg)
            if bad is not None:
                log.warning("calibration refused: %s: %s", *bad)
                self.record({"run": run, "outcome": "refused", "reason": f"{bad[0]}: {bad[1]}", **found})
                return
            try:
                save_calibration(self.path, cal)
            except OSError as e:
                self.record({"run": run, "outcome": "failed", "reason": f"{self.path}: cannot write ({e})", **found})
                return
            spine.submit(lambda: (self._apply(cal), self.record({"run": run, "outcome": "stored",
                                                                  "file": str(self.path), **found})))
            log.info("calibration stored in %s: %s", self.path, found)

        self._writer = Writer("calibration")
        self._writer.put(job)
        self._writer.close()

    def join(self, timeout: float = 10.0) -> bool:
        """Wait for the last run's worker (tests, shutdown)."""
        return self._writer is None or self._writer.join(timeout)
