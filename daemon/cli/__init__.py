"""The `standup` command line: one console script, one sub-command per job, each in the module of
its name (daemon/cli/<command>.py: its parser, `add_parser`, and what it runs). The modules import
what their command needs when it runs, so that building the parser costs none of it."""

from __future__ import annotations

import argparse
import sys

from standup.config.loader import ConfigError
from standup.daemon.cli import ctl, daemon, demo, run, sim, sweep, train, view

# the sub-commands, in the order `standup --help` lists them
COMMANDS = (demo, run, daemon, sim, train, sweep, ctl, view)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="standup",
        description="Controller daemon, simulator and learner for a two-joint, three-link robot that learns "
                    "to stand up.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for command in COMMANDS:
        command.add_parser(sub)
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
