"""Thesis reproductions of chapter 3 with `standup train`, resumable, figures beside the thesis's.

    python bench/reproduce.py E1|E1b|E1c|E1d|E1e|E1f|E1g|E1h|E1cell|E1r15|E1r20|E2|E2ar15|E2a|E2b|E2c|E3|E4 \
        [--seeds 10] [--workers 2] [--ray [ADDRESS]]
    python bench/reproduce.py E6|E6b|E6g|E6gs|E6gJ|E6gJs|E6gJf|E7|E7h|E7r [...]

Runs live in bench/runs/<id>/ (per-seed trial records, checkpoints, weights; started again, each
seed resumes from its checkpoint). The summary goes to bench/results/<id>.json and a markdown
table is printed for bench/RESULTS.md. `--summary-only` summarises the runs as they are, without
training; a summary (and its learning curve) that would change only its date is left as it is,
and without runs nothing is written (a fresh clone has none).

E1  sec. 3.3.1: three-link robot, 10 runs of up to 1000 trials, a run ends at its 10th stand-up.
    Thesis: 7/10 runs succeed, 749 trials to the 10th success (mean over successful runs),
    4.3 sub-goals, 30 min of simulated time.
E6  sec. 4.8: chapter 4's learner (config/train-ch4.toml: SMDP Q-learning upper level, 4.35 and
    4.40; option learning with the linear term of 4.41; the final option learning the hold) on
    the three-link robot with the thesis's 10-deg sub-goal test, 10 runs of up to 1000 trials.
    Thesis: "successfully stand-up with 747 trials" (no number of runs given).
E6b  E6 with the lower level of config/train-ch4-all.toml: every option learns 4.41's term on
    every angle and rate, initialised as a stiffer, better damped PD toward its sub-goal, ranked
    by its own reward (4.42, 4.43) and explored as often as it fails. Compared with E6's figure.
E6g  E6b's lower level on a fixed route of seven grid postures, one step apart in the upper
    level's action set (config/train-ch4-grid-route.toml), each achieved by the 10-deg test:
    whether the lower level passes the grid's postures and stands when given the sequence.
    E6gJ: the same on route J, the route with the knee bent on the foot that E1e's seed 3 kept to
    ((0, -150, 25), (0, -100, 25) where route H has the knee straight); E6gJs: E6gJ with the
    linear term's spread started at 0.5 and kept above 0.15 (learning.actor_critic's defaults;
    E6b: 0.3 and 0.05); E6gs: E6g with that spread; E6gJf: E6gJ with that spread for the final
    option alone (HRLParams.final_linear_sigma).
E7h  sec. 4.9 as E7, on E6b's learner, the teacher a learned stand-up through the grid's
    postures (config/teacher-route-h.csv: E6g seed 0's weights, frozen, `bench/imitation.py
    --from-weights`): the upper level's initial action values along its via-points' cells.
E7  sec. 4.9: E6 with imitation: the upper level's initial action values from the via-points of
    the PD servo's own stand-up (config/teacher-pd.csv, made by bench/imitation.py; 10-deg fit).
    Thesis: 242 trials, about 4x faster than E6.
E7r  sec. 4.9 with the via-points as the sub-goals themselves (config/train-route.toml): the
    teacher's first via-point, then upright; the final option's linear term on the pitch learned
    by the cross-entropy method; each trial on a robot drawn anew (masses, friction, the
    inclinometer, latencies, the start); 10 runs of up to 1000 trials, a run ends at its 10th
    stand-up. Compared with E7's thesis figure. The bundled two-joint weights are this config's
    own 1000-trial run (config/DEMO.md).
E1b  E1 (chapter 3's upper level: Q(lambda), R_sub, gamma 0.5) over E6b's lower level (config/
    train-ch4-all.toml's actor-critic, noise and linear-term options, the final option learning
    the hold): the issue's "E1 again with whichever lower level is best". Compared with E1's.
    E1c: E1b with beta = 0.05 M(T) (sec. 3.3.1: 0.2); E1d: E1c with the linear term's
    generations of 8 options, the best 2 (E6b: 16, 4); E1e: E1b with those generations; E1f:
    E1b with generations of 6, the best 2; E1g: E1e with E6gJs's spread; E1h: E1e with that
    spread for the final option alone (HRLParams.final_linear_sigma).
E1cell  E1 with a sub-goal counted achieved once the robot is in its grid cell (HRLParams.reach
    = "cell") instead of within 10 deg of it: our robot's own stand-up passes the grid's
    postures at 9-17 deg (bench/RESULTS.md), so this asks what E1's 0/10 owes to that test.
    Compared with the same thesis figures as E1.
E1r20  E1 with a sub-goal achieved within 20 deg instead of 10 (HRLParams.reach_deg = 20): the
    PD servo's own stand-up passes the grid's theta_m = 30 and 0 postures at 14-22 deg
    (bench/e1_paths.py), so if E1's 0/10 is that 10-deg test, E1r20's runs stand up.
    Compared with the same thesis figures as E1. E1r15: the same at 15 deg.
E2  sec. 3.3.2, Table 3.2: the one-joint robot (theta2 servoed to 0), X = (theta_m, theta1),
    Delta theta_m = 30 deg and Delta theta1 = 25 (E2a), 30 (E2b), 50 (E2c) deg, sigma_1 = 0.3,
    otherwise sec. 3.3.1's values; 10 runs of up to 1000 trials, the 10th stand-up ends a run.
    `E2` runs the three one after the other. Over -150 <= theta1 <= 0 the three steps give 6, 5
    and 3 steps (the grid needs a whole number; all three divide 150). Thesis: 90% / 408 trials /
    6.3 sub-goals / 19 min; 100% / 375 / 4.5 / 16 min; 20% / 463 / 4 / 16 min.
E2ar15  E2a with a 15-deg sub-goal test instead of 10 (the diagnosis E1r15 makes for E1),
    compared with E2a's thesis figures.
E3  sec. 3.3.3: the plain actor-critic (learning.plain) on the one-joint robot, reward 3.22,
    10 runs of up to 2000 trials. The thesis's "learned to stand up within 1685 trials (averaged
    over 5 successful runs out of 10)" is read with sec. 3.3.1's measure, "the number of trials
    made before achieving 10 successful trials", so a run ends at its 10th stand-up here too.
    Thesis: 5/10 runs, 1685 trials, 56 min simulated.
E4  sec. 3.3.4: the hierarchy without R_sub on the one-joint robot, sec. 3.3.2's parameters
    (Delta theta1 = 30 deg, the best of Table 3.2: the text does not say which step) except
    that the noise "is always kept to sigma = 0.3": sigma_0 = sigma_1 = sigma_2 = 0.3 (the
    final sub-goal too) and V1 = 2, so that sigma = sigma_s min[1, max[0, V1 - V]] = 0.3 for
    every V <= 1 the lower level's rewards (3.19, 3.20) allow. Thesis: no run stood up within
    1000 trials of 10 (0/10); both "runs reaching 10 stand-ups" and "runs with any stand-up"
    are reported.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import json
import signal
import sys
from pathlib import Path

import numpy as np

from standup.config import default_path
from standup.daemon.training import train as traincmd
from standup.learning.actor_critic import ActorCriticParams
from standup.learning.hierarchy import HRLParams
from standup.learning.plain import PlainParams

HERE = Path(__file__).parent

#: The thesis's figures: sec. 3.3.1 (E1, 7 of 10 runs), Table 3.2 (E2a-c), sec. 3.3.3 (E3), sec. 3.3.4
#: (E4), sec. 4.8 (E6: "747 trials", no number of runs) and sec. 4.9 (E7: 242 trials). Each variant
#: is compared with the figures of the experiment it varies.
_E1 = {"runs_succeeding": 7, "of_runs": 10, "mean_trials_to_10th_success": 749, "subgoals": 4.3,
       "simulated_minutes": 30}
_E2A = {"runs_succeeding": 9, "of_runs": 10, "mean_trials_to_10th_success": 408, "subgoals": 6.3,
        "simulated_minutes": 19}
_E6 = {"runs_succeeding": None, "of_runs": None, "mean_trials_to_10th_success": 747, "subgoals": None,
       "simulated_minutes": None}
_E7 = _E6 | {"mean_trials_to_10th_success": 242}
THESIS = {
    **{e: dict(_E1) for e in ("E1", "E1b", "E1c", "E1d", "E1e", "E1f", "E1g", "E1h", "E1cell", "E1r15", "E1r20")},
    "E2a": _E2A, "E2ar15": dict(_E2A),
    "E2b": {"runs_succeeding": 10, "of_runs": 10, "mean_trials_to_10th_success": 375, "subgoals": 4.5,
            "simulated_minutes": 16},
    "E2c": {"runs_succeeding": 2, "of_runs": 10, "mean_trials_to_10th_success": 463, "subgoals": 4.0,
            "simulated_minutes": 16},
    "E3": {"runs_succeeding": 5, "of_runs": 10, "mean_trials_to_10th_success": 1685, "subgoals": None,
           "simulated_minutes": 56},
    "E4": {"runs_succeeding": 0, "of_runs": 10, "runs_with_a_stand_up": 0,
           "mean_trials_to_10th_success": None, "subgoals": None, "simulated_minutes": None},
    **{e: dict(_E6) for e in ("E6", "E6b", "E6g", "E6gs", "E6gJ", "E6gJs", "E6gJf")},
    **{e: dict(_E7) for e in ("E7", "E7h", "E7r")},
}
#: Experiments that are run as a group, one after the other.
GROUPS = {"E2": ("E2a", "E2b", "E2c")}
#: Delta theta1 of Table 3.2, deg.
E2_STEP_DEG = {"E2a": 25.0, "E2b": 30.0, "E2c": 50.0}
#: Route J (E6gJ): route H with the knee bent on the foot, as E1e's seed 3 chose it, deg.
ROUTE_J = ((90.0, -50.0, 25.0), (60.0, -100.0, 25.0), (30.0, -100.0, 0.0), (0.0, -150.0, 25.0),
           (0.0, -100.0, 25.0), (0.0, -50.0, 0.0), (0.0, 0.0, 0.0))
#: The linear term's spread of E6gs, E6gJs and E1g: learning.actor_critic's defaults (started at
#: 0.5, kept above 0.15), wider than config/train-ch4-all.toml's 0.3 and 0.05.
WIDE = {"linear_sigma": ActorCriticParams.linear_sigma, "linear_sigma_min": ActorCriticParams.linear_sigma_min}
#: The same for the final option alone (E6gJf, E1h): HRLParams.final_linear_sigma.
FINAL_WIDE = (ActorCriticParams.linear_sigma, ActorCriticParams.linear_sigma_min)
#: The linear term's generations half the size (E6b: 16 options, the best 4).
HALF = {"linear_population": 8, "linear_elite": 2}
#: What each variant changes in the agent of the experiment it varies (E1b's: E1 over E6b's lower
#: level; E6g's): HRLParams fields, and within `qlambda` and `actor_critic` their fields.
VARIANTS: dict[str, dict] = {
    "E1b": {},
    "E1c": {"qlambda": {"beta_per_trial": 0.05}},              # greedy four times more slowly
    "E1d": {"qlambda": {"beta_per_trial": 0.05}, "actor_critic": HALF},
    "E1e": {"actor_critic": HALF},
    "E1f": {"actor_critic": {"linear_population": 6, "linear_elite": 2}},
    "E1g": {"actor_critic": HALF | WIDE},
    "E1h": {"actor_critic": HALF, "final_linear_sigma": FINAL_WIDE},
    "E6gs": {"actor_critic": WIDE},
    "E6gJ": {"route_deg": ROUTE_J},
    "E6gJs": {"route_deg": ROUTE_J, "actor_critic": WIDE},
    "E6gJf": {"route_deg": ROUTE_J, "final_linear_sigma": FINAL_WIDE},
}


def _vary(agent: HRLParams, qlambda: dict | None = None, actor_critic: dict | None = None, **fields) -> HRLParams:
    """`agent` with a VARIANTS entry's changes."""
    if qlambda:
        fields["qlambda"] = dataclasses.replace(agent.qlambda, **qlambda)
    if actor_critic:
        fields["actor_critic"] = dataclasses.replace(agent.actor_critic, **actor_critic)
    return dataclasses.replace(agent, **fields)


