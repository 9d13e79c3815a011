"""The robot's one model: its URDF and its own constants, read once, shared by every layer above.

`load_robot_model(robot.toml)` reads the robot's description: the URDF that robot.toml names (three
links, two revolute joints about +-y, the contact frames; `load_urdf`) and the constants the URDF
cannot hold, which the controller needs as much as the simulator does: the motor's torque limit
(u_max, sec. 3.2.3), the encoders' counts per revolution and the stiffness of the mechanical stops
at the URDF's joint limits (the daemon's calibration presses against them). The simulator's own
tables in the same file (physics, contact, friction, sensor noise, the stops' damping) are not read
here: they are `sim_bus.config`'s, and the hardware path (drivers, the daemon) never loads them.
The plain-float chain built from this model is `standup.model.chain.PlanarChain`.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from standup.config import default_path
from standup.config.loader import ConfigError, bounded, from_dict, read_toml

LINKS = ("link3", "link2", "link1")          # from the foot up: shank, thigh, upper body
JOINTS = ("knee", "hip")                      # knee joins link3-link2, hip joins link2-link1
ACTUATED = ("hip", "knee")                    # the order of torque commands everywhere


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
class RobotModel:
    """The robot as every layer sees it: the URDF's links and frames, u_max (N m), the encoder
    resolution (counts per joint revolution) and the joint stops' stiffness (N m/rad)."""

    urdf: UrdfModel
    torque_limit: float             # u_max, N m per joint (sec. 3.2.3)
    counts_per_rev: int
    stop_stiffness: float           # N m/rad, robot.toml [joint_stops] stiffness

    @property
    def total_length(self) -> float:
        """L of eq. 3.10 and 3.22, m: the straight robot from the foot centre (midway between the
        toe and heel frames) to the head."""
        from standup.model.chain import PlanarChain

        return PlanarChain(self.urdf).total_length


@dataclass(frozen=True)
class _Encoder:
    counts_per_rev: int = bounded(16, 2**24)


@dataclass(frozen=True)
class _Sensors:
    encoder: _Encoder


@dataclass(frozen=True)
class _JointStops:
    stiffness: float = bounded(0.0, 1e5)


@dataclass(frozen=True)
class _Constants:
    """The part of robot.toml this module reads (the same keys and ranges sim_bus.config checks
    for the whole file)."""

    urdf: str
    torque_limit: float = bounded(0.0, 200.0, lo_open=True)
    sensors: _Sensors | None = None
    joint_stops: _JointStops | None = None


def load_robot_model(path: str | Path | None = None) -> RobotModel:
    """The robot of robot.toml (default: the bundled one): its URDF and constants, validated (the
    file and the key are named on any error)."""
    path = Path(path) if path is not None else default_path("robot.toml")
    data = read_toml(path)
    sensors = data.get("sensors")
    picked: dict[str, Any] = {k: data[k] for k in ("urdf", "torque_limit") if k in data}
    if isinstance(sensors, dict) and "encoder" in sensors:
        enc = sensors["encoder"]
        # the counts only: the rest of the table (a simulated encoder's zero offset) is the
        # simulated robot's, checked by sim_bus.config
        picked["sensors"] = {"encoder": {k: v for k, v in enc.items() if k == "counts_per_rev"}
                             if isinstance(enc, dict) else enc}
    stops = data.get("joint_stops")
    if isinstance(stops, dict) and "stiffness" in stops:
        picked["joint_stops"] = {"stiffness": stops["stiffness"]}     # the damping is the simulator's
    c = from_dict(_Constants, picked, path)
    if c.sensors is None:
        raise ConfigError(path, "sensors.encoder", "missing (required)")
    if c.joint_stops is None:
        raise ConfigError(path, "joint_stops.stiffness", "missing (required)")
    return RobotModel(load_urdf((path.parent / c.urdf).resolve()), c.torque_limit, c.sensors.encoder.counts_per_rev,
                      c.joint_stops.stiffness)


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
    for fixed, j in joints.items():
        if j.get("type") != "fixed":
            continue
        parent_el = j.find("parent")
        child_el = j.find("child")
        pname = None if parent_el is None else parent_el.get("link")
        if pname is None or pname not in LINKS:
            raise ConfigError(path, f"joint[{fixed}]/parent@link", f"expected one of {', '.join(LINKS)}")
        origin = j.find("origin")
        xyz = _vec(path, f"joint[{fixed}]/origin@xyz", None if origin is None else origin.get("xyz"))
        if abs(xyz[1]) > 1e-12:
            raise ConfigError(path, f"joint[{fixed}]/origin@xyz", "frames must lie in the x-z plane (y = 0)")
        cname = None if child_el is None else child_el.get("link")
        if cname is None or cname not in links:
            raise ConfigError(path, f"joint[{fixed}]/child@link", f"{cname!r} is not a link of this URDF")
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
