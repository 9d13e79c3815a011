"""The simulated robot's configuration: `config/robot.toml` plus the URDF it names.

`load_robot_config()` validates both once (file and key named on any error) and returns a frozen
`RobotConfig`; the physics and sensor models take the parts they need.
"""

from __future__ import annotations

import dataclasses
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

from standup.config import default_path
from standup.config.loader import ConfigError, bounded, load_toml

LINKS = ("link3", "link2", "link1")          # from the foot up: shank, thigh, upper body
JOINTS = ("knee", "hip")                      # knee joins link3-link2, hip joins link2-link1
ACTUATED = ("hip", "knee")                    # the order of torque commands everywhere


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
    the daemon's calibration (daemon/calibration.py) measures and removes it."""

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
class LinkParams:
    """One link of the URDF as the physics sees it: length along local +z, mass, inertia about
    the centre of mass about the joint axis (y), centre of mass along local z."""

    name: str
    length: float
    mass: float
    inertia: float
    com: float


@dataclass(frozen=True)
class UrdfModel:
    path: Path
    links: tuple[LinkParams, ...]             # LINKS order
    joint_axis_sign: tuple[float, float]      # knee, hip: +1 about +y, -1 about -y
    joint_limit: tuple[float, float]          # knee, hip: symmetric limit in rad
    frames: dict[str, tuple[str, float, float]]  # frame -> (link, x, z) in the link's frame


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
    urdf_path = (path.parent / cfg.urdf).resolve()
    model = load_urdf(urdf_path)
    for p in cfg.contact.points:
        if p not in model.frames:
            raise ConfigError(path, "contact.points", f"{p!r} is not a frame of {urdf_path.name} "
                              f"(frames: {', '.join(sorted(model.frames))})")
    return cfg.with_model(model)


def _num(file: Path, key: str, text: str | None, lo: float | None = None, lo_open: bool = False) -> float:
    if text is None:
        raise ConfigError(file, key, "missing (required)")
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(file, key, f"expected a number, got {text!r}") from None
    if not math.isfinite(value) or (lo is not None and (value < lo or (lo_open and value == lo))):
        raise ConfigError(file, key, f"{text!r} is out of range ({'>' if lo_open else '>='} {lo})")
    return value


def _vec(file: Path, key: str, text: str | None, default: str | None = None) -> tuple[float, float, float]:
    text = text if text is not None else default
    if text is None:
        raise ConfigError(file, key, "missing (required)")
    parts = text.split()
    if len(parts) != 3:
        raise ConfigError(file, key, f"expected 3 numbers, got {text!r}")
    return tuple(_num(file, key, p) for p in parts)  # type: ignore[return-value]


