"""E5 (sec. 3.4): learning on the "real" robot from simulation weights, against learning there
from scratch, through the whole CAN path.

    python bench/e5.py [--source E2b] [--trials 200] [--successes 5] [--workers 2] [--summary-only]

Each run is a `standup demo` process (the daemon and the simulated robot on a private bus, in
lockstep) on the perturbed robot of config/sim-real.toml (robot-real.toml: link masses x1.10 /
0.92 / 1.15, joint and ground friction, inclinometer bias and noise; 2 ticks of sensor and 1 of
command latency), with the daemon's [learning] parameters, which are sec. 3.4's (alpha_c =
alpha_a = 0.05; eq. 3.21 with sigma1 = 0.3, sigma2 = 0.05, m1 = 0, m2 = 150), up to 200
trials, ended at the 5th stand-up (Fig. 3.17).

- transfer: one run per successful seed of the source reproduction, from its final weights
  (bench/weights/<source>/seed_S/checkpoint.npz, kept in git, the same as its final.npz;
  `python bench/reproduce.py <source>` makes them).
- scratch: runs from untrained weights of the same agent (seeds 0, 1, ...; as many as transfer
  runs unless --scratch-runs says otherwise).
- frozen: each transfer run's weights for 20 trials with the learner frozen and no exploration
  noise (`standup demo --frozen --schedule none`), on the perturbed robot and, as the
  reference, on the nominal one (config/sim.toml): how much of the controller survives the
  change of robot before any learning.
Thesis: 6 of 7 runs stood within 200 trials, 164 trials on average to the 5th success.

Runs in bench/runs/E5/<kind>/seed_S/ (session directory, .rrd, demo.json); a run whose
demo.json says it ran to its end is done, an interrupted one resumes from its last checkpoint. The summary goes to
bench/results/E5.json.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))

from reproduce import config_for  # noqa: E402

from standup.config import default_path  # noqa: E402
from standup.learning.hierarchy import HierarchicalAgent  # noqa: E402
from standup.learning.weights import read_weights, robot_fingerprint, save_weights, write_atomic  # noqa: E402

THESIS = {"runs_standing_within_200": 6, "of_runs": 7, "mean_trials_to_5th_success": 164}
FROZEN_TRIALS = 20


def successful_seeds(source: str) -> list[int]:
    res = json.loads((HERE / "results" / f"{source}.json").read_text())
    return [r["seed"] for r in res["runs"] if r["trial_of_10th_success"] is not None]


def scratch_weights(source: str, seed: int, path: Path) -> Path:
    """Untrained weights of the source experiment's agent, for the from-scratch baseline."""
    if not path.exists():
        agent = HierarchicalAgent(config_for(source).agent, np.random.default_rng(1000 + seed))
        fp = robot_fingerprint(default_path("robot.urdf"), default_path("robot.toml"))
        path.parent.mkdir(parents=True, exist_ok=True)
        save_weights(path, agent, fp, {"scratch_seed": seed})
    return path


FINISHED = ("trials done", "successes reached")


def finished(out: Path) -> dict | None:
    """The run's demo.json if it ran to its end (not stopped by a signal or a failure)."""
    done = out / "demo.json"
    if not done.exists():
        return None
    demo = json.loads(done.read_text())
    return demo if (demo.get("end") or {}).get("outcome") in FINISHED else None


def run_one(weights: Path, out: Path, trials: int, successes: int, sim: str = "sim-real.toml",
            frozen: bool = False) -> dict:
    demo = finished(out)
    if demo is not None:
        return demo
    resume = (out / "sessions").is_dir() and any((out / "sessions").glob("*/checkpoint-*.npz"))
    cmd = [sys.executable, "-m", "standup.daemon.cli", "demo", "--sim-config", str(default_path(sim)),
           "--weights", str(weights), "--trials", str(trials), "--successes", str(successes),
           "--timing", "lockstep", "--out", str(out)]
    cmd += ["--frozen", "--schedule", "none"] if frozen else ["--schedule", "thesis"]
    cmd += ["--resume"] if resume else []
    out.mkdir(parents=True, exist_ok=True)
    with (out / "demo.log").open("a") as log:
        p = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT)
    demo = finished(out)
    if p.returncode != 0 or demo is None:
        raise SystemExit(f"E5 run {out} did not finish (exit {p.returncode}); see {out / 'demo.log'}")
    return demo


def rows_of(out: Path) -> list[dict]:
    rows: list[dict] = []
    for d in sorted((out / "sessions").glob("*")):
        f = d / "trials.jsonl"
        if f.exists():
            rows += [json.loads(line) for line in f.read_text().splitlines()]
    return rows


def summarise(kind_runs: dict[str, list[tuple[int, Path]]], needed: int, max_trials: int) -> dict:
    out: dict = {}
    for kind, runs in kind_runs.items():
        per = []
        for seed, d in runs:
            rows = rows_of(d)
            demo = json.loads((d / "demo.json").read_text()) if (d / "demo.json").exists() else {}
            stood = [r["trial"] for r in rows if r["outcome"] == "stood"]
            per.append({"seed": seed, "trials": len(rows), "stand_ups": len(stood),
                        "first_stand_up": stood[0] if stood else None,
                        "trial_of_5th": stood[needed - 1] if len(stood) >= needed else None,
                        "turnovers": demo.get("turnovers"), "wall_s": demo.get("wall_s"),
                        "finished": (demo.get("end") or {}).get("outcome") in FINISHED})
        reached = [r for r in per if r["trial_of_5th"] is not None]
        out[kind] = {"runs": per, "of_runs": len(per),
                     "runs_reaching_5_within_%d" % max_trials: len(reached),
                     "runs_with_a_stand_up": sum(r["stand_ups"] > 0 for r in per),
                     "mean_trials_to_5th": float(np.mean([r["trial_of_5th"] for r in reached])) if reached else None}
    return out