def _one_joint(agent: HRLParams, dtheta1_deg: float) -> HRLParams:
    """The sec. 3.3.2 robot: X = (theta_m, theta1), Delta theta_m = 30 deg, sigma_1 = 0.3."""
    return dataclasses.replace(agent, one_joint=True, grid_lo_deg=(0.0, -150.0), grid_hi_deg=(90.0, 0.0),
                               grid_step_deg=(30.0, dtheta1_deg),
                               noise=dataclasses.replace(agent.noise, sigma1=0.3))


def config_for(exp: str) -> traincmd.TrainConfig:
    """The TrainConfig of one experiment: train.toml's (the thesis's sec. 3.3.1 values) with the
    changes each section states (see the module doc)."""
    if exp == "E7r":   # the config trains the bundled weights on; the experiment ends at the 10th
        return dataclasses.replace(traincmd.load_train_config(default_path("train-route.toml"))[0],
                                   stop_after_successes=10)
    if exp in ("E6", "E6b", "E6g", "E6gs", "E6gJ", "E6gJs", "E6gJf", "E7", "E7h"):
        name = {"E6b": "train-ch4-all.toml", "E7h": "train-ch4-all.toml", "E6": "train-ch4.toml",
                "E7": "train-ch4.toml"}.get(exp, "train-ch4-grid-route.toml")
        cfg = traincmd.load_train_config(default_path(name))[0]
        cfg = dataclasses.replace(cfg, agent=_vary(cfg.agent, **VARIANTS.get(exp, {})))
        if exp in ("E7", "E7h"):
            teacher = "teacher-pd.csv" if exp == "E7" else "teacher-route-h.csv"
            cfg = dataclasses.replace(cfg, imitation=traincmd.ImitationConfig(teacher=teacher))
        return cfg
    cfg, path = traincmd.load_train_config(None)
    if exp == "E1":
        return cfg
    if exp in ("E1b", "E1c", "E1d", "E1e", "E1f", "E1g", "E1h"):   # chapter 3's upper level over E6b's lower level
        low = traincmd.load_train_config(default_path("train-ch4-all.toml"))[0].agent
        agent = dataclasses.replace(cfg.agent, actor_critic=low.actor_critic, noise=low.noise,
                                    hold_learning=low.hold_learning, linear_modules=low.linear_modules,
                                    linear_score=low.linear_score, linear_explore=low.linear_explore,
                                    linear_pd_deg=low.linear_pd_deg)
        return dataclasses.replace(cfg, agent=_vary(agent, **VARIANTS[exp]))
    if exp == "E1cell":
        return dataclasses.replace(cfg, agent=dataclasses.replace(cfg.agent, reach="cell"))
    if exp in ("E1r15", "E1r20"):
        return dataclasses.replace(cfg, agent=dataclasses.replace(cfg.agent, reach_deg=float(exp[3:])))
    if exp in E2_STEP_DEG:
        return dataclasses.replace(cfg, trials=1000, agent=_one_joint(cfg.agent, E2_STEP_DEG[exp]))
    if exp == "E2ar15":
        agent = dataclasses.replace(_one_joint(cfg.agent, E2_STEP_DEG["E2a"]), reach_deg=15.0)
        return dataclasses.replace(cfg, trials=1000, agent=agent)
    if exp == "E3":
        return traincmd.with_robot(dataclasses.replace(cfg, trials=2000, agent_kind="plain", plain=PlainParams()), path)
    if exp == "E4":
        agent = _one_joint(cfg.agent, 30.0)
        agent = dataclasses.replace(agent, use_r_sub=False,
                                    noise=dataclasses.replace(agent.noise, sigma0=0.3, sigma1=0.3, sigma2=0.3),
                                    actor_critic=dataclasses.replace(agent.actor_critic, v1=2.0))
        return dataclasses.replace(cfg, trials=1000, agent=agent)
    raise SystemExit(f"unknown experiment {exp!r} (known: {', '.join([*THESIS, *GROUPS])})")


