"""E9 (sec. 5.4.2, Table 5.1, Fig. 5.6): robust RL on the nonlinear pendulum swing-up; the
heaviest pendulum each learned controller swings up, by robustness criterion gamma.

    python bench/e9.py [--gammas 0.4 0.45 0.5 0.55 0.6 inf] [--seeds 5] [--trials 200] [--workers 2]
                       [--t-max 5] [--w-max 2.5]

Each run learns on the pendulum of sec. 5.4 (m = 1 kg, l = 1 m, mu = 0.01 N m s/rad) with the
policy by value gradient and, for finite gamma, the disturber (learning/robust_pendulum.py:
T_max = 5 N m, W_max = 2.5 N m, R = 0.04; critic tau = 1 s, kappa = 0.1 s, alpha_c = 0.05,
INGnet mu = (2 1/rad, 0.8 s/rad); 20-s trials from rest at a random angle; exploration sigma =
0.5 min[1, max[0, -V]], tau_n = 1 s). Then the frozen controller (no noise, no disturber, no
learning) is tried from hanging on heavier pendulums, m = 1.0, 1.1, ... 3.5 kg (mu = 0.01): its
"max m" is the heaviest it swings up and holds upright (|theta| < 45 deg) for the last 5 s of
a 20-s trial, every lighter one included; every mass's outcome is kept, and the heaviest it
swings up at all is reported too (the thesis does not say how it searched). The scan is made
twice: with the gain g learned on (1 kg) and with each pendulum's own g = 1 / (m l^2), what a
gain learned on line there would converge to (`true_gain`). A run whose
controller does not do it at m = 1 has failed to learn (max m 0). Also tried: m = 3.0 kg
with mu = 0.3 (Fig. 5.6(b)).
Runs: bench/runs/E9/gamma_<g>/seed_<s>.json (a finished run with the same number of trials
is kept; re-running skips it);
summary bench/results/E9.json; plot bench/results/E9_max_mass.png.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from standup.learning.actor_critic import ActorCriticParams
from standup.learning.ingnet import INGnetParams
from standup.learning.pendulum import Pendulum, PendulumParams
from standup.learning.robust_pendulum import RobustSwingUpParams, RobustValueGradient, mass_scan, run_robust_trial, swings_up

HERE = Path(__file__).parent
RUNS = HERE / "runs" / "E9"
THESIS = {"max_m_kg": {"0.4": 2.50, "0.45": 2.18, "0.5": 2.00, "0.55": 1.88, "0.6": 1.76, "inf": 1.70},
          "fig_5_6": "gamma = 0.22: the robust controller swings up m = 3.0 kg, mu = 0.3; the standard one does not"}
MASSES = np.round(np.arange(1.0, 3.501, 0.1), 2)
BASE = PendulumParams(trial_time=20.0)
CRITIC = ActorCriticParams(tau=1.0, kappa=0.1, alpha_c=0.05, alpha_a=0.0, dt=0.01, u_max=5.0, v1=0.0, tau_n=1.0)
NET = INGnetParams(mu=(2.0, 0.8))


def name(gamma: float) -> str:
    return "inf" if math.isinf(gamma) else f"{gamma:g}"


def run(job: tuple[float, int, int, float, float, Path]) -> dict:
    gamma, seed, trials, t_max, w_max, runs = job
    path = runs / f"gamma_{name(gamma)}" / f"seed_{seed}.json"
    if path.exists():
        done = json.loads(path.read_text())
        if done.get("trials") == trials and "scan_true_gain" in done:
            return done
    t0 = time.perf_counter()
    base = dataclasses.replace(BASE, torque_limit=t_max)
    agent = RobustValueGradient(RobustSwingUpParams(gamma=gamma, w_max=w_max),
                                dataclasses.replace(CRITIC, u_max=t_max), NET)
    env, rng = Pendulum(base), np.random.default_rng(seed)
    upright = [run_robust_trial(agent, env, rng, random_start=True).upright_time for _ in range(trials)]
    scan = mass_scan(agent, base, MASSES)
    learned = scan["swings_up"][0]                 # MASSES starts at the 1 kg it learned on
    out = {"gamma": name(gamma), "seed": seed, "trials": trials, "t_max": t_max, "w_max": w_max, "learned": learned,
           "max_m_kg": scan["max_m_contiguous"], "max_m_any_kg": scan["max_m_any"], "scan": scan,
           "heavy_m3_mu03": swings_up(agent, 3.0, 0.3, base),
           # the same frozen critic with each pendulum's own input gain (a gain learned on line)
           "scan_true_gain": mass_scan(agent, base, MASSES, true_gain=True),
           "upright_s_per_trial": [round(u, 2) for u in upright], "units": agent.critic.net.n_units,
           "wall_s": round(time.perf_counter() - t0, 1)}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out) + "\n")
    return out


def plot(summary: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    names = list(summary["ours"])
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(7, 4))
    for i, g in enumerate(names):
        vals = summary["ours"][g]["max_m_kg_of_learned_runs"]
        ax.scatter([i] * len(vals), vals, color="tab:blue", alpha=0.6, label="ours, each run that learned" if i == 0 else None)
    ax.plot(x, [summary["ours"][g]["max_m_kg_median"] or np.nan for g in names], "o-", color="tab:blue",
            label="ours, median (every lighter one too)")
    ax.plot(x, [summary["ours"][g]["max_m_any_kg_median"] for g in names], "^:", color="tab:green",
            label="ours, median of the heaviest swung up at all")
    ax.plot(x, [THESIS["max_m_kg"].get(g, np.nan) for g in names], "s--", color="tab:red", label="thesis, Table 5.1")
    ax.set_xticks(x, [f"gamma {g}" for g in names])
    ax.set_ylabel("max m swung up (kg)")
    ax.set_title("E9: heaviest pendulum the controller learned at m = 1 swings up")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gammas", type=float, nargs="+", default=[0.4, 0.45, 0.5, 0.55, 0.6, math.inf])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--t-max", type=float, default=5.0, help="torque limit, N m (default 5, Doya 2000's)")
    ap.add_argument("--w-max", type=float, default=2.5, help="disturbance limit, N m (default 2.5)")
    args = ap.parse_args(argv)
    # the default limits keep the default paths; other limits get runs and results of their own
    tag = "" if (args.t_max, args.w_max) == (5.0, 2.5) else f"_tmax{args.t_max:g}_wmax{args.w_max:g}"
    jobs = [(g, s, args.trials, args.t_max, args.w_max, RUNS.with_name("E9" + tag))
            for g in args.gammas for s in range(args.seeds)]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        runs = list(pool.map(run, jobs))
    ours = {}
    for g in args.gammas:
        rows = [r for r in runs if r["gamma"] == name(g)]
        learned = [r["max_m_kg"] for r in rows if r["learned"]]
        any_m = [r["max_m_any_kg"] for r in rows]
        ours[name(g)] = {"runs": len(rows), "runs_learned": len(learned), "max_m_kg_of_learned_runs": learned,
                         "max_m_kg_median": float(np.median(learned)) if learned else None,
                         "max_m_any_kg_of_runs": any_m, "max_m_any_kg_median": float(np.median(any_m)),
                         "heavy_m3_mu03": sum(r["heavy_m3_mu03"] for r in rows)}
        true = [r["scan_true_gain"]["max_m_contiguous"] for r in rows if r["learned"]]
        ours[name(g)]["true_gain"] = {"max_m_kg_of_learned_runs": true,
                                      "max_m_kg_median": float(np.median(true)) if true else None}
    summary = {"experiment": "E9" + tag, "thesis": THESIS, "ours": ours, "seeds": args.seeds, "trials": args.trials,
               "t_max": args.t_max, "w_max": args.w_max,
               "wall_s": round(time.perf_counter() - t0, 1), "date": dt.date.today().isoformat(),
               "command": " ".join(["python", "bench/e9.py", *sys.argv[1:]])}
    (HERE / "results" / f"E9{tag}.json").write_text(json.dumps(summary, indent=1) + "\n")
    plot(summary, HERE / "results" / f"E9{tag}_max_mass.png")
    for g, o in ours.items():
        print(f"gamma {g}: learned {o['runs_learned']}/{o['runs']}, max m {o['max_m_kg_of_learned_runs']} "
              f"(median {o['max_m_kg_median']}; thesis {THESIS['max_m_kg'].get(g)}), heaviest at all "
              f"{o['max_m_any_kg_of_runs']}, m=3 mu=0.3: {o['heavy_m3_mu03']}; with each pendulum's own gain: "
              f"max m {o['true_gain']['max_m_kg_of_learned_runs']} (median {o['true_gain']['max_m_kg_median']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