def plot(kind_runs: dict[str, list[tuple[int, Path]]], path: Path, max_trials: int) -> Path:
    """Cumulative stand-ups against trials, one line per run, transfer against scratch."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    colours = {"transfer": "tab:blue", "scratch": "tab:grey"}
    for kind, runs in kind_runs.items():
        for i, (seed, d) in enumerate(runs):
            rows = rows_of(d)
            if not rows:
                continue
            stood = np.cumsum([r["outcome"] == "stood" for r in rows])
            ax.step(np.arange(1, len(rows) + 1), stood, where="post", color=colours.get(kind, "k"), alpha=0.8,
                    label=kind if i == 0 else None)
    ax.axhline(5, color="tab:red", lw=0.8, ls="--", label="5th stand-up (Fig. 3.17)")
    ax.axvline(164, color="tab:green", lw=0.8, ls=":", label="thesis: 164 trials on average")
    ax.set_xlim(0, max_trials)
    ax.set_xlabel("trial on the perturbed robot")
    ax.set_ylabel("stand-ups so far")
    ax.set_title("E5: learning on the perturbed robot through the CAN path (sec. 3.4)")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main() -> int:
    ap = argparse.ArgumentParser(description="E5: transfer to the perturbed robot (sec. 3.4)")
    ap.add_argument("--source", default="E2b", help="reproduction whose successful seeds' weights transfer")
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--successes", type=int, default=5)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--scratch-runs", type=int, help="runs from scratch (default: as many as transfer runs)")
    ap.add_argument("--summary-only", action="store_true")
    a = ap.parse_args()
    seeds = successful_seeds(a.source)
    if not seeds:
        raise SystemExit(f"{a.source}: no successful seed to transfer from")
    base = HERE / "runs" / "E5"
    n_scratch = len(seeds) if a.scratch_runs is None else a.scratch_runs
    kind_runs = {
        "transfer": [(s, base / "transfer" / f"seed_{s}") for s in seeds],
        "scratch": [(i, base / "scratch" / f"seed_{i}") for i in range(n_scratch)],
    }
    weights = {**{("transfer", s): HERE / "weights" / a.source / f"seed_{s}" / "checkpoint.npz" for s in seeds},
               **{("scratch", i): scratch_weights(a.source, i, base / "scratch" / f"seed_{i}" / "untrained.npz")
                  for i in range(n_scratch)}}
    for (kind, s), w in weights.items():
        read_weights(w)                      # a bad file stops here, before any run
    t0 = time.perf_counter()
    if not a.summary_only:
        jobs = [(weights[(kind, s)], d, a.trials, a.successes, "sim-real.toml", False)
                for kind, runs in kind_runs.items() for s, d in runs]
        jobs += [(weights[("transfer", s)], base / f"frozen_{name}" / f"seed_{s}", FROZEN_TRIALS, 0, sim, True)
                 for name, sim in (("real", "sim-real.toml"), ("nominal", "sim.toml")) for s in seeds]
        with ThreadPoolExecutor(a.workers) as pool:
            for res in pool.map(lambda j: run_one(*j), jobs):
                print(f"{res['session']}: {res['stand_ups']} stand-ups in {res['trials']} trials, "
                      f"{res['turnovers']} turn-overs, {res['wall_s']} s", flush=True)
    frozen_runs = {f"frozen_{name}": [(s, base / f"frozen_{name}" / f"seed_{s}") for s in seeds]
                   for name in ("real", "nominal")}
    res = {"experiment": "E5", "source": a.source, "source_seeds": seeds, "thesis": THESIS,
           "ours": summarise(kind_runs, a.successes, a.trials),
           "frozen": {k: [{"seed": r["seed"], "trials": r["trials"], "stand_ups": r["stand_ups"]}
                          for r in v["runs"]] for k, v in summarise(frozen_runs, a.successes, FROZEN_TRIALS).items()},
           "robot": "config/sim-real.toml", "wall_s_this_run": round(time.perf_counter() - t0, 1),
           "date": dt.date.today().isoformat(), "command": "python bench/e5.py " + " ".join(sys.argv[1:])}
    res["plot"] = str(plot(kind_runs, HERE / "results" / "E5_stand_ups.png", a.trials).relative_to(HERE.parent))
    write_atomic(HERE / "results" / "E5.json", (json.dumps(res, indent=1) + "\n").encode())
    for kind, runs in res["frozen"].items():
        print(f"{kind}: stand-ups in {FROZEN_TRIALS} trials without learning, per run: "
              f"{[r['stand_ups'] for r in runs]}")
    for kind, o in res["ours"].items():
        key = f"runs_reaching_5_within_{a.trials}"
        print(f"{kind}: {o[key]}/{o['of_runs']} runs reach 5 stand-ups within {a.trials} trials "
              f"(thesis {THESIS['runs_standing_within_200']}/{THESIS['of_runs']}), mean trials to the 5th "
              f"{o['mean_trials_to_5th']} (thesis {THESIS['mean_trials_to_5th_success']}); "
              f"{o['runs_with_a_stand_up']} runs with any stand-up")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
