"""`standup sim`: the simulated robot serving a CAN bus, as its own process."""

from __future__ import annotations

import argparse
import json

from standup.daemon.cli.common import bus_flags


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="the simulated robot serving a CAN bus",
                       description="Serve the simulated robot's CAN nodes (encoders, inclinometer, motor driver) "
                                   "on a bus until SIGINT/SIGTERM.")
    p.add_argument("--config", help="sim.toml (default: the bundled one)")
    p.add_argument("--json", action="store_true", help="print the final counts as JSON")
    bus_flags(p)
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from standup.daemon.cli.sim_config import load_sim_config
    from standup.daemon.runtime import realtime
    from standup.sim_bus.nodes import run_sim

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
