"""The demo's bundled weights: chosen among the weights `standup train` made in a reproduction,
by how often they stand the robot up with learning off.

    .venv/bin/python bench/demo_weights.py [--experiment route|E2b] [--eval 20] [--fine-tune 300]
        [--also WEIGHTS ...] [--install]

1. Candidates: the final and the best weights of every run: "route" (the default; the
   three-link robot) those of `standup train --config config/train-route.toml --out
   bench/runs/route [--seeds N]` in bench/runs/route/seed_S/{final,best}.npz; E2b (the one-joint
   robot) those of the E2b reproduction's runs that reached 10 stand-ups,
   config/weights-E2b/seed_S/{checkpoint,best}.npz; and any `--also` files (the route runs'
   weights tuned over drawn robots by bench/tune_final.py).
2. Each is run frozen (no learning) on the offline simulated robot for `--eval` trials, each
   from a start like the daemon's reset, without exploration noise and with sigma = 0.05 (sec.
   3.4's sigma2, the demo's noise); for the three-link robot also `--drawn` trials on robots
   drawn as in training (config/train-route.toml [randomize]). Chosen (`score`): of those that
   stand the nominal robot up in all but one trial at most, the one standing most often on the
   drawn robots. Why so many drawn trials: at 20 a candidate's count is too noisy to rank by
   (16 of 20 chose weights that fell in 20 of 20 trials on sim-real.toml's robot). Never on the
   robots the weights are judged on (config/sim-real.toml's, sim-other.toml's, MuJoCo's).
   `--install` copies it to config/demo-weights.npz (route) or config/demo-weights-one-joint.npz
   (E2b).
3. `--fine-tune N` (optional, E2b): the chosen weights go on learning offline for N trials with
   sec. 3.4's learning parameters (alpha_c = alpha_a = 0.05; eq. 3.21 with sigma1 = 0.3,
   sigma2 = 0.05, m1 = 0, m2 = 150), the schedule of a learning session on the robot, and are
   evaluated the same way afterwards (runs in bench/runs/demo/, resumable).
Results go to bench/results/demo_weights.json (route) or demo_weights_E2b.json.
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
from standup.daemon.training import train as traincmd  # noqa: E402
from standup.learning.hierarchy import with_learning_params  # noqa: E402
from standup.learning.trainer import run_trial  # noqa: E402
from standup.learning.weights import load_weights, read_weights, write_atomic  # noqa: E402
from standup.sim_bus.learning_env import Randomization, SimLearningEnv  # noqa: E402

#: Where each experiment's runs keep their weights, and what `--install` replaces.
SOURCES = {"route": (HERE / "runs" / "route", {"final": "final", "best": "best"}, "demo-weights.npz"),
           "E2b": (HERE.parent / "config" / "weights-E2b", {"final": "checkpoint", "best": "best"},
                   "demo-weights-one-joint.npz")}


def session_config(trials: int) -> traincmd.TrainConfig:
    """E2b's agent with sec. 3.4's learning parameters (daemon.toml [learning]'s defaults)."""
    cfg = config_for("E2b")
    a = cfg.agent
    agent = dataclasses.replace(
        a, actor_critic=dataclasses.replace(a.actor_critic, alpha_c=0.05, alpha_a=0.05),
        noise=dataclasses.replace(a.noise, sigma1=0.3, sigma2=0.05, m1=0, m2=150))
    return dataclasses.replace(cfg, trials=trials, stop_after_successes=0, agent=agent)


def evaluate(path: Path, trials: int, sigma: float, seed: int = 101,
             randomization: Randomization | None = None) -> dict:
    """Stand-ups of the weights in `path`, frozen, with exploration noise sigma (sigma0 = 0 for
    the final sub-goal, as in training); the three-link robot from starts like the daemon's
    reset, or on robots drawn by `randomization`."""
    header, _ = read_weights(path)
    agent, _ = load_weights(path, header["robot_fingerprint"])
    p = agent.params
    with_learning_params(agent, noise=dataclasses.replace(p.noise, sigma0=0.0, sigma1=sigma, sigma2=sigma))
    agent.frozen = True                       # nothing learned across the evaluation's trials
    if randomization is None and not p.one_joint:
        randomization = Randomization(start_jitter_deg=3.0)
    env = SimLearningEnv(seed=seed, one_joint=p.one_joint, randomization=randomization)
    outcomes = [run_trial(agent, env).outcome for _ in range(trials)]
    return {"trials": trials, "sigma": sigma, "stood": outcomes.count("stood"),
            "outcomes": {k: outcomes.count(k) for k in sorted(set(outcomes))}}


def score(stood: list[int], trials: int) -> tuple:
    """The choice: of the candidates that stand the nominal robot up without noise in all but
    one trial at most, the one standing up most often on drawn robots (the training's own
    distribution: the robustness a robot the weights were not chosen on asks for); then the
    most stand-ups in all. One-joint candidates (no drawn robots): the most stand-ups."""
    drawn = stood[2] if len(stood) > 2 else 0
    return (stood[0] >= trials - 1, drawn, sum(stood))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--experiment", choices=sorted(SOURCES), default="route")
    ap.add_argument("--eval", type=int, default=20, help="trials per candidate on the nominal robot, each noise")
    ap.add_argument("--drawn", type=int, default=100, help="trials per candidate on drawn robots (route)")
    ap.add_argument("--fine-tune", type=int, default=0)
    ap.add_argument("--also", type=Path, nargs="*", default=[],
                    help="more candidate weight files (e.g. bench/tune_final.py's DIR/final.npz)")
    ap.add_argument("--install", action="store_true")
    a = ap.parse_args()
    if a.fine_tune and a.experiment != "E2b":
        ap.error("--fine-tune is sec. 3.4's schedule for the one-joint weights: use it with --experiment E2b")
    t0 = time.perf_counter()
    runs, files, target = SOURCES[a.experiment]
    if a.experiment == "E2b":
        summary = json.loads((HERE / "results" / "E2b.json").read_text())
        seeds = [r["seed"] for r in summary["runs"] if r["trial_of_10th_success"] is not None]
    else:
        seeds = sorted(int(d.name.split("_")[1]) for d in runs.glob("seed_*") if (d / "final.npz").exists())
        if not seeds:
            ap.error(f"no runs in {runs}: make them with standup train --config config/train-route.toml --out {runs}")
    candidates = {f"{a.experiment} seed {s} {kind}": runs / f"seed_{s}" / f"{f}.npz"
                  for s in seeds for kind, f in files.items()}
    candidates |= {str(path): path for path in a.also}
    randomize = None
    if a.experiment == "route":
        randomize = traincmd.load_train_config(default_path("train-route.toml"))[0].randomize
    evals = {}
    for name, path in candidates.items():
        stood = [evaluate(path, a.eval, sigma)["stood"] for sigma in (0.0, 0.05)]
        if randomize is not None:
            stood.append(evaluate(path, a.drawn, 0.0, seed=202, randomization=randomize)["stood"])
        full = path.resolve()
        shown = full.relative_to(HERE.parent.resolve()) if full.is_relative_to(HERE.parent.resolve()) else full
        evals[name] = {"path": str(shown), "stood": stood}
        print(f"{name}: {stood[0]}/{a.eval} without noise, {stood[1]}/{a.eval} with sigma 0.05"
              + (f", {stood[2]}/{a.drawn} on drawn robots" if randomize is not None else ""), flush=True)
    chosen = max(evals, key=lambda n: score(evals[n]["stood"], a.eval))
    res: dict = {"experiment": a.experiment, "eval_trials": a.eval, "drawn_trials": a.drawn if randomize else None,
                 "columns": ["nominal, sigma 0", "nominal, sigma 0.05"] + (["drawn robots, sigma 0"] if randomize else []),
                 "candidates": evals, "chosen": chosen}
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
            "command": ".venv/bin/python bench/demo_weights.py " + " ".join(sys.argv[1:])}
    name = "demo_weights.json" if a.experiment == "route" else f"demo_weights_{a.experiment}.json"
    write_atomic(HERE / "results" / name, (json.dumps(res, indent=1) + "\n").encode())
    print(f"chosen: {chosen} ({evals[chosen]['path']})")
    if a.fine_tune:
        print(f"fine-tuned with sec. 3.4's schedule: {res['fine_tune']}")
    if a.install:
        shutil.copy(candidates[chosen], default_path(target))
        print(f"installed: {default_path(target)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
