"""Learning speed: wall time per trial and simulated/wall time with learning on, one core.

    python bench/bench_learning.py [--trials 200] [--seed 0] [--baseline-rev REV]

`--baseline-rev` first runs the same measurement on an older revision of the package (checked
out with `git worktree` into a temporary folder and put first on PYTHONPATH), then on this one,
and reports the ratio: a same-machine, same-load comparison. Each block is timed on the wall
clock and in this process's CPU time: on a shared, busy machine the CPU time is what one core
gave the run (simulated / CPU s is the figure per core), the wall time what the load let it have.
Both runs also give their behaviour: the stand-ups per block and the SHA-256 of every trial's
record (outcome, sub-goals, performance, duration, path) and of the agent's final parameters;
"same_behaviour_as_baseline" says whether the two revisions learned exactly alike.

The hierarchical agent of sec. 3.2 on the offline simulated robot (sim_bus.learning_env, the
daemon's sensor path), the thesis's parameters (config/train.toml). Early trials are cheap (few
INGnet units); the cost per learning step grows with the units, so the figure is given per
block of trials, with the number of units. Writes bench/results/learning.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

try:
    from standup.daemon.training.train import load_train_config
except ImportError:   # a --baseline-rev from before daemon/ had its sub-packages (before ae79221)
    from standup.daemon.traincmd import load_train_config
from standup.learning.hierarchy import HierarchicalAgent, agent_state
from standup.learning.trainer import run_trial
from standup.learning.weights import state_checksum
from standup.sim_bus.learning_env import SimLearningEnv


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="learning speed benchmark")
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--block", type=int, default=50)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "learning.json"))
    ap.add_argument("--baseline-rev", help="git revision to measure first, for a ratio")
    a = ap.parse_args(argv)
    baseline = None
    if a.baseline_rev:
        baseline = run_baseline(a.baseline_rev, a.trials, a.seed, a.block)
    cfg, _ = load_train_config(None)
    agent = HierarchicalAgent(cfg.agent, np.random.default_rng(a.seed))
    env = SimLearningEnv(seed=a.seed, velocity_cutoff_hz=cfg.velocity_cutoff_hz)
    blocks = []
    records = hashlib.sha256()
    stood = 0
    sim = wall = cpu = 0.0
    t_block, c_block, s_block = time.perf_counter(), time.process_time(), 0.0
    for i in range(1, a.trials + 1):
        rec = run_trial(agent, env)
        records.update(json.dumps(dataclasses.asdict(rec)).encode())
        stood += rec.outcome == "stood"
        s_block += rec.duration
        if i % a.block == 0:
            w, c = time.perf_counter() - t_block, time.process_time() - c_block
            units = sum(m.ac.critic.net.n_units + m.ac.actor.n_units for m in agent.modules.values())
            blocks.append({"trials": i, "wall_s": round(w, 2), "simulated_s": round(s_block, 1),
                           "sim_over_wall": round(s_block / w, 1), "wall_s_per_trial": round(w / a.block, 3),
                           "cpu_s": round(c, 2), "sim_over_cpu": round(s_block / c, 1), "units": units,
                           "stand_ups": stood})
            print(blocks[-1], flush=True)
            sim += s_block
            wall += w
            cpu += c
            t_block, c_block, s_block = time.perf_counter(), time.process_time(), 0.0
            stood = 0
    res = {"experiment": "learning_speed", "target": {"sim_over_wall_per_core": ">= 50"},
           "trials": a.trials, "seed": a.seed, "blocks": blocks,
           "sim_over_wall": round(sim / wall, 1) if wall else None,
           "sim_over_cpu": round(sim / cpu, 1) if cpu else None,
           "wall_s_per_1000_trials_extrapolated": round(wall / a.trials * 1000, 0) if wall else None,
           "records_sha256": records.hexdigest(), "parameters_sha256": parameters_sha256(agent),
           "load_average": os.getloadavg(), "date": dt.date.today().isoformat(),
           "command": "python bench/bench_learning.py " + " ".join(argv if argv is not None else sys.argv[1:])}
    if baseline is not None:
        res["baseline"] = baseline
        res["speed_ratio_vs_baseline"] = round(res["sim_over_wall"] / baseline["sim_over_wall"], 2)
        res["cpu_speed_ratio_vs_baseline"] = round(res["sim_over_cpu"] / baseline["sim_over_cpu"], 2)
        res["same_behaviour_as_baseline"] = all(res[k] == baseline.get(k) for k in ("records_sha256", "parameters_sha256"))
    Path(a.out).write_text(json.dumps(res, indent=1) + "\n")
    print(json.dumps({k: res[k] for k in ("sim_over_wall", "sim_over_cpu", "wall_s_per_1000_trials_extrapolated",
                                          "load_average", "speed_ratio_vs_baseline", "cpu_speed_ratio_vs_baseline",
                                          "same_behaviour_as_baseline")
                      if k in res}))
    return 0


def parameters_sha256(agent: HierarchicalAgent) -> str:
    """The agent's weights-file checksum (every array a weights file holds: the modules' and the
    upper level's learned numbers): equal only if two runs learned exactly the same."""
    return state_checksum(agent_state(agent)[1])


def run_baseline(rev: str, trials: int, seed: int, block: int) -> dict:
    """This benchmark on the package as it was at `rev`; returns that run's results."""
    repo = Path(__file__).resolve().parent.parent
    with tempfile.TemporaryDirectory(prefix="bench-baseline-") as tmp:
        tree, pkg = Path(tmp) / "tree", Path(tmp) / "path" / "standup"
        # forget the worktrees whose folders are gone (a run killed before it removed its own)
        subprocess.run(["git", "-C", str(repo), "worktree", "prune"], check=True)
        subprocess.run(["git", "-C", str(repo), "worktree", "add", "--detach", "-q", str(tree), rev], check=True)
        try:
            pkg.mkdir(parents=True)
            # the packages as that revision's pyproject.toml maps them (standup.<name> -> folder)
            setuptools = tomllib.loads((tree / "pyproject.toml").read_text()).get("tool", {}).get("setuptools", {})
            dirs = setuptools.get("package-dir")
            if not dirs or not all(n.startswith("standup.") for n in dirs):
                raise SystemExit(f"--baseline-rev {rev}: its pyproject.toml has no standup.<name> package-dir map")
            for name, folder in dirs.items():
                if name.count(".") == 1:   # sub-packages (standup.daemon.runtime) are folders of these
                    (pkg / name.removeprefix("standup.")).symlink_to(tree / folder)
            out = Path(tmp) / "baseline.json"
            env = dict(os.environ, PYTHONPATH=str(pkg.parent))
            print(f"baseline: {rev}", flush=True)
            subprocess.run([sys.executable, __file__, "--trials", str(trials), "--seed", str(seed),
                            "--block", str(block), "--out", str(out)], env=env, cwd=tree, check=True)
            res = json.loads(out.read_text())
        finally:
            subprocess.run(["git", "-C", str(repo), "worktree", "remove", "--force", str(tree)], check=True)
    rev_id = subprocess.run(["git", "-C", str(repo), "rev-parse", "--short", rev], capture_output=True,
                            text=True, check=True).stdout.strip()
    return {"rev": rev_id, "sim_over_wall": res["sim_over_wall"], "sim_over_cpu": res["sim_over_cpu"],
            "blocks": res["blocks"], "load_average": res["load_average"],
            "records_sha256": res.get("records_sha256"), "parameters_sha256": res.get("parameters_sha256")}


if __name__ == "__main__":
    raise SystemExit(main())
