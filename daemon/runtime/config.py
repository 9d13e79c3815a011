"""The daemon's configuration, `config/daemon.toml`: validated once at start-up, before the bus
is opened; unknown keys are errors. Every key is documented in the bundled file."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from standup.config import default_path
from standup.config.loader import bounded, choice, load_toml
from standup.daemon.runtime.realtime import RealtimeConfig
from standup.daemon.runtime.safety import SafetyConfig
from standup.drivers.bus import BusConfig


@dataclass(frozen=True)
class LoopConfig:
    timing: str = choice("realtime", "lockstep", default="realtime")
    dt: float = bounded(1e-4, 0.01, default=0.001)
    learning_period: int = bounded(1, 1000, default=10)
    spin_us: float = bounded(0.0, 2000.0, default=150.0)
    spin_max_us: float = bounded(0.0, 2000.0, default=700.0)
    sensor_deadline_us: float = bounded(50.0, 10_000.0, default=800.0)
    lockstep_deadline: float = bounded(0.001, 60.0, default=2.0)   # s: in lockstep the robot is waited for
    ready_timeout: float = bounded(0.01, 60.0, default=5.0)

    def validate(self) -> None:
        if self.timing == "lockstep":          # the clock never sleeps nor spins
            return
        if self.spin_max_us < self.spin_us:
            raise ValueError(f"spin_max_us ({self.spin_max_us}) must not be below spin_us ({self.spin_us}): "
                             "raise spin_max_us too (equal: a fixed margin)")
        if self.spin_max_us * 1e-6 > self.dt:
            raise ValueError(f"spin_max_us ({self.spin_max_us}) must not exceed the period dt ({self.dt} s): "
                             "set spin_max_us (and spin_us) for this period")


@dataclass(frozen=True)
class EstimatorConfig:
    velocity_cutoff_hz: float = bounded(1.0, 500.0, default=80.0)


@dataclass(frozen=True)
class ControllerConfig:
    initial: str = choice("zero", "damping", "pd_hold", default="damping")
    damping: float = bounded(0.0, 20.0, default=0.5)
    hold_hip_deg: float = bounded(-150.0, 150.0, default=0.0)
    hold_knee_deg: float = bounded(-150.0, 150.0, default=0.0)
    arm_on_start: bool = False


@dataclass(frozen=True)
class SystemdConfig:
    status_period: float = bounded(0.1, 600.0, default=2.0)
    max_stall: float = bounded(0.005, 60.0, default=0.5)


@dataclass(frozen=True)
class ZenohConfig:
    """The remote interface (daemon/remote/server.py, daemon/remote/REMOTE.md)."""

    enabled: bool = True
    config: str = "zenoh.json5"                   # Zenoh session config, relative to this file
    port: int = bounded(0, 65535, default=7447)   # listen on tcp/127.0.0.1:<port>; 0: zenoh.json5's endpoints
    state_rate_hz: float = bounded(1.0, 1000.0, default=100.0)
    command_timeout: float = bounded(0.01, 30.0, default=2.0)   # s to wait for the control thread


@dataclass(frozen=True)
class TelemetryConfig:
    """Rerun recordings and the live viewer (daemon/telemetry/publish.py)."""

    enabled: bool = True
    dir: str = "runs"                             # per-session .rrd files; relative to the working directory
    record: bool = True                           # write <dir>/<robot_id>-<date>.rrd
    connect: str = ""                             # gRPC URL of a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy
    serve_port: int = bounded(0, 65535, default=0)   # serve a viewer's gRPC stream on this port; 0: off
    every: int = bounded(1, 1000, default=10)     # record every n-th tick (10: 100 Hz)
    queue: int = bounded(100, 1_000_000, default=10_000)   # rows buffered between the threads
    batch: int = bounded(1, 100_000, default=100)          # rows per send_columns call
    flush_period: float = bounded(0.01, 10.0, default=0.2)  # s: flush a partial batch after this


@dataclass(frozen=True)
class LearningConfig:
    """Learning sessions on the robot (daemon/sessions/session.py): sec. 3.4's parameters applied to the
    loaded learner, the session's files, and the reset between trials."""

    weights: str = ""                             # loaded into the learner at start-up (relative: to this file); "": none
    sessions_dir: str = "runs/sessions"           # one directory per session; relative to the working directory
    weights_dir: str = "runs/weights"             # cmd/load and cmd/save name files here, nowhere else (relative: to the cwd)
    trials: int = bounded(1, 100_000, default=200)              # per session (sec. 3.4: up to 200)
    stop_after_successes: int = bounded(0, 100_000, default=5)  # Fig. 3.17: ended at the 5th stand-up; 0: never
    checkpoint_every: int = bounded(1, 10_000, default=1)       # trials between checkpoints
    keep_checkpoints: int = bounded(1, 1000, default=5)         # the newest N are kept
    learn: bool = True                                          # false: the learner runs frozen, without noise (an evaluation)
    alpha_c: float = bounded(0.0, 1.0, default=0.05)            # critic learning rate per step (sec. 3.4)
    alpha_a: float = bounded(0.0, 1.0, default=0.05)            # actor learning rate per step (sec. 3.4)
    sigma1: float = bounded(0.0, 10.0, default=0.3)             # eq. 3.21, initial noise (sec. 3.4)
    sigma2: float = bounded(0.0, 10.0, default=0.05)            # eq. 3.21, final noise (sec. 3.4)
    m1: int = bounded(0, 100_000, default=0)                    # eq. 3.21, trials (sec. 3.4)
    m2: int = bounded(1, 100_000, default=150)
    linear_spread: float = bounded(0.0, 10.0, default=0.0)      # the linear term's exploration on the robot, at most (gain units)
    guard_window: int = bounded(0, 10_000, default=5)          # sessions/guard.py: rolling stand-up rate over N trials; 0: off
    guard_margin: float = bounded(0.0, 1.0, default=0.1)        # fall back to the best weights this far below their rate
    guard_shrink: float = bounded(0.0, 1.0, default=0.5)        # the exploration's factor at each fallback
    guard_min_stand_ups: int = bounded(0, 10_000, default=2)    # the best window's stand-ups before it is fallen back to
    guard_drop_after: int = bounded(0, 10_000, default=3)       # restored windows in a row below that: the best is dropped
    lying_theta_m_deg: float = bounded(10.0, 89.0, default=70.0)   # lying (front) beyond this theta_m
    rest_rate_deg_s: float = bounded(0.1, 90.0, default=6.0)       # at rest: every rate below this ...
    rest_time: float = bounded(0.0, 60.0, default=1.0)             # ... for this long, s
    reset_speed_deg_s: float = bounded(1.0, 180.0, default=20.0)   # joint goal speed while resetting
    reset_hold: float = bounded(0.0, 10.0, default=1.0)            # s at each lay-down posture
    reset_timeout: float = bounded(1.0, 600.0, default=60.0)       # s; a reset that takes longer ends the session

    def validate(self) -> None:
        if self.m1 >= self.m2:
            raise ValueError(f"expected m1 < m2 (eq. 3.21), got m1={self.m1}, m2={self.m2}")
        if self.guard_window and self.guard_min_stand_ups > self.guard_window:
            raise ValueError(f"expected guard_min_stand_ups <= guard_window, got "
                             f"{self.guard_min_stand_ups} > {self.guard_window}")


