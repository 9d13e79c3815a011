"""What E1's runs do at the top: which routes on the foot they keep to, and how those end.

    .venv/bin/python bench/e1_top.py [--exp E1e] [--route-exp E6gJ] [--replay 3]

Reads the trial records and final weights of `bench/reproduce.py <exp>` (bench/runs/<exp>/,
made first by that command; kept out of git) and prints per run: the first trial that achieved a
theta_m = 0 posture and upright's 10-deg ball, how the trials that achieved upright ended, and
how many of them had bent the knee on the foot first (a theta_m = 0 posture with theta2 = 25
deg achieved before upright; route H keeps it straight); and the upper level's greedy choice at
(30, -100, 0) from the final weights' Q, (0, -150, 0) (route H) against (0, -150, 25).
For a fixed-route experiment (`--route-exp`, e.g. E6gJ): how the trials after the first 200
that achieved every sub-goal ended, per run. `--replay SEED` replays that run's final weights
frozen once offline (the learner's trial path, nominal robot) and prints the rise: theta_m
where the final option takes over, the hip's fastest rate before it, the mean pitch rate 0.1-0.4 s
after, the outcome. Writes bench/results/e1_top_<exp>.json.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import sys
from pathlib import Path

import numpy as np

from standup.config import default_path
from standup.learning.trainer import run_trial
from standup.learning.weights import load_weights, robot_fingerprint
from standup.sim_bus.learning_env import SimLearningEnv

HERE = Path(__file__).parent
D = math.pi / 180.0
UPRIGHT = (0, 0, 0)


def _rows(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def _achieved(r: dict) -> list[tuple[int, ...]]:
    return [tuple(int(round(v)) for v in p) for p in r["path"][:r["achieved"]]]


def run_top(rows: list[dict]) -> dict:
    """One run's top: first theta_m = 0 posture and upright, the upright trials' outcomes."""
    on_foot = next((r["trial"] for r in rows if any(p[0] == 0 for p in _achieved(r))), None)
    up = [r for r in rows if UPRIGHT in _achieved(r)]
    bent = [r for r in up if any(p[0] == 0 and p[2] == 25 for p in _achieved(r)[:-1])]
    return {"first_on_foot": on_foot, "first_upright": up[0]["trial"] if up else None,
            "upright_trials": len(up), "upright_stood": sum(r["outcome"] == "stood" for r in up),
            "upright_knee_bent_first": len(bent), "stood": sum(r["outcome"] == "stood" for r in rows)}


def choice_at_30(weights: Path, fp: str) -> dict:
    """Q at (30, -100, 0) for route H's next posture against the knee-bent one, and M(T)."""
    agent = load_weights(weights, fp)[0]
    g = agent.grid
    cell = g.cell(np.radians((30.0, -100.0, 0.0)))
    q = {}
    for u in range(g.n_actions):
        if g.valid[cell, u]:
            q[tuple(int(round(v / D)) for v in g.point(g.next_cell(cell, u)))] = float(agent.q.q[cell, u])
    return {"q_to_0_-150_0": round(q[(0, -150, 0)], 3), "q_to_0_-150_25": round(q[(0, -150, 25)], 3),
            "m": [agent.depth.m(t) for t in range(1, 11)]}


def route_ends(rows: list[dict], after: int = 200) -> dict:
    n = max((len(r["path"]) for r in rows), default=0)       # the route's length
    full = [r for r in rows[after:] if r["achieved"] == n]
    return {"trials_after": len(rows[after:]), "all_achieved": len(full),
            "fell": sum(r["outcome"] == "fell" for r in full), "stood": sum(r["outcome"] == "stood" for r in full)}


def replay(weights: Path, fp: str, env_seed: int = 5) -> dict:
    """One frozen trial offline: the rise into upright's ball and what follows."""
    agent = load_weights(weights, fp)[0]
    agent.frozen = True
    samples: list[tuple[float, float, float, float, int]] = []
    env = SimLearningEnv(seed=env_seed)
    rec = run_trial(agent, env, lambda o: samples.append(
        (o.t, o.theta_m / D, o.x[4] / D, o.x[3] / D, getattr(agent, "goal_cell", -1))))
    enter = next((i for i, s in enumerate(samples) if s[4] == agent.final_cell), None)
    out: dict = {"outcome": rec.outcome, "path": rec.path}
    if enter is not None:
        t0 = samples[enter][0]
        after = [s[3] for s in samples[enter:] if 0.1 <= s[0] - t0 <= 0.4]
        out |= {"t_final_option_s": round(t0, 2), "theta_m_there_deg": round(samples[enter][1], 1),
                "hip_rate_max_before_deg_s": round(float(max(abs(s[2]) for s in samples[:enter + 1]))),
                "pitch_rate_0.1_to_0.4_s_after_deg_s": round(float(np.mean(after)), 1),
                "theta_m_last_deg": round(samples[-1][1], 1)}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--exp", default="E1e")
    ap.add_argument("--route-exp", default="E6gJ")
    ap.add_argument("--replay", type=int, default=3, help="replay this seed's final weights (-1: none)")
    ap.add_argument("--runs", type=Path, default=HERE / "runs")
    a = ap.parse_args(argv)
    fp = robot_fingerprint(default_path("robot.urdf"), default_path("robot.toml"))
    seeds = sorted(a.runs.glob(f"{a.exp}/seed_*/trials.jsonl"))
    if not seeds:
        print(f"e1_top: no runs of {a.exp} in {a.runs} (run bench/reproduce.py {a.exp} first)", file=sys.stderr)
        return 2
    res: dict = {"exp": a.exp, "runs": {}}
    for t in seeds:
        seed = t.parent.name
        top = run_top(_rows(t))
        if (t.parent / "final.npz").exists():
            top |= choice_at_30(t.parent / "final.npz", fp)
        res["runs"][seed] = top
        print(seed, {k: v for k, v in top.items() if k != "m"}, flush=True)
    route = sorted(a.runs.glob(f"{a.route_exp}/seed_*/trials.jsonl"))
    if route:
        res["route"] = {"exp": a.route_exp, "runs": {t.parent.name: route_ends(_rows(t)) for t in route}}
        tot = {k: sum(r[k] for r in res["route"]["runs"].values()) for k in ("trials_after", "all_achieved", "fell", "stood")}
        res["route"]["total"] = tot
        print(a.route_exp, "after trial 200:", tot)
    if a.replay >= 0:
        res["replay"] = {"seed": a.replay, **replay(a.runs / a.exp / f"seed_{a.replay}" / "final.npz", fp)}
        print("replay", res["replay"])
    res |= {"date": dt.date.today().isoformat(), "command": ".venv/bin/python bench/e1_top.py " + " ".join(argv or sys.argv[1:])}
    (HERE / "results" / f"e1_top_{a.exp}.json").write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