def load_urdf(path: str | Path) -> UrdfModel:
    """Read the planar robot's parameters from its URDF, checking what the physics relies on:
    the three links and two revolute joints about +-y, positive masses and inertias, links
    stacked along local +z, contact frames in the x-z plane."""
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except FileNotFoundError:
        raise ConfigError(path, "-", "file not found") from None
    except ET.ParseError as e:
        raise ConfigError(path, "-", f"not valid XML ({e})") from None
    links = {el.get("name"): el for el in root.findall("link")}
    joints = {el.get("name"): el for el in root.findall("joint")}
    for name in LINKS:
        if name not in links:
            raise ConfigError(path, f"link[{name}]", "missing (required)")
    for name in JOINTS:
        if name not in joints:
            raise ConfigError(path, f"joint[{name}]", "missing (required)")
    # Joint origin offsets give each link's length (the next joint sits at its end).
    lengths: dict[str, float] = {}
    signs, limits = [], []
    for jname, parent, child in (("knee", "link3", "link2"), ("hip", "link2", "link1")):
        j = joints[jname]
        key = f"joint[{jname}]"
        if j.get("type") != "revolute":
            raise ConfigError(path, f"{key}@type", f"expected 'revolute', got {j.get('type')!r}")
        for tag, want in (("parent", parent), ("child", child)):
            el = j.find(tag)
            if el is None or el.get("link") != want:
                raise ConfigError(path, f"{key}/{tag}@link", f"expected {want!r}")
        origin = j.find("origin")
        xyz = _vec(path, f"{key}/origin@xyz", None if origin is None else origin.get("xyz"))
        rpy = _vec(path, f"{key}/origin@rpy", None if origin is None else origin.get("rpy"), "0 0 0")
        if abs(xyz[0]) > 1e-12 or abs(xyz[1]) > 1e-12 or xyz[2] <= 0 or any(abs(a) > 1e-12 for a in rpy):
            raise ConfigError(path, f"{key}/origin", "the joint must sit on the parent's +z axis, unrotated")
        lengths[parent] = xyz[2]
        axis_el = j.find("axis")
        axis = _vec(path, f"{key}/axis@xyz", None if axis_el is None else axis_el.get("xyz"))
        if abs(axis[0]) > 1e-12 or abs(axis[2]) > 1e-12 or abs(abs(axis[1]) - 1.0) > 1e-9:
            raise ConfigError(path, f"{key}/axis@xyz", f"expected 0 1 0 or 0 -1 0 (planar robot), got {axis}")
        signs.append(1.0 if axis[1] > 0 else -1.0)
        lim = j.find("limit")
        if lim is None:
            raise ConfigError(path, f"{key}/limit", "missing (required)")
        lower = _num(path, f"{key}/limit@lower", lim.get("lower"), -math.pi)
        upper = _num(path, f"{key}/limit@upper", lim.get("upper"), 0.0, lo_open=True)
        if abs(lower + upper) > 1e-9 or upper > math.pi:
            raise ConfigError(path, f"{key}/limit", "expected symmetric limits within +-pi")
        limits.append(upper)
    # Fixed frames: contact points and anything else, expressed in their parent link.
    frames: dict[str, tuple[str, float, float]] = {name: (name, 0.0, 0.0) for name in LINKS}
    for jname, j in joints.items():
        if j.get("type") != "fixed":
            continue
        parent = j.find("parent")
        child = j.find("child")
        pname = None if parent is None else parent.get("link")
        if pname not in LINKS:
            raise ConfigError(path, f"joint[{jname}]/parent@link", f"expected one of {', '.join(LINKS)}")
        origin = j.find("origin")
        xyz = _vec(path, f"joint[{jname}]/origin@xyz", None if origin is None else origin.get("xyz"))
        if abs(xyz[1]) > 1e-12:
            raise ConfigError(path, f"joint[{jname}]/origin@xyz", "frames must lie in the x-z plane (y = 0)")
        cname = None if child is None else child.get("link")
        if cname not in links:
            raise ConfigError(path, f"joint[{jname}]/child@link", f"{cname!r} is not a link of this URDF")
        frames[cname] = (pname, xyz[0], xyz[2])
    if "head" not in frames:
        raise ConfigError(path, "link[head]", "missing (required: the end of link1)")
    lengths["link1"] = frames["head"][2]
    params = []
    for name in LINKS:
        key = f"link[{name}]/inertial"
        inertial = links[name].find("inertial")
        if inertial is None:
            raise ConfigError(path, key, "missing (required)")
        mass_el = inertial.find("mass")
        mass = _num(path, f"{key}/mass@value", None if mass_el is None else mass_el.get("value"), 0.0, lo_open=True)
        inertia_el = inertial.find("inertia")
        iyy = _num(path, f"{key}/inertia@iyy", None if inertia_el is None else inertia_el.get("iyy"), 0.0, lo_open=True)
        origin = inertial.find("origin")
        com = _vec(path, f"{key}/origin@xyz", None if origin is None else origin.get("xyz"))
        if abs(com[0]) > 1e-12 or abs(com[1]) > 1e-12:
            raise ConfigError(path, f"{key}/origin@xyz", "the centre of mass must lie on the link's z axis")
        params.append(LinkParams(name, lengths[name], mass, iyy, com[2]))
    return UrdfModel(path, tuple(params), (signs[0], signs[1]), (limits[0], limits[1]), frames)
