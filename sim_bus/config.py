"""The simulated robot's configuration: `config/robot.toml`'s simulator tables on the robot's model.

`load_robot_config()` validates the whole file once (file and key named on any error) and returns
a frozen `RobotConfig`; the physics and sensor models take the parts they need. The robot itself
(the URDF, u_max, the encoders, the joint stops' stiffness) is `standup.model.robot`'s, read through
`load_robot_model`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from standup.config import default_path
from standup.config.loader import ConfigError, bounded, load_toml
from standup.model.robot import UrdfModel, load_robot_model


@dataclass(frozen=True)
class Physics:
    dt: float = bounded(1e-5, 0.01)
    substeps: int = bounded(1, 100)
    gravity: float = bounded(0.0, 30.0)


@dataclass(frozen=True)
class Contact:
    enabled: bool
    points: tuple[str, ...]
    normal_stiffness: float = bounded(1e2, 1e7)
    normal_damping: float = bounded(0.0, 1e5)
    tangential_stiffness: float = bounded(1e2, 1e7)
    tangential_damping: float = bounded(0.0, 1e5)
    friction: float = bounded(0.0, 5.0)

    def validate(self) -> None:
        if not self.points:
            raise ValueError("contact.points: at least one contact point is needed")


@dataclass(frozen=True)
class JointStops:
    stiffness: float = bounded(0.0, 1e5)
    damping: float = bounded(0.0, 1e3)


@dataclass(frozen=True)
class JointFriction:
    viscous: float = bounded(0.0, 100.0)      # N m s/rad
    coulomb: float = bounded(0.0, 24.0)       # N m


@dataclass(frozen=True)
class Joints:
    hip: JointFriction
    knee: JointFriction


@dataclass(frozen=True)
class MassScale:
    """Each link's mass (and inertia, same radius of gyration) times this, against the URDF's
    Table 3.3 values: a robot that is not the one the learner was trained on. Optional in
    robot.toml (absent: 1.0 each, the robot as modelled; config/robot-real.toml sets it)."""

    link1: float = bounded(0.1, 10.0, default=1.0)
    link2: float = bounded(0.1, 10.0, default=1.0)
    link3: float = bounded(0.1, 10.0, default=1.0)


@dataclass(frozen=True)
class FrictionModel:
    coulomb_velocity: float = bounded(1e-4, 10.0, lo_open=True)


@dataclass(frozen=True)
class Encoder:
    """counts_per_rev: counts per joint revolution. zero_offset_deg: [hip, knee], deg: what the
    encoder reports when the joint is straight (a zero set off when it was mounted), added to
    every true angle. Optional in robot.toml (absent: 0, 0, the encoders zeroed as modelled):
    the daemon's calibration (daemon/sessions/calibration.py) measures and removes it."""

    counts_per_rev: int = bounded(16, 2**24)
    zero_offset_deg: tuple[float, float] = bounded(-30.0, 30.0, default=(0.0, 0.0))


@dataclass(frozen=True)
class Inclinometer:
    bandwidth_hz: float = bounded(0.1, 1e4)
    pitch_noise_deg: float = bounded(0.0, 10.0)
    pitch_bias_deg: float = bounded(-45.0, 45.0)
    rate_noise_deg_s: float = bounded(0.0, 100.0)
    rate_bias_deg_s: float = bounded(-100.0, 100.0)


@dataclass(frozen=True)
class Sensors:
    encoder: Encoder
    inclinometer: Inclinometer


@dataclass(frozen=True)
class Start:
    pitch_deg: float = bounded(0.0, 180.0)
    settle_time: float = bounded(0.0, 10.0)


@dataclass(frozen=True)
class RobotConfig:
    urdf: str
    torque_limit: float = bounded(0.0, 200.0, lo_open=True)
    physics: Physics
    contact: Contact
    joint_stops: JointStops
    joints: Joints
    friction_model: FrictionModel
    sensors: Sensors
    start: Start
    mass_scale: MassScale = MassScale()
    model: UrdfModel | None = field(default=None, init=False)  # from the URDF, not from TOML

    def with_model(self, model: UrdfModel) -> "RobotConfig":
        new = dataclasses.replace(self)
        object.__setattr__(new, "model", model)
        return new


def load_robot_config(path: str | Path | None = None) -> RobotConfig:
    """Load robot.toml (default: the bundled one) and the URDF it names; validate both."""
    path = Path(path) if path is not None else default_path("robot.toml")
    cfg = load_toml(path, RobotConfig)
    model = load_robot_model(path).urdf
    for p in cfg.contact.points:
        if p not in model.frames:
            raise ConfigError(path, "contact.points", f"{p!r} is not a frame of {model.path.name} "
                              f"(frames: {', '.join(sorted(model.frames))})")
    return cfg.with_model(model)


