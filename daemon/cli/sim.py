"""`standup sim`: the simulated robot serving a CAN bus, as its own process."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

from standup.config import default_path
from standup.config.loader import bounded, choice, load_toml
from standup.daemon.runtime import realtime
from standup.daemon.runtime.realtime import RealtimeConfig
from standup.drivers.bus import BusConfig
from standup.sim_bus.config import load_robot_config
from standup.sim_bus.mujoco_physics import MujocoConfig
from standup.sim_bus.nodes import NodesConfig, SimConfig, run_sim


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


def main(args) -> int:
    sim, bus = load_sim_config(args.config, args.interface, args.channel, args.timing, args.port)
    where = f"{bus.interface}:{bus.channel}" + (f" port {bus.port}" if bus.interface == "udp_multicast" else "")
    realtime.apply(sim.realtime, "standup sim: real-time setting")
    print(f"standup sim: serving {where} ({sim.nodes.timing}); Ctrl-C stops", flush=True)
    stats = run_sim(sim, bus)
    if args.json:
        print(json.dumps(stats))
    else:
        print(f"standup sim: stopped after {stats['syncs']} SYNCs, {stats['steps']} physics steps, "
              f"{stats['commands_accepted']} commands accepted, watchdog trips {stats['watchdog_trips']}")
    return 0