def summarise(exp: str, rows: dict[int, list[dict]], seeds: list[int], needed: int, max_trials: int) -> dict:
    runs = []
    for s, rs in sorted(rows.items()):
        hit = next((r for r in rs if r.get("successes") == needed), None)
        stood = [r for r in rs if r["outcome"] == "stood"]
        runs.append({"seed": s, "trials_run": len(rs), "successes": len(stood),
                     "trial_of_10th_success": hit["trial"] if hit else None,
                     "subgoals_in_successes": float(np.mean([r["subgoals"] for r in stood])) if stood else None,
                     "simulated_min_to_10th": round(sum(r["duration"] for r in rs[:hit["trial"]]) / 60, 1) if hit else None})
    done = [r for r in runs if r["trial_of_10th_success"] is not None]
    finished = [r for r in runs if r["trial_of_10th_success"] is not None or r["trials_run"] >= max_trials]
    ours = {
        "runs_succeeding": len(done), "of_runs": len(runs), "runs_finished": len(finished),
        "runs_with_a_stand_up": sum(r["successes"] > 0 for r in runs),
        "mean_trials_to_10th_success": float(np.mean([r["trial_of_10th_success"] for r in done])) if done else None,
        "subgoals": float(np.mean([r["subgoals_in_successes"] for r in done])) if done else None,
        "simulated_minutes": float(np.mean([r["simulated_min_to_10th"] for r in done])) if done else None,
    }
    # Where learning gets stuck: how often each sub-goal was chosen and achieved, all seeds.
    tried: dict[str, int] = {}
    achieved: dict[str, int] = {}
    for rs in rows.values():
        for r in rs:
            for i, p in enumerate(r["path"]):
                key = ",".join(f"{v:g}" for v in p)
                tried[key] = tried.get(key, 0) + 1
                achieved[key] = achieved.get(key, 0) + (i < r["achieved"])
    subgoals = {k: {"chosen": n, "achieved": achieved[k]} for k, n in sorted(tried.items(), key=lambda kv: -kv[1])}
    return {"experiment": exp, "thesis": THESIS[exp], "ours": ours, "runs": runs, "seeds": len(seeds),
            "subgoals_chosen_achieved": subgoals,
            "date": dt.date.today().isoformat(), "command": ".venv/bin/python bench/reproduce.py " + " ".join(sys.argv[1:])}


