"""The final option's linear term tuned over drawn robots (learning.tune), from trained weights.

    .venv/bin/python bench/tune_final.py [--from WEIGHTS] [--out DIR] [--generations 12]
        [--population 16] [--robots 10] [--seed 0]

Starts from `--from` (default: seed 0's final weights of the route runs,
bench/runs/route/seed_0/final.npz, which the bundled ones were tuned from, config/DEMO.md), widens the
linear term to every feature and runs learning.tune's CEM on robots drawn as in training
(config/train-route.toml [randomize]), each generation on its own robots: never on the robots the
weights are judged on (config/sim-real.toml's, sim-other.toml's, MuJoCo's), nor on
bench/demo_weights.py's held-out drawn robots (its seed 202; these are drawn from this run's
own seed). Resumable: after each generation the state goes to DIR/state.json; the tuned
weights go to DIR/final.npz when the last generation is done (default DIR bench/runs/tune).
Choose and install the bundled weights with `bench/demo_weights.py --also DIR/final.npz
--install`.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent

from standup.config import default_path  # noqa: E402
from standup.daemon.training import train as traincmd  # noqa: E402
from standup.learning.tune import TuneParams, TuneState, tune, widen  # noqa: E402
from standup.learning.weights import load_weights, read_weights, save_weights, write_atomic  # noqa: E402
from standup.sim_bus.learning_env import SimLearningEnv  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--from", dest="source", type=Path, default=HERE / "runs" / "route" / "seed_0" / "final.npz",
                    help="trained weights to start from (default: the route runs' seed 0 final)")
    ap.add_argument("--out", type=Path, default=HERE / "runs" / "tune", help="run directory (resumable)")
    d = TuneParams()
    for name in ("generations", "population", "elite", "robots", "seed"):
        ap.add_argument(f"--{name}", type=int, default=getattr(d, name), help=f"default {getattr(d, name)}")
    for name in ("sigma", "sigma_constant", "sigma_min", "keep"):
        ap.add_argument(f"--{name.replace('_', '-')}", dest=name, type=float, default=getattr(d, name),
                        help=f"default {getattr(d, name)}")
    a = ap.parse_args()
    p = TuneParams(**{f.name: getattr(a, f.name) for f in dataclasses.fields(TuneParams)})
    header, _ = read_weights(a.source)
    fp = header["robot_fingerprint"]
    agent, _ = load_weights(a.source, fp)
    widen(agent)
    cfg, _ = traincmd.load_train_config(default_path("train-route.toml"))
    env = SimLearningEnv(seed=p.seed, randomization=cfg.randomize,
                         velocity_cutoff_hz=cfg.velocity_cutoff_hz)
    a.out.mkdir(parents=True, exist_ok=True)
    state_path = a.out / "state.json"
    state = None
    if state_path.exists():
        s = json.loads(state_path.read_text())
        if s["params"] != dataclasses.asdict(p) or s["source"] != str(a.source):
            ap.error(f"{state_path} is a run with other parameters or weights: choose another --out")
        state = TuneState(s["generation"], np.array(s["mean"]), np.array(s["spread"]), s["history"])
        print(f"resuming {a.out} at generation {state.generation}", flush=True)
    t0 = time.perf_counter()

    def save(st: TuneState) -> None:
        h = st.history[-1]
        print(f"generation {h['generation']}: mean stood {h['mean_stood']}/{h['robots']}, best "
              f"{h['best_stood']}, population {h['population_stood']:.1f}, spread {h['spread']:.3f} "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)
        write_atomic(state_path, json.dumps({
            "params": dataclasses.asdict(p), "source": str(a.source), "generation": st.generation,
            "mean": st.mean.tolist(), "spread": st.spread.tolist(), "history": st.history,
            "date": dt.date.today().isoformat(),
            "command": ".venv/bin/python bench/tune_final.py " + " ".join(sys.argv[1:])}, indent=1).encode())

    tune(agent, env, agent.final_cell, p, state, on_generation=save)
    # written once the run is done: a directory with final.npz holds a finished tuning
    save_weights(a.out / "final.npz", agent, fp, {"tuned_from": str(a.source), "tune": dataclasses.asdict(p),
                                                "generation": p.generations})
    print(f"tuned: {a.out / 'final.npz'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
