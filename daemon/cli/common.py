"""What several sub-commands share: argparse types, the bus and Ray flags, logging. The
standard library only, as every sub-command module imports it when the parser is built."""

from __future__ import annotations

import argparse


def count(lo: int):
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


def port(text: str) -> int:
    """An argparse type: a UDP port, 1-65535."""
    try:
        n = int(text)
    except ValueError:
        n = None
    if n is None or not 1 <= n <= 65535:
        raise argparse.ArgumentTypeError(f"expected a UDP port 1-65535, got {text!r}")
    return n


def bus_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--interface", help="python-can interface, overriding the config's [bus]")
    p.add_argument("--channel", help="bus channel, overriding the config's [bus]")
    p.add_argument("--port", type=port, help="udp_multicast UDP port, overriding the config's [bus] port")
    p.add_argument("--timing", choices=("realtime", "lockstep"), help="override the config's timing")


def bus_override(args: argparse.Namespace):
    """The daemon config's [bus] with --interface, --channel, --port applied; None if none given."""
    if args.interface is None and args.channel is None and args.port is None:
        return None
    from standup.daemon.runtime.config import load_daemon_config
    cfg, _ = load_daemon_config(args.config)
    return cfg.bus.override(args.interface, args.channel, args.port)


def ray_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--ray", nargs="?", const="local", metavar="ADDRESS",
                   help="run the seeds as Ray tasks: alone, on a Ray started here (or the cluster RAY_ADDRESS "
                        "names, if set); with an address (host:6379, auto), on that cluster, whose every node "
                        "must see --out at the same path (default: local processes, no Ray needed)")
    p.add_argument("--workers", type=count(1),
                   help="seeds running at once (default: one per CPU here; with --ray, all, as the "
                        "cluster's CPUs allow)")


def setup_logging(quiet: bool = False) -> None:
    """Log lines to stderr; `quiet`: warnings and errors only (the demo prints its own)."""
    import logging
    logging.basicConfig(level=logging.WARNING if quiet else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