def table(res: dict) -> str:
    t, o = res["thesis"], res["ours"]
    fmt = lambda v, nd=0: "-" if v is None else (f"{v:.{nd}f}" if isinstance(v, float) else str(v))
    lines = ["| measure | thesis | ours |", "|---|---|---|",
             f"| runs reaching 10 stand-ups | {fmt(t['runs_succeeding'])}/{fmt(t['of_runs'])} | "
             f"{o['runs_succeeding']}/{o['of_runs']}"
             f" ({o['runs_finished']} finished) |",
             f"| runs with any stand-up | {fmt(t.get('runs_with_a_stand_up'))} | {o['runs_with_a_stand_up']} |",
             f"| mean trials to the 10th stand-up | {fmt(t['mean_trials_to_10th_success'])} | "
             f"{fmt(o['mean_trials_to_10th_success'])} |",
             f"| sub-goals in a stand-up | {fmt(t['subgoals'], 1)} | {fmt(o['subgoals'], 1)} |",
             f"| simulated minutes to the 10th | {fmt(t['simulated_minutes'])} | {fmt(o['simulated_minutes'], 1)} |"]
    return "\n".join(lines)


#: Keys of a summary that say when and how it was made, not what the runs found.
BOOKKEEPING = ("date", "command")


def unchanged(path: Path, res: dict) -> bool:
    """Whether the summary at `path` says what `res` says, its date and command aside."""
    try:
        old = json.loads(path.read_text())
    except (OSError, ValueError):
        return False
    strip = lambda d: {k: v for k, v in d.items() if k not in BOOKKEEPING} if isinstance(d, dict) else d
    # through JSON and back, so that tuples and lists compare as the file holds them
    return strip(old) == strip(json.loads(json.dumps(res)))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="chapter 3 reproductions")
    ap.add_argument("experiment", choices=sorted([*THESIS, *GROUPS]))
    ap.add_argument("--seeds", type=int, default=10, help="seeds 0 .. N-1 (default: %(default)s)")
    ap.add_argument("--workers", type=int, help="seeds running at once (default: one per CPU here; with --ray, "
                                                "all, as the cluster's CPUs allow)")
    ap.add_argument("--ray", nargs="?", const="local", metavar="ADDRESS",
                    help="run the seeds as Ray tasks (see `standup train --help`); every node must see --runs")
    ap.add_argument("--summary-only", action="store_true",
                    help="summarise what the runs have so far; a summary that would change only its date "
                         "is left as it is, and so is its learning curve")
    ap.add_argument("--runs", type=Path, default=HERE / "runs", help="where the runs live (default: bench/runs)")
    ap.add_argument("--results", type=Path, default=HERE / "results",
                    help="where summaries and curves go (default: bench/results)")
    a = ap.parse_args(argv)
    for exp in GROUPS.get(a.experiment, (a.experiment,)):
        cfg = config_for(exp)
        out = a.runs / exp
        seeds = list(range(a.seeds))
        if not a.summary_only:
            traincmd.train_seeds(cfg, traincmd.default_path("train.toml"), out, seeds, a.workers, ray=a.ray)
        records = traincmd.read_records(out, seeds)
        if not records:
            # an empty summary would replace the tracked one (a fresh clone has no runs)
            print(f"reproduce.py: no runs of {exp} in {out} to summarise (run it without --summary-only "
                  f"first)", file=sys.stderr)
            return 2
        res = summarise(exp, records, seeds, cfg.target, cfg.trials)
        path = a.results / f"{exp}.json"
        print(f"{exp}:")
        print(table(res))
        if unchanged(path, res):
            print(f"unchanged: {path} and its learning curve (the runs say what it says)")
            continue
        a.results.mkdir(parents=True, exist_ok=True)
        traincmd.plot_learning_curves(a.results, records, cfg.target, name=f"{exp}_learning_curve.png")
        path.write_text(json.dumps(res, indent=1) + "\n")
        print(f"written: {path}")
    return 0


if __name__ == "__main__":
    signal.signal(signal.SIGTERM, traincmd._interrupt)   # SIGTERM stops the seeds as Ctrl-C does
    try:
        raise SystemExit(main())
    except KeyboardInterrupt:        # Ctrl-C or SIGTERM: every seed stopped, each resumes next time
        print("stopped: started again, each seed resumes from its last checkpoint", file=sys.stderr)
        raise SystemExit(130) from None
