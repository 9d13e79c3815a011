"""The `standup` command line: one console script, one sub-command per job."""

from __future__ import annotations

import argparse
import os
import sys

from standup.config.loader import ConfigError
from standup.daemon.cli import view  # the standard library only: no cost to the other commands


def _count(lo: int):
    """An argparse type: a whole number >= lo."""
    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if n < lo:
            raise argparse.ArgumentTypeError(f"expected a number >= {lo}, got {n}")
        return n
    return parse


def _port(text: str) -> int:
    """An argparse type: a UDP port, 1-65535."""
    try:
        n = int(text)
    except ValueError:
        n = None
    if n is None or not 1 <= n <= 65535:
        raise argparse.ArgumentTypeError(f"expected a UDP port 1-65535, got {text!r}")
    return n


def _demo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the simulated robot, the daemon and the bundled weights: stand-up trials "
                                    "with on-line learning",
                       description="Start the simulated robot on a private bus and the daemon with the weights "
                                   "bundled in the package; run a learning session (stand-up trials with on-line "
                                   "learning, the daemon's reset in between), one line per trial, a table at the "
                                   "end, a Rerun recording. Ctrl-C stops it cleanly.")
    p.add_argument("--out", default=view.DEMO_OUT, help="directory for the recording and the session (default: %(default)s)")
    p.add_argument("--trials", type=_count(1), default=10, help="trials at most (default: %(default)s)")
    p.add_argument("--successes", type=_count(0), default=3,
                   help="end at this stand-up; 0: run all the trials (default: %(default)s)")
    p.add_argument("--timing", choices=("lockstep", "realtime"), default="lockstep",
                   help="lockstep: as fast as the machine goes; realtime: the robot's 1 kHz (default: %(default)s)")
    p.add_argument("--weights", help="weights to start from (default: the bundled config/demo-weights.npz)")
    p.add_argument("--schedule", choices=("demo", "thesis", "none"), default="demo",
                   help="exploration noise: demo = sigma 0.05 throughout; thesis = daemon.toml's [learning] "
                        "(sec. 3.4: sigma 0.3 -> 0.05 over 150 trials); none = sigma 0 (default: %(default)s)")
    p.add_argument("--frozen", action="store_true",
                   help="learn nothing: an evaluation of the weights ([learning] learn = false)")
    p.add_argument("--resume", action="store_true",
                   help="continue the newest session under --out from its last checkpoint")
    p.add_argument("--max-turnovers", type=_count(0), default=1000,
                   help="times the demo turns a robot lying on its back over by hand (default: %(default)s)")
    p.add_argument("--config", help="daemon.toml (default: the bundled one)")
    p.add_argument("--sim-config", help="sim.toml of the simulated robot, e.g. config/sim-real.toml "
                                        "(default: the bundled one)")

    def run(args: argparse.Namespace) -> int:
        from standup.daemon.cli import demo
        return demo.main(args)

    p.set_defaults(func=run)


def _bus_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--interface", help="python-can interface, overriding the config's [bus]")
    p.add_argument("--channel", help="bus channel, overriding the config's [bus]")
    p.add_argument("--port", type=_port, help="udp_multicast UDP port, overriding the config's [bus] port")
    p.add_argument("--timing", choices=("realtime", "lockstep"), help="override the config's timing")


