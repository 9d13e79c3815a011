"""`standup train`: the command line of daemon/training/train.py (the work, which bench/ imports too)."""

from __future__ import annotations

import argparse

from standup.daemon.cli.common import count, ray_option


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="learn to stand up in simulation: independent seeds in parallel",
                       description="Run the hierarchical learner (sec. 3.2) on the simulated robot for several seeds "
                                   "in parallel, in local processes or as Ray tasks; per-trial records, weights, "
                                   "and learning curves in OUT. Started again with the same OUT, each seed resumes "
                                   "from its checkpoint. Ctrl-C stops every seed.")
    p.add_argument("--config", help="train.toml (default: the bundled one)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--seeds", type=count(1), default=1, help="number of seeds (default: %(default)s)")
    p.add_argument("--first-seed", type=count(0), default=0,
                   help="the first seed's number; the others follow it (default: %(default)s: seeds 0, 1, ...)")
    ray_option(p)
    p.add_argument("--trials", type=count(1), help="override the config's trials per seed")
    p.add_argument("--init", help="start every seed from these weights (transfer)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from standup.daemon.training import train as traincmd
    return traincmd.main(args)
