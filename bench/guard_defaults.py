"""The session guard's defaults, chosen by measurement (daemon/sessions/guard.py; daemon.toml
[learning] guard_window, guard_margin, guard_shrink).

    .venv/bin/python bench/guard_defaults.py [--seeds 3] [--trials 100] [--frozen 20] [--workers 2]

Offline learning sessions on the nominal robot from starts like the daemon's reset
(sim_bus.learning_env with 3 deg of start jitter: the trial stepper the daemon runs), from the
daemon's own parameter application (daemon.sessions.session.apply_learning_config) and the
guard after every trial as the session runs it (SessionGuard.after_trial, then finish). Three
cases:

- "shipped": the bundled weights (config/demo-weights.npz) under daemon.toml's [learning] as
  shipped (sec. 3.4: alpha 0.05, sigma 0.3 -> 0.05 over trials 0-150, the linear term
  unexplored);
- "degrading": the same with the linear term exploring at training's last spread
  (linear_spread 0.15), which takes the stand-up apart (bench/RESULTS.md, "Frozen controllers
  through the daemon"): the case the guard is for;
- "improving": weights that stand up poorly and that learning improves (`--improving-from`,
  by default the untuned final weights of seed 5 of `standup train --config
  config/train-route.toml --out bench/runs/route --seeds 7`, which stand the nominal robot up
  2 times in 20), shipped [learning]: a guard must not keep learning from improving them.

Each session runs `--trials` trials without an early end; its final weights (with the guard's
end on the best) are then judged frozen, `--frozen` trials on their own starts. Per guard
setting and case: stand-ups during the session (each fall is wear on a real robot), frozen
stand-ups after, fallbacks. Settings: no guard; window 5, 10, 20 x margin 0.1, 0.2 with shrink
0.5; window 10 with shrink 0 (no exploration after a fallback); any best fallen back to
(daemon.toml's guard_min_stand_ups was chosen after, on E5's runs from scratch). Summary
bench/results/guard_defaults.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from standup.config import default_path
from standup.daemon.runtime.config import LearningConfig, load_daemon_config
from standup.daemon.sessions.guard import SessionGuard
from standup.daemon.sessions.session import apply_learning_config
from standup.learning.trainer import run_trial
from standup.learning.weights import load_weights, read_weights
from standup.sim_bus.learning_env import Randomization, SimLearningEnv

HERE = Path(__file__).parent
#: (window, margin, shrink); window 0: no guard
SETTINGS = ((0, 0.0, 0.0),
            *((w, m, 0.5) for w in (5, 10, 20) for m in (0.1, 0.2)),
            (10, 0.1, 0.0), (10, 0.2, 0.0))
#: case: (weights, changes to the shipped [learning]); None: the --improving-from weights
CASES = {"shipped": (default_path("demo-weights.npz"), {}),
         "degrading": (default_path("demo-weights.npz"), {"linear_spread": 0.15}),
         "improving": (None, {})}


def session(weights: Path, cfg: LearningConfig, setting: tuple[int, float, float], seed: int,
            trials: int, frozen: int) -> dict:
    """One offline session and the frozen judgement of the weights it ends with."""
    header, _ = read_weights(weights)
    agent, _ = load_weights(weights, header["robot_fingerprint"])
    apply_learning_config(agent, cfg)
    agent.trials = agent.successes = 0             # eq. 3.21's m1, m2 count the session's trials
    agent.rng = np.random.default_rng([seed, 0x6A4D])
    env = SimLearningEnv(seed=seed, randomization=Randomization(start_jitter_deg=3.0))
    window, margin, shrink = setting
    # min_stand_ups 1: any best is fallen back to, the rule these settings were chosen under;
    # daemon.toml's guard_min_stand_ups = 2 was chosen after, on E5's runs from scratch
    guard = SessionGuard(window, margin, shrink, min_stand_ups=1) if window else None
    if guard is not None:
        guard.start(agent)
    stood = []
    for _ in range(trials):
        stood.append(run_trial(agent, env).outcome == "stood")
        if guard is not None and (d := guard.after_trial(agent, stood[-1])) is not None and d.agent is not None:
            agent = d.agent
    if guard is not None and (d := guard.finish(agent)) is not None and d.agent is not None:
        agent = d.agent
    apply_learning_config(agent, dataclasses.replace(cfg, learn=False))
    judge = SimLearningEnv(seed=10_000 + seed, randomization=Randomization(start_jitter_deg=3.0))
    after = sum(run_trial(agent, judge).outcome == "stood" for _ in range(frozen))
    return {"stood_in_session": int(sum(stood)), "stood_last_20": int(sum(stood[-20:])),
            "frozen_after": int(after), "fallbacks": guard.fallbacks if guard is not None else 0}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--trials", type=int, default=100, help="trials per session")
    ap.add_argument("--frozen", type=int, default=20, help="frozen trials judging each session's end")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--improving-from", type=Path, default=HERE / "runs" / "route" / "seed_5" / "final.npz",
                    help="the weights of the improving case (left out if the file is not there)")
    ap.add_argument("--out", type=Path, default=HERE / "results" / "guard_defaults.json")
    a = ap.parse_args(argv)
    shipped = load_daemon_config(default_path("daemon.toml"))[0].learning
    cases = {c: (w or a.improving_from, changes) for c, (w, changes) in CASES.items()
             if w is not None or a.improving_from.exists()}
    jobs = [(case, setting, seed) for case in cases for setting in SETTINGS for seed in range(a.seeds)]
    with ProcessPoolExecutor(a.workers) as pool:
        futures = [pool.submit(session, cases[case][0], dataclasses.replace(shipped, **cases[case][1]), setting,
                               seed, a.trials, a.frozen) for case, setting, seed in jobs]
        results = [f.result() for f in futures]
    rows = []
    for sched in cases:
        for setting in SETTINGS:
            runs = [r for (s, g, _), r in zip(jobs, results) if s == sched and g == setting]
            rows.append({"case": sched, "window": setting[0], "margin": setting[1], "shrink": setting[2],
                         "stood_in_session": [r["stood_in_session"] for r in runs],
                         "frozen_after": [r["frozen_after"] for r in runs],
                         "fallbacks": [r["fallbacks"] for r in runs],
                         "mean_stood_in_session": round(float(np.mean([r["stood_in_session"] for r in runs])), 1),
                         "mean_frozen_after": round(float(np.mean([r["frozen_after"] for r in runs])), 1)})
            print(rows[-1], flush=True)
    res = {"experiment": "guard_defaults", "robot": "nominal, 3-deg start jitter",
           "cases": {c: {"weights": str(w.resolve().relative_to(HERE.parent.resolve())), "learning_changes": ch}
                     for c, (w, ch) in cases.items()},
           "trials_per_session": a.trials, "frozen_trials": a.frozen, "seeds": a.seeds, "rows": rows,
           "date": dt.date.today().isoformat(),
           "command": ".venv/bin/python bench/guard_defaults.py " + " ".join(argv if argv is not None else sys.argv[1:])}
    a.out.write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
