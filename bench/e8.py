"""E8 (sec. 5.4.1, Fig. 5.4): robust RL on the linearised inverted pendulum; the value's P and
the actor's and disturber's gains converge to the Riccati solution (eq. 5.35-5.37).

    python bench/e8.py [--seeds 10] [--vg-trials 30] [--adc-trials 300] [--workers 2]

The game: eq. 5.38, gamma = 2.0, tau = 1 s (learning/robust.py `linear_pendulum`), learning
step 0.01 s, trials of 2 s from states uniform in [-1, 1]^2, both learners starting from the
stabilising P0 = [[100, 20], [20, 5]] (u = -20 x1 - 5 x2; the thesis starts from "a
pre-designed stabilizing controller").
(a) policy by value gradient (sec. 5.3.2): P by recursive least squares, the policy updated
    from it after each trial;
(b) actor-disturber-critic (sec. 5.3.1): linear actor and disturber, eq. 5.20 and 5.21,
    eta_u = eta_w = 0.5, exploration sigma = 0.5, low-pass filtered with tau_n = 0.01 s (nearly
    white: with sec. 3.2.3's 0.1 s the disturber's gains wandered by a third in one seed).
Each seed is independent (its own start states and noise); the value-gradient learner's fit is
exact, so its end point is the same in every seed. Writes bench/results/E8.json and
bench/results/E8_convergence.png (Fig. 5.4's two panels: each seed's course, the Riccati
values dash-dotted). About 80 s on 2 cores.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from standup.learning.robust import ActorDisturberCritic, ValueGradientRRL, linear_pendulum, riccati, run_trials, saddle_gains

HERE = Path(__file__).parent
P0 = np.array([[100.0, 20.0], [20.0, 5.0]])
DT = 0.01
THESIS = "each element of P converged to the analytic solution of (5.35); the actor's and disturber's " \
         "gains converged to values close to (5.36) and (5.37) (Fig. 5.4, one run, no figures given)"


def run_seed(args: tuple[str, int, int]) -> dict:
    kind, seed, trials = args
    lq = linear_pendulum()
    rng = np.random.default_rng(seed)
    if kind == "value_gradient":
        agent = ValueGradientRRL(lq, DT, P0)
    else:
        Ku0, Kw0 = saddle_gains(lq, P0)
        agent = ActorDisturberCritic(lq, DT, P0, Ku0, Kw0, rng, eta_u=0.5, eta_w=0.5, sigma_u=0.5,
                                     sigma_w=0.5, tau_n=0.01)
    t0 = time.perf_counter()
    out = run_trials(agent, lq, rng, trials, dt=DT, record_every=20)
    return {"kind": kind, "seed": seed, "wall_s": time.perf_counter() - t0,
            **{k: v.tolist() for k, v in out.items()}}


def rel_err(values: np.ndarray, target: np.ndarray) -> float:
    return float(np.max(np.abs(values / target - 1.0)))


def summarise(runs: list[dict]) -> dict:
    lq = linear_pendulum()
    P = riccati(lq)
    p_star = P[np.triu_indices(2)]
    Ku, Kw = (k.ravel() for k in saddle_gains(lq, P))
    Ku0, Kw0 = (k.ravel() for k in saddle_gains(lq, P0))      # both learners start from P0's gains
    out = {"riccati": {"p": p_star.tolist(), "Ku": Ku.tolist(), "Kw": Kw.tolist()}, "per_seed": []}
    for r in runs:
        p, ku, kw = (np.asarray(r[k]) for k in ("p", "Ku", "Kw"))
        t = np.asarray(r["t"])
        tail = slice(len(t) * 3 // 4, len(t))             # the last quarter: ADC's gains still wander
        row = {"kind": r["kind"], "seed": r["seed"], "simulated_s": float(t[-1]), "wall_s": round(r["wall_s"], 2),
               "p_final": p[-1].tolist(), "p_rel_err_final": rel_err(p[-1], p_star),
               "Ku_last_quarter": ku[tail].mean(0).tolist(), "Kw_last_quarter": kw[tail].mean(0).tolist(),
               "Ku_rel_err": rel_err(ku[tail].mean(0), Ku), "Kw_rel_err": rel_err(kw[tail].mean(0), Kw),
               "Ku_rel_err_start": rel_err(Ku0, Ku), "Kw_rel_err_start": rel_err(Kw0, Kw)}
        # simulated time until p stays within 1 % of 5.35's solution
        inside = np.all(np.abs(p / p_star - 1.0) < 0.01, axis=1)
        outside = np.flatnonzero(~inside)
        if not inside[-1]:
            row["p_within_1pct_from_s"] = None
        else:
            row["p_within_1pct_from_s"] = float(t[outside[-1] + 1]) if outside.size else float(t[0])
        out["per_seed"].append(row)
    for kind in ("value_gradient", "actor_disturber_critic"):
        rows = [r for r in out["per_seed"] if r["kind"] == kind]
        out[kind] = {k: [float(np.min([r[k] for r in rows])), float(np.median([r[k] for r in rows])),
                         float(np.max([r[k] for r in rows]))]
                     for k in ("p_rel_err_final", "Ku_rel_err", "Kw_rel_err", "Ku_rel_err_start")}
        within = [r["p_within_1pct_from_s"] for r in rows]
        out[kind]["seeds_p_within_1pct"] = sum(w is not None for w in within)
        out[kind]["p_within_1pct_from_s_median"] = (float(np.median([w for w in within if w is not None]))
                                                    if any(w is not None for w in within) else None)
    return out


def plot(runs: list[dict], summary: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.5))
    colors = ["tab:blue", "tab:orange", "tab:green", "tab:red"]
    ric = summary["riccati"]
    for r in runs:
        t = np.asarray(r["t"])
        if r["kind"] == "value_gradient":
            p = np.asarray(r["p"])
            for i, name in enumerate(("p11", "p12", "p22")):
                a.plot(t, p[:, i], color=colors[i], lw=0.8, alpha=0.5, label=name if r["seed"] == 0 else None)
        else:
            ku, kw = np.asarray(r["Ku"]), np.asarray(r["Kw"])
            for i, (series, name) in enumerate(((ku[:, 0], "v1_u"), (ku[:, 1], "v2_u"), (kw[:, 0], "v1_w"),
                                                (kw[:, 1], "v2_w"))):
                b.plot(t, series, color=colors[i], lw=0.6, alpha=0.4, label=name if r["seed"] == 0 else None)
    for i, v in enumerate(ric["p"]):
        a.axhline(v, color=colors[i], ls="-.", lw=1.2)
    for i, v in enumerate(ric["Ku"] + ric["Kw"]):
        b.axhline(v, color=colors[i], ls="-.", lw=1.2)
    n_vg = sum(r["kind"] == "value_gradient" for r in runs)
    n_adc = len(runs) - n_vg
    a.set(title=f"(a) value gradient: elements of p ({n_vg} seeds)", xlabel="time (s, simulated)", ylabel="p")
    a.set_xlim(0, 30)
    b.set(title=f"(b) actor-disturber-critic: gains ({n_adc} seeds)", xlabel="time (s, simulated)", ylabel="gain")
    for ax in (a, b):
        ax.legend(loc="right", fontsize=8)
        ax.grid(alpha=0.3)
    fig.suptitle("E8: robust RL on the linearised pendulum (Fig. 5.4); dash-dotted: the Riccati solution (5.35-5.37)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--vg-trials", type=int, default=30, help="value-gradient trials per seed (2 s each)")
    ap.add_argument("--adc-trials", type=int, default=300, help="actor-disturber-critic trials per seed")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    jobs = ([("value_gradient", s, args.vg_trials) for s in range(args.seeds)]
            + [("actor_disturber_critic", s, args.adc_trials) for s in range(args.seeds)])
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        runs = list(pool.map(run_seed, jobs))
    wall = time.perf_counter() - t0
    summary = summarise(runs)
    result = {"experiment": "E8", "thesis": THESIS, "ours": {k: summary[k] for k in ("riccati", "value_gradient",
                                                                                      "actor_disturber_critic")},
              "seeds": args.seeds, "per_seed": summary["per_seed"], "wall_s": round(wall, 1),
              "date": dt.date.today().isoformat(), "command": " ".join(["python", "bench/e8.py", *sys.argv[1:]])}
    (HERE / "results" / "E8.json").write_text(json.dumps(result, indent=1) + "\n")
    plot(runs, summary, HERE / "results" / "E8_convergence.png")
    for kind in ("value_gradient", "actor_disturber_critic"):
        s = summary[kind]
        print(f"{kind}: P rel. error final min/median/max {s['p_rel_err_final']}, gains rel. error "
              f"Ku {s['Ku_rel_err']} Kw {s['Kw_rel_err']} (start {s['Ku_rel_err_start'][1]:.3f}); "
              f"seeds with P within 1 %: {s['seeds_p_within_1pct']}")
    print(f"Riccati: p {summary['riccati']['p']}, Ku {summary['riccati']['Ku']}, Kw {summary['riccati']['Kw']}; "
          f"{wall:.0f} s wall")
    return 0


if __name__ == "__main__":
    sys.exit(main())
