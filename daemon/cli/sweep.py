"""`standup sweep`: the command line of daemon/training/sweep.py (the work)."""

from __future__ import annotations

import argparse

from standup.daemon.cli.common import count, ray_option


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sweep", help="search learner and schedule parameters: seeds per point, a table, a plot",
                       description="Train every point of a grid or random search over training parameters "
                                   "(CONFIG.toml: the training config, the parameters and their values, seeds "
                                   "per point; see config/sweep-route-sigma.toml), then write the results table "
                                   "(results.csv, results.json) and the measure against each parameter "
                                   "(sweep.png) in OUT. Started again with the same OUT, finished seeds are read "
                                   "back and the others resume from their checkpoints.")
    p.add_argument("config", help="the sweep's TOML file")
    p.add_argument("--out", help="output directory (default: runs/sweep-<CONFIG without .toml>)")
    ray_option(p)
    p.add_argument("--trials", type=count(1), help="override the sweep's trials per seed")
    p.add_argument("--seeds", type=count(1), help="override the sweep's seeds per point")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from standup.daemon.training import sweep as sweepcmd
    return sweepcmd.main(args)
