"""sim.toml's loader: the simulated robot's file (its robot.toml, physics, bus, CAN nodes,
[realtime]) for `standup sim`, `standup run` and `standup demo`. A module of its own, apart
from daemon/cli/sim.py, so that building the command line imports no physics."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from standup.config import default_path
from standup.config.loader import bounded, choice, load_toml
from standup.daemon.runtime.realtime import RealtimeConfig
from standup.drivers.bus import BusConfig
from standup.sim_bus.config import load_robot_config
from standup.sim_bus.mujoco_physics import MujocoConfig
from standup.sim_bus.nodes import NodesConfig, SimConfig


@dataclass(frozen=True)
class SimRealtime(RealtimeConfig):
    """[realtime] of sim.toml: the daemon's keys, SCHED_FIFO on by default. The simulated
    robot stands in for hardware that answers a SYNC in microseconds; under the default
    scheduler a busy host delays its answers past the daemon's sensor deadline
    (bench/RESULTS.md, the two-process example)."""

    sched_fifo_priority: int = bounded(0, 99, default=10)


@dataclass(frozen=True)
class SimFile:
    robot: str = "robot.toml"
    physics: str = choice("builtin", "mujoco", default="builtin")
    mujoco: MujocoConfig = field(default_factory=MujocoConfig)
    bus: BusConfig = field(default_factory=BusConfig)
    nodes: NodesConfig = field(default_factory=NodesConfig)
    realtime: SimRealtime = field(default_factory=SimRealtime)


def load_sim_config(path: str | Path | None, interface: str | None = None, channel: str | None = None,
                    timing: str | None = None, port: int | None = None) -> tuple[SimConfig, BusConfig]:
    path = Path(path) if path else default_path("sim.toml")
    f = load_toml(path, SimFile)
    bus = f.bus.override(interface, channel, port)
    nodes = dataclasses.replace(f.nodes, timing=timing) if timing else f.nodes
    return SimConfig(robot=load_robot_config(path.parent / f.robot), nodes=nodes, physics=f.physics,
                     mujoco=f.mujoco, realtime=f.realtime), bus

