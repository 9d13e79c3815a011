"""`standup daemon`: the controller daemon on the configured CAN bus, with the Zenoh remote and
Rerun telemetry attached."""

from __future__ import annotations

import argparse

from standup.daemon.cli.common import bus_flags, bus_override, setup_logging


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("daemon", help="the controller daemon (real robot or simulated robot on a bus)",
                       description="Run the 1 kHz control loop against the robot on the configured CAN bus. "
                                   "SIGTERM/SIGINT stop it with zero torque; SIGHUP reloads [safety] and [controller].")
    p.add_argument("--config", help="daemon.toml (default: the bundled one)")
    bus_flags(p)
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from standup.daemon.runtime import service as dmain
    bus = bus_override(args)
    prep = dmain.prepare(args.config, bus=bus, timing=args.timing)
    setup_logging()
    return run_with_services(prep)


def run_with_services(prep, local=None, when_ready=None) -> int:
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
