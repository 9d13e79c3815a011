"""The demo's bundled weights (config/demo-weights.npz): chosen among the weights `standup train`
made in the E2b reproduction, by how often they stand the robot up with learning off.

    python bench/demo_weights.py [--eval 20] [--fine-tune 300] [--install]

1. Candidates: the final and the best weights of every E2b run that reached 10 stand-ups
   (bench/weights/E2b/seed_S/{checkpoint,best}.npz; checkpoint = final for a finished run).
2. Each is run frozen (no learning) on the offline simulated robot for `--eval` trials, without
   exploration noise and with sigma = 0.05 (sec. 3.4's sigma2, the demo's noise); the one with
   the most stand-ups in both together is chosen; `--install` copies it to
   config/demo-weights.npz.
3. `--fine-tune N` (optional): the chosen weights go on learning offline for N trials with sec.
   3.4's learning parameters (alpha_c = alpha_a = 0.05; eq. 3.21 with sigma1 = 0.3, sigma2 =
   0.05, m1 = 0, m2 = 150), the schedule of a learning session on the robot, and are evaluated
   the same way afterwards (runs in bench/runs/demo/, resumable).
Results go to bench/results/demo_weights.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import json
import shutil
import sys
import time
from pathlib import Path

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))

from reproduce import config_for  # noqa: E402

from standup.config import default_path  # noqa: E402
from standup.daemon import traincmd  # noqa: E402
from standup.learning.hierarchy import with_learning_params  # noqa: E402
from standup.learning.trainer import run_trial  # noqa: E402
from standup.learning.weights import load_weights, read_weights, write_atomic  # noqa: E402
from standup.sim_bus.learning_env import SimLearningEnv  # noqa: E402


def session_config(trials: int) -> traincmd.TrainConfig:
    """E2b's agent with sec. 3.4's learning parameters (daemon.toml [learning]'s defaults)."""
    cfg = config_for("E2b")
    a = cfg.agent
    agent = dataclasses.replace(
        a, actor_critic=dataclasses.replace(a.actor_critic, alpha_c=0.05, alpha_a=0.05),
        noise=dataclasses.replace(a.noise, sigma1=0.3, sigma2=0.05, m1=0, m2=150))
    return dataclasses.replace(cfg, trials=trials, stop_after_successes=0, agent=agent)


def evaluate(path: Path, trials: int, sigma: float, seed: int = 101) -> dict:
    """Stand-ups of the weights in `path`, frozen, with exploration noise sigma (sigma0 = 0 for
    the final sub-goal, as in training)."""
    header, _ = read_weights(path)
    agent, _ = load_weights(path, header["robot_fingerprint"])
    p = agent.params
    with_learning_params(agent, noise=dataclasses.replace(p.noise, sigma0=0.0, sigma1=sigma, sigma2=sigma))
    agent.frozen = True                       # nothing learned across the evaluation's trials
    env = SimLearningEnv(seed=seed, one_joint=p.one_joint)
    outcomes = [run_trial(agent, env).outcome for _ in range(trials)]
    return {"trials": trials, "sigma": sigma, "stood": outcomes.count("stood"),
            "outcomes": {k: outcomes.count(k) for k in sorted(set(outcomes))}}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--eval", type=int, default=20)
    ap.add_argument("--fine-tune", type=int, default=0)
    ap.add_argument("--install", action="store_true")
    a = ap.parse_args()
    t0 = time.perf_counter()
    e2b = json.loads((HERE / "results" / "E2b.json").read_text())
    seeds = [r["seed"] for r in e2b["runs"] if r["trial_of_10th_success"] is not None]
    candidates = {f"E2b seed {s} {kind}": HERE / "weights" / "E2b" / f"seed_{s}" / f"{f}.npz"
                  for s in seeds for kind, f in (("final", "checkpoint"), ("best", "best"))}
    evals = {}
    for name, path in candidates.items():
        evals[name] = {"path": str(path.relative_to(HERE.parent)),
                       "stood": [evaluate(path, a.eval, sigma)["stood"] for sigma in (0.0, 0.05)]}
        print(f"{name}: {evals[name]['stood'][0]}/{a.eval} without noise, {evals[name]['stood'][1]}/{a.eval} "
              f"with sigma 0.05", flush=True)
    chosen = max(evals, key=lambda n: sum(evals[n]["stood"]))
    res: dict = {"eval_trials": a.eval, "sigmas": [0.0, 0.05], "candidates": evals, "chosen": chosen}
    if a.fine_tune:
        out = HERE / "runs" / "demo"
        train = traincmd.train_seeds(session_config(a.fine_tune), traincmd.default_path("train.toml"), out, [0], 1,
                                     init=candidates[chosen])
        rows = [json.loads(line) for line in (out / "seed_0" / "trials.jsonl").read_text().splitlines()]
        res["fine_tune"] = {"trials": len(rows), "stood": sum(r["outcome"] == "stood" for r in rows),
                            "stood_last_100": sum(r["outcome"] == "stood" for r in rows[-100:]),
                            "eval_stood": [evaluate(out / "seed_0" / "final.npz", a.eval, sigma)["stood"]
                                           for sigma in (0.0, 0.05)],
                            "wall_s": train["wall_s"]}
    res |= {"wall_s": round(time.perf_counter() - t0, 1), "date": dt.date.today().isoformat(),
            "command": "python bench/demo_weights.py " + " ".join(sys.argv[1:])}
    write_atomic(HERE / "results" / "demo_weights.json", (json.dumps(res, indent=1) + "\n").encode())
    print(f"chosen: {chosen} ({evals[chosen]['path']})")
    if a.fine_tune:
        print(f"fine-tuned with sec. 3.4's schedule: {res['fine_tune']}")
    if a.install:
        shutil.copy(candidates[chosen], default_path("demo-weights.npz"))
        print(f"installed: {default_path('demo-weights.npz')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
