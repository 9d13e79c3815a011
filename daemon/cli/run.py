"""`standup run`: a local session, the simulated robot on a private bus and the daemon driving
it on the loop's own thread, with the Zenoh remote and Rerun telemetry."""

from __future__ import annotations

import argparse
import os

from standup.daemon.cli.common import setup_logging


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="a local session: the simulated robot and the daemon in one process",
                       description="Start the simulated robot on a private virtual bus and the daemon driving it. "
                                   "The simulator answers each SYNC on the daemon's own thread and steps once per "
                                   "SYNC, so the daemon's clock sets the pace.")
    p.add_argument("--config", help="daemon.toml (default: the bundled one)")
    p.add_argument("--sim-config", help="sim.toml (default: the bundled one)")
    p.add_argument("--timing", choices=("realtime", "lockstep"), help="override the daemon's timing")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from standup.daemon.cli.daemon import run_with_services
    from standup.daemon.cli.sim_config import load_sim_config
    from standup.daemon.runtime import service as dmain
    from standup.drivers.bus import open_bus
    from standup.sim_bus.nodes import SimNodes

    sim, bus = load_sim_config(args.sim_config, "loopback", f"standup-run-{os.getpid()}", "lockstep")
    prep = dmain.prepare(args.config, bus=bus, timing=args.timing)
    setup_logging()
    # The simulated robot answers each SYNC on the control thread itself (no thread
    # hand-offs, no GIL contention): it steps once per SYNC, so the daemon sets the pace.
    nodes = SimNodes(sim.make_robot(), open_bus(bus), sim.nodes)
    same = f" --config {args.config}" if args.config else ""     # ctl finds the daemon from its config
    try:
        return run_with_services(prep, local=nodes, when_ready=lambda spine: next_steps(spine, same))
    finally:
        nodes.port.close()


def next_steps(spine, flags: str) -> None:
    """Say, once, what a person does next with a daemon that is up: it waits in IDLE (or ARMED
    with arm_on_start) for commands that nothing in the terminal asks for. `flags`: what each
    `standup ctl` needs to find this daemon."""
    from standup.daemon.runtime.states import State

    def ctl(cmd: str) -> str:
        return f"`standup ctl {cmd}{flags}`"
    state = spine.sm.state
    arm = f"{ctl('arm')} (motors on), then " if state is State.IDLE else ""
    print(f"standup run: the robot answers, the daemon is {state.value}. Next, from another shell: {arm}"
          f"{ctl('start')} (a posture-sequence trial; --sequence to choose it) or {ctl('load NAME.npz')} and "
          f"{ctl('start --learning')} (a learning session); {ctl('status')} shows where it is. Ctrl-C stops.",
          flush=True)