def _daemon(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("daemon", help="the controller daemon (real robot or simulated robot on a bus)",
                       description="Run the 1 kHz control loop against the robot on the configured CAN bus. "
                                   "SIGTERM/SIGINT stop it with zero torque; SIGHUP reloads [safety] and [controller].")
    p.add_argument("--config", help="daemon.toml (default: the bundled one)")
    _bus_flags(p)

    def run(args: argparse.Namespace) -> int:
        from standup.daemon.runtime import service as dmain
        bus = _bus_override(args)
        prep = dmain.prepare(args.config, bus=bus, timing=args.timing)
        _logging()
        return _run_with_services(prep)

    p.set_defaults(func=run)


def _sim(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="the simulated robot serving a CAN bus",
                       description="Serve the simulated robot's CAN nodes (encoders, inclinometer, motor driver) "
                                   "on a bus until SIGINT/SIGTERM.")
    p.add_argument("--config", help="sim.toml (default: the bundled one)")
    p.add_argument("--json", action="store_true", help="print the final counts as JSON")
    _bus_flags(p)

    def run(args: argparse.Namespace) -> int:
        from standup.daemon.cli import sim as simcmd
        return simcmd.main(args)

    p.set_defaults(func=run)


def _run(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="a local session: the simulated robot and the daemon in one process",
                       description="Start the simulated robot on a private virtual bus and the daemon driving it. "
                                   "The simulator answers each SYNC on the daemon's own thread and steps once per "
                                   "SYNC, so the daemon's clock sets the pace.")
    p.add_argument("--config", help="daemon.toml (default: the bundled one)")
    p.add_argument("--sim-config", help="sim.toml (default: the bundled one)")
    p.add_argument("--timing", choices=("realtime", "lockstep"), help="override the daemon's timing")

    def run(args: argparse.Namespace) -> int:
        from standup.daemon.cli import sim as simcmd
        from standup.daemon.runtime import service as dmain
        from standup.drivers.bus import open_bus
        from standup.sim_bus.nodes import SimNodes

        sim, bus = simcmd.load_sim_config(args.sim_config, "loopback", f"standup-run-{os.getpid()}", "lockstep")
        prep = dmain.prepare(args.config, bus=bus, timing=args.timing)
        _logging()
        # The simulated robot answers each SYNC on the control thread itself (no thread
        # hand-offs, no GIL contention): it steps once per SYNC, so the daemon sets the pace.
        nodes = SimNodes(sim.make_robot(), open_bus(bus), sim.nodes)
        same = f" --config {args.config}" if args.config else ""     # ctl finds the daemon from its config
        try:
            return _run_with_services(prep, local=nodes, when_ready=lambda spine: _next_steps(spine, same))
        finally:
            nodes.port.close()

    p.set_defaults(func=run)


def _next_steps(spine, flags: str) -> None:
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


def _run_with_services(prep, local=None, when_ready=None) -> int:
    """run_daemon with the Zenoh remote and Rerun telemetry attached ([zenoh], [telemetry]).
    `when_ready(spine)`: called once, on a thread of its own, when the robot answers."""
    import threading
    import time

    from standup.daemon.remote.server import Services
    from standup.daemon.runtime import service as dmain
    services = Services(prep.cfg, prep.path.parent)

    def attach(spine) -> None:
        services.attach(spine)
        if when_ready is not None:
            def wait() -> None:
                while not spine.ready:       # set by the control thread; a daemon thread, gone at exit
                    time.sleep(0.05)
                when_ready(spine)
            threading.Thread(target=wait, name="standup-ready", daemon=True).start()

    try:
        return dmain.run_daemon(prep, spine_ready=attach, local=local)
    finally:
        services.close()


def _ctl(sub: argparse._SubParsersAction) -> None:
    from standup.daemon.cli import ctl
    ctl.add_parser(sub)


def _ray_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--ray", nargs="?", const="local", metavar="ADDRESS",
                   help="run the seeds as Ray tasks: alone, on a Ray started here (or the cluster RAY_ADDRESS "
                        "names, if set); with an address (host:6379, auto), on that cluster, whose every node "
                        "must see --out at the same path (default: local processes, no Ray needed)")
    p.add_argument("--workers", type=_count(1),
                   help="seeds running at once (default: one per CPU here; with --ray, all, as the "
                        "cluster's CPUs allow)")