@dataclass(frozen=True)
class CalibrationConfig:
    """The robot's calibration (daemon/sessions/calibration.py): encoder zero offsets homed against the
    mechanical stops and the inclinometer's bias at rest, measured by cmd/calibrate, kept in
    `file` and applied by the estimator from start-up on."""

    file: str = "runs/calibration/{robot_id}.json"              # per robot ({robot_id}: daemon.toml's); relative: to the cwd
    push_torque: float = bounded(0.5, 10.0, default=4.0)        # N m against each stop (penetration push/k)
    seek_speed_deg_s: float = bounded(1.0, 90.0, default=20.0)  # joint goal speed towards a stop and back
    settle_time: float = bounded(0.1, 10.0, default=1.0)        # s at rest before each measurement
    average_time: float = bounded(0.05, 10.0, default=0.5)      # s each measurement is averaged over
    timeout: float = bounded(5.0, 600.0, default=120.0)         # s; a calibration taking longer ends, nothing stored
    max_offset_deg: float = bounded(0.1, 30.0, default=15.0)    # |offset| beyond this: implausible, refused
    max_bias_deg: float = bounded(0.1, 30.0, default=5.0)       # |pitch bias| beyond this: implausible, refused


@dataclass(frozen=True)
class PlausibilityConfig:
    """What the robot's sensors can physically report (drivers/devices.py): a reading implying
    more is refused and counted, as is a rolling counter that skips more than
    `max_counter_delta` (frames lost between: fewer are only counted)."""

    max_joint_speed_deg_s: float = bounded(10.0, 100_000.0, default=2300.0)   # 40 rad/s
    max_pitch_rate_deg_s: float = bounded(10.0, 100_000.0, default=1700.0)    # 30 rad/s
    max_counter_delta: int = bounded(1, 7, default=3)


@dataclass(frozen=True)
class DaemonConfig:
    robot_id: str = "standup"
    robot: str = "robot.toml"                     # relative to this file
    bus: BusConfig = field(default_factory=BusConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    realtime: RealtimeConfig = field(default_factory=RealtimeConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    plausibility: PlausibilityConfig = field(default_factory=PlausibilityConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    systemd: SystemdConfig = field(default_factory=SystemdConfig)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    telemetry: TelemetryConfig = field(default_factory=TelemetryConfig)
    learning: LearningConfig = field(default_factory=LearningConfig)
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)


def load_daemon_config(path: str | Path | None = None) -> tuple[DaemonConfig, Path]:
    """(config, its path). Bad values raise ConfigError naming file and key."""
    path = Path(path) if path is not None else default_path("daemon.toml")
    return load_toml(path, DaemonConfig), path