def _train(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="learn to stand up in simulation: independent seeds in parallel",
                       description="Run the hierarchical learner (sec. 3.2) on the simulated robot for several seeds "
                                   "in parallel, in local processes or as Ray tasks; per-trial records, weights, "
                                   "and learning curves in OUT. Started again with the same OUT, each seed resumes "
                                   "from its checkpoint. Ctrl-C stops every seed.")
    p.add_argument("--config", help="train.toml (default: the bundled one)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--seeds", type=_count(1), default=1, help="number of seeds (default: %(default)s)")
    p.add_argument("--first-seed", type=_count(0), default=0,
                   help="the first seed's number; the others follow it (default: %(default)s: seeds 0, 1, ...)")
    _ray_option(p)
    p.add_argument("--trials", type=_count(1), help="override the config's trials per seed")
    p.add_argument("--init", help="start every seed from these weights (transfer)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")

    def run(args: argparse.Namespace) -> int:
        from standup.daemon.training import train as traincmd
        return traincmd.main(args)

    p.set_defaults(func=run)


def _sweep(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sweep", help="search learner and schedule parameters: seeds per point, a table, a plot",
                       description="Train every point of a grid or random search over training parameters "
                                   "(CONFIG.toml: the training config, the parameters and their values, seeds "
                                   "per point; see config/sweep-route-sigma.toml), then write the results table "
                                   "(results.csv, results.json) and the measure against each parameter "
                                   "(sweep.png) in OUT. Started again with the same OUT, finished seeds are read "
                                   "back and the others resume from their checkpoints.")
    p.add_argument("config", help="the sweep's TOML file")
    p.add_argument("--out", help="output directory (default: runs/sweep-<CONFIG without .toml>)")
    _ray_option(p)
    p.add_argument("--trials", type=_count(1), help="override the sweep's trials per seed")
    p.add_argument("--seeds", type=_count(1), help="override the sweep's seeds per point")
    p.add_argument("--json", action="store_true", help="print the results as JSON")

    def run(args: argparse.Namespace) -> int:
        from standup.daemon.training import sweep as sweepcmd
        return sweepcmd.main(args)

    p.set_defaults(func=run)


def _bus_override(args: argparse.Namespace):
    if args.interface is None and args.channel is None and args.port is None:
        return None
    from standup.daemon.runtime.config import load_daemon_config
    cfg, _ = load_daemon_config(args.config)
    return cfg.bus.override(args.interface, args.channel, args.port)


def _logging(quiet: bool = False) -> None:
    """Log lines to stderr; `quiet`: warnings and errors only (the demo prints its own)."""
    import logging
    logging.basicConfig(level=logging.WARNING if quiet else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def _view(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("view", help="open recordings in the Rerun viewer (or serve them to a browser)",
                       description="Open .rrd recordings in the Rerun viewer. With no file: the newest .rrd in "
                                   f"{view.DEMO_OUT}/ (standup demo's default --out) or in the daemon config's "
                                   "[telemetry] dir (runs/ with the bundled daemon.toml), relative to the working "
                                   "directory. Without a display, or with --web, serve the web viewer and the "
                                   "recordings instead, on 127.0.0.1 unless --bind says otherwise, and print the "
                                   "URL to open in a browser.")
    p.add_argument("recordings", nargs="*", help=f".rrd files (default: the newest in {view.DEMO_OUT}/ or the "
                                                 "[telemetry] dir)")
    p.add_argument("--config", help="daemon.toml whose [telemetry] dir is searched (default: the bundled one)")
    p.add_argument("--web", action="store_true", help="serve the web viewer (headless machines)")
    p.add_argument("--bind", type=view.bind_address, default="127.0.0.1", metavar="ADDR",
                   help="address the web viewer and the data server listen on (default: %(default)s, this "
                        "machine only; 0.0.0.0: every interface)")
    p.add_argument("--web-port", type=_port, default=9090, help="the web viewer's HTTP port (default: %(default)s)")
    p.add_argument("--data-port", type=_port, default=9876,
                   help="the data server's (gRPC) port (default: %(default)s)")
    p.set_defaults(func=view.main)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="standup",
        description="Controller daemon, simulator and learner for a two-joint, three-link robot that learns "
                    "to stand up.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in (_demo, _run, _daemon, _sim, _train, _sweep, _ctl, _view):
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ConfigError as e:
        print(f"standup {args.command}: {e}" if e.not_found else f"standup {args.command}: bad config: {e}",
              file=sys.stderr)
        return 2
    except ValueError as e:          # WeightsError and bad arguments among them
        print(f"standup {args.command}: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
