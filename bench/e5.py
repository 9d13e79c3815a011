"""E5 (sec. 3.4): learning on a perturbed robot from simulation weights, against learning there
from scratch, through the whole CAN path.

    .venv/bin/python bench/e5.py [--source tuned] [--robots sim_real,other] [--trials 200]
                                 [--successes 5] [--workers 2] [--scratch-runs N]
                                 [--no-references] [--summary-only]

Each run is a `standup demo` process (the daemon and the simulated robot on a private bus, in
lockstep) with the daemon's [learning] parameters, which are sec. 3.4's (alpha_c = alpha_a =
0.05; eq. 3.21 with sigma1 = 0.3, sigma2 = 0.05, m1 = 0, m2 = 150) and its session guard
(daemon/sessions/guard.py), up to 200 trials, ended at the 5th stand-up (Fig. 3.17). The robots:

- sim_real: config/sim-real.toml (robot-real.toml: link masses x1.10 / 0.92 / 1.15, joint and
  ground friction, inclinometer bias and noise, encoder zeros off by +3.0 / -2.5 deg (hip /
  knee); 2 ticks of sensor and 1 of command latency);
- other: config/sim-other.toml (robot-other.toml: masses x0.90 / 1.12 / 0.92, other joint
  friction, ground friction and contact, inclinometer bias and noise, encoder zeros off by
  -2.0 / +3.5 deg; 1 tick of sensor and 2 of command latency; one frame in a hundred lost
  from every sensor), which no weights were chosen on.

The encoders' zeros are their robot files' [sensors.encoder] zero_offset_deg. Before its runs,
e5 calibrates each robot through the daemon (bench/demo_runs.py's `calibrate`, as `standup ctl
calibrate`: the joints homed against their stops, the inclinometer's bias at rest), once, into
bench/runs/E5/calibration/<sim config>.json, kept there for the runs that resume; every run on
the robot loads it (in the summary, per robot). Delete the file to measure again.

Per robot:
- transfer: one run per source seed, from its final weights;
- scratch: runs from untrained weights of the same agent (seeds 0, 1, ...; as many as transfer
  runs unless --scratch-runs says otherwise);
- frozen before / after: each transfer run's starting weights, and the weights its session
  ended with (its last checkpoint), for 20 trials each with the learner frozen and no
  exploration noise (`standup demo --frozen --schedule none`), on the same robot: does
  learning there keep what it started with? And the starting weights on the nominal robot
  as the reference, on the project's physics (config/sim.toml) and on MuJoCo's
  (config/sim-mujoco.toml).

Sources: "tuned" (the default), the two-joint weights of `standup train --config
config/train-route.toml --out bench/runs/route --seeds 7`, each seed's final weights tuned over
drawn robots by `bench/tune_final.py --from bench/runs/route/seed_S/final.npz --out
bench/runs/tune/seed_S` (bench/runs/tune/seed_S/final.npz; the bundled weights are seed 0's,
config/DEMO.md); "route", those runs' final weights untuned (bench/runs/route/seed_S/final.npz);
"E2b", the one-joint weights of the E2b reproduction's successful seeds
(config/weights-E2b/seed_S/checkpoint.npz, see config/WEIGHTS.md). The two-joint sources'
from-scratch runs are the same runs (bench/runs/E5/scratch/).
Thesis: 6 of 7 runs stood within 200 trials, 164 trials on average to the 5th success.

Runs in bench/runs/E5/<source>/<robot>/<kind>/seed_S/ (session directory, .rrd, demo.json); a
run whose demo.json says it ran to its end (its trials, its stand-ups, or stopped by the safety
layer) is done, an interrupted one resumes from its last checkpoint. The summary goes to
bench/results/E5.json (tuned), E5_route.json or E5_E2b.json, with a plot.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))

from demo_runs import CALIBRATED, calibrate, calibration_of, demo_command, run_demo  # noqa: E402
from demo_runs import ROBOTS as SIM  # noqa: E402
from reproduce import config_for  # noqa: E402

from standup.config import default_path  # noqa: E402
from standup.learning.hierarchy import HierarchicalAgent  # noqa: E402
from standup.learning.weights import read_weights, robot_fingerprint, save_weights, write_atomic  # noqa: E402

THESIS = {"runs_standing_within_200": 6, "of_runs": 7, "mean_trials_to_5th_success": 164}
FROZEN_TRIALS = 20
ROBOTS = {r: SIM[r] for r in ("sim_real", "other")}
REFERENCES = {r: SIM[r] for r in ("mujoco", "nominal")}
#: source -> (the experiment whose agent the scratch runs start untrained, results file)
SOURCES = {"tuned": ("E7r", "E5.json"), "route": ("E7r", "E5_route.json"), "E2b": ("E2b", "E5_E2b.json")}
#: how a session may end: an "aborted" one was stopped by the safety layer (a limit, a stale
#: sensor), which on a real robot ends it too; a "reset failed" one left the robot on its back
#: and the rig could not turn it over and resume (the daemon in FAULT by then): it ended there
FINISHED = ("trials done", "successes reached", "aborted", "reset failed")
#: where each source's weights come from: the two-joint training runs (chapter 4's hierarchy with
#: the teacher's via-points as its route, E7r's learner) or the one-joint reproduction
SOURCE_RUNS = {
    "tuned": "two-joint: the final weights of `standup train --config config/train-route.toml --out bench/runs/route "
             "--seeds 7`, seed S's final option tuned by `bench/tune_final.py --from bench/runs/route/seed_S/final.npz "
             "--out bench/runs/tune/seed_S`",
    "route": "two-joint: the final weights of `standup train --config config/train-route.toml --out bench/runs/route "
             "--seeds 7`, untuned",
    "E2b": "one-joint: the E2b reproduction's successful seeds (config/weights-E2b/, config/WEIGHTS.md)",
}


def source_weights(source: str) -> dict[int, Path]:
    """{seed: weights file} of the source runs."""
    if source in ("route", "tuned"):
        runs = HERE / "runs" / ("route" if source == "route" else "tune")
        return {int(d.name.split("_")[1]): d / "final.npz"
                for d in sorted(runs.glob("seed_*")) if (d / "final.npz").exists() and tuning_done(d)}
    res = json.loads((HERE / "results" / f"{source}.json").read_text())
    return {r["seed"]: HERE.parent / "config" / f"weights-{source}" / f"seed_{r['seed']}" / "checkpoint.npz"
            for r in res["runs"] if r["trial_of_10th_success"] is not None}


def tuning_done(d: Path) -> bool:
    """A run directory of `standup train` (no state.json), or a finished bench/tune_final.py run."""
    state = d / "state.json"
    if not state.exists():
        return True
    s = json.loads(state.read_text())
    return s["generation"] >= s["params"]["generations"]


def scratch_weights(source: str, seed: int, path: Path) -> Path:
    """Untrained weights of the source experiment's agent, for the from-scratch baseline."""
    if not path.exists():
        agent = HierarchicalAgent(config_for(SOURCES[source][0]).agent, np.random.default_rng(1000 + seed))
        fp = robot_fingerprint(default_path("robot.urdf"), default_path("robot.toml"))
        path.parent.mkdir(parents=True, exist_ok=True)
        save_weights(path, agent, fp, {"scratch_seed": seed})
    return path


def finished(out: Path) -> dict | None:
    """The run's demo.json if it ran to its end (not stopped by a signal or a failure)."""
    done = out / "demo.json"
    if not done.exists():
        return None
    demo = json.loads(done.read_text())
    return demo if (demo.get("end") or {}).get("outcome") in FINISHED else None


def run_one(weights: Path, out: Path, trials: int, successes: int, sim: str, frozen: bool = False,
            calibration: Path | None = None) -> dict:
    demo = finished(out)
    if demo is not None:
        return demo
    resume = (out / "sessions").is_dir() and any((out / "sessions").glob("*/checkpoint-*.npz"))
    code, _ = run_demo(demo_command(weights, sim, out, trials, successes, frozen=frozen, resume=resume,
                                    calibration=calibration), out, out / "demo.log")
    demo = finished(out)
    if demo is None:        # a session that ended (above) may exit non-zero: its demo.json says how
        raise SystemExit(f"E5 run {out} did not finish (exit {code}); see {out / 'demo.log'}")
    return demo


def final_weights(out: Path) -> Path:
    """The weights a finished learning run's session ended with (its last checkpoint)."""
    found = sorted(out.glob("sessions/*/checkpoint-*.npz"))
    if not found:
        raise SystemExit(f"E5: {out} has no checkpoint to judge")
    return found[-1]


def rows_of(out: Path) -> list[dict]:
    rows: list[dict] = []
    for d in sorted((out / "sessions").glob("*")):
        f = d / "trials.jsonl"
        if f.exists():
            rows += [json.loads(line) for line in f.read_text().splitlines()]
    return rows


def summarise(runs: list[tuple[int, Path]], needed: int, max_trials: int) -> dict:
    per = []
    for seed, d in runs:
        rows = rows_of(d)
        demo = json.loads((d / "demo.json").read_text()) if (d / "demo.json").exists() else {}
        stood = [r["trial"] for r in rows if r["outcome"] == "stood"]
        per.append({"seed": seed, "trials": len(rows), "stand_ups": len(stood),
                    "first_stand_up": stood[0] if stood else None,
                    "trial_of_5th": stood[needed - 1] if len(stood) >= needed else None,
                    "fallbacks": sum(1 for r in rows if (r.get("guard") or {}).get("event") == "fallback"),
                    "turnovers": demo.get("turnovers"), "wall_s": demo.get("wall_s"),
                    "calibrated": calibrated(demo),
                    "finished": (demo.get("end") or {}).get("outcome") in FINISHED})
    # the counts are over finished runs; a run begun and not finished is listed, not counted
    done = [r for r in per if r["finished"]]
    reached = [r for r in done if r["trial_of_5th"] is not None]
    return {"runs": per, "of_runs": len(done), f"runs_reaching_{needed}_within_{max_trials}": len(reached),
            "runs_with_a_stand_up": sum(r["stand_ups"] > 0 for r in done),
            "unfinished_seeds": [r["seed"] for r in per if not r["finished"]],
            "mean_trials_to_5th": round(float(np.mean([r["trial_of_5th"] for r in reached])), 1) if reached else None}


def calibrated(demo: dict) -> bool:
    """Did the run's daemon have a calibration in force (its demo.json)?"""
    return (demo.get("calibration") or {}).get("state") == "calibrated"


def frozen_counts(runs: list[tuple[int, Path]]) -> list[dict]:
    def demo_of(d: Path) -> dict:
        return json.loads((d / "demo.json").read_text()) if (d / "demo.json").exists() else {}
    return [{"seed": s, "trials": len(rows), "stand_ups": sum(r["outcome"] == "stood" for r in rows),
             "calibrated": calibrated(demo_of(d))}
            for s, d in runs if (rows := rows_of(d))]


def plot(curves: dict[str, dict[str, list[tuple[int, Path]]]], path: Path, max_trials: int) -> Path:
    """Per robot, stand-ups so far against trials: the mean over runs with the band of the
    runs' range, transfer against scratch, each run thin. A run ended at its 5th stand-up
    stays at 5."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(curves), figsize=(6 * len(curves), 4), squeeze=False)
    colours = {"transfer": "tab:blue", "scratch": "tab:grey"}
    x = np.arange(1, max_trials + 1)
    for ax, (robot, kinds) in zip(axes[0], curves.items()):
        for kind, runs in kinds.items():
            ys = []
            for _, d in runs:
                rows = rows_of(d)[:max_trials]
                if rows and finished(d) is not None:      # a run still going has no last value
                    c = np.cumsum([r["outcome"] == "stood" for r in rows])
                    ys.append(np.concatenate([c, np.full(max_trials - len(c), c[-1])]))
            if not ys:
                continue
            y = np.array(ys, dtype=float)
            for row in y:
                ax.plot(x, row, color=colours[kind], lw=0.5, alpha=0.35)
            ax.fill_between(x, y.min(0), y.max(0), color=colours[kind], alpha=0.15)
            ax.plot(x, y.mean(0), color=colours[kind], lw=2, label=f"{kind}: mean of {len(ys)} runs, range shaded")
        ax.axhline(5, color="tab:red", lw=0.8, ls="--", label="5th stand-up (Fig. 3.17)")
        ax.axvline(164, color="tab:green", lw=0.8, ls=":", label="thesis: 164 trials on average")
        ax.set_xscale("log")
        ax.set_xlim(1, max_trials)
        ax.set_xlabel(f"trial on {ROBOTS[robot]} (log scale)")
        ax.set_ylabel("stand-ups so far")
        ax.set_title(f"E5 on {ROBOTS[robot]}")
        ax.legend(loc="upper left", fontsize=7)
    fig.suptitle("E5: learning on perturbed robots through the CAN path (sec. 3.4)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main() -> int:
    ap = argparse.ArgumentParser(description="E5: transfer to perturbed robots (sec. 3.4)")
    ap.add_argument("--source", default="tuned", choices=sorted(SOURCES), help="the weights that transfer")
    ap.add_argument("--robots", default=",".join(ROBOTS), help=f"comma-separated, of {', '.join(ROBOTS)}")
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--successes", type=int, default=5)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--scratch-runs", type=int, help="runs from scratch per robot (default: as many as transfer runs)")
    ap.add_argument("--no-references", action="store_true",
                    help="leave out the sources' frozen runs on the nominal robot (ours and MuJoCo's)")
    ap.add_argument("--summary-only", action="store_true")
    a = ap.parse_args()
    robots = [r for r in a.robots.split(",") if r]
    if unknown := set(robots) - set(ROBOTS):
        raise SystemExit(f"--robots: unknown {sorted(unknown)} (known: {', '.join(ROBOTS)})")
    sources = source_weights(a.source)
    if not sources:
        raise SystemExit(f"{a.source}: no weights to transfer from")
    for w in sources.values():
        read_weights(w)                      # a bad file stops here, before any run
    seeds = sorted(sources)
    n_scratch = len(seeds) if a.scratch_runs is None else a.scratch_runs
    base = HERE / "runs" / "E5" / a.source
    # the two-joint sources share one agent, so their from-scratch runs are the same runs
    scratch_base = HERE / "runs" / "E5" / ("scratch" if a.source in ("route", "tuned") else f"{a.source}_scratch")
    scratch = {i: scratch_weights(a.source, i, scratch_base / "weights" / f"seed_{i}.npz") for i in range(n_scratch)}
    runs = {r: {kind: [(s, (scratch_base / r if kind == "scratch" else base / r / kind) / f"seed_{s}")
                       for s in (range(n_scratch) if kind == "scratch" else seeds)]
                for kind in ("transfer", "scratch", "frozen_before", "frozen_after")} for r in robots}
    # the references: each source on the nominal robot, on our physics and on MuJoCo's
    refs = {} if a.no_references else {
        name: [(s, base / name / "frozen_before" / f"seed_{s}") for s in seeds] for name in REFERENCES}

    # each perturbed robot calibrated through the daemon before its first run, and the file
    # kept for the runs that resume (module docstring): {sim config: calibration file}
    cal_dir = HERE / "runs" / "E5" / "calibration"
    cal_files = {ROBOTS[r]: cal_dir / f"{Path(ROBOTS[r]).stem}.json" for r in robots if ROBOTS[r] in CALIBRATED}
    if not a.summary_only:
        cal_files = {sim: calibrate(sim, cal_dir, again=False) for sim in cal_files}

    def transfer_then_judge(robot: str, s: int, d: Path) -> str:
        sim, cal = ROBOTS[robot], cal_files.get(ROBOTS[robot])
        demo = run_one(sources[s], d, a.trials, a.successes, sim, calibration=cal)
        run_one(final_weights(d), base / robot / "frozen_after" / f"seed_{s}", FROZEN_TRIALS, 0, sim, frozen=True,
                calibration=cal)
        return f"{robot} transfer seed {s}: {demo['stand_ups']} stand-ups in {demo['trials']} trials"

    def job(weights: Path, d: Path, trials: int, successes: int, sim: str, frozen: bool) -> str:
        demo = run_one(weights, d, trials, successes, sim, frozen, calibration=cal_files.get(sim))
        return f"{d.relative_to(HERE / 'runs' / 'E5')}: {demo['stand_ups']} stand-ups in {demo['trials']} trials"

    t0 = time.perf_counter()
    if not a.summary_only:
        jobs = []
        # what decides "keeps what it started with" first, robot by robot, the references
        # after the first robot, scratch last
        for i, r in enumerate(robots):
            jobs += [(transfer_then_judge, (r, s, d)) for s, d in runs[r]["transfer"]]
            jobs += [(job, (sources[s], d, FROZEN_TRIALS, 0, ROBOTS[r], True)) for s, d in runs[r]["frozen_before"]]
            if i == 0:
                jobs += [(job, (sources[s], d, FROZEN_TRIALS, 0, REFERENCES[name], True))
                         for name, ref_runs in refs.items() for s, d in ref_runs]
        # scratch seed by seed across the robots, so that a run cut short leaves both robots
        # with as many finished runs, give or take one
        for i in range(n_scratch):
            jobs += [(job, (scratch[i], runs[r]["scratch"][i][1], a.trials, a.successes, ROBOTS[r], False))
                     for r in robots]
        with ThreadPoolExecutor(a.workers) as pool:
            for line in pool.map(lambda j: j[0](*j[1]), jobs):
                print(line, flush=True)
    per_robot = {}
    for r in robots:
        before, after = frozen_counts(runs[r]["frozen_before"]), frozen_counts(runs[r]["frozen_after"])
        paired = [(b["stand_ups"], f["stand_ups"]) for b in before for f in after if b["seed"] == f["seed"]]
        # the calibration the runs loaded, if any did (a run's demo.json says whether it had one)
        cal = cal_files.get(ROBOTS[r])
        used = any(calibrated(json.loads(f.read_text())) for kind in runs[r].values() for _, d in kind
                   if (f := d / "demo.json").exists())
        per_robot[r] = {"config": f"config/{ROBOTS[r]}",
                        "calibration": calibration_of(cal) if used and cal is not None and cal.exists() else None,
                        "ours": {k: summarise(runs[r][k], a.successes, a.trials) for k in ("transfer", "scratch")},
                        "frozen_before": before, "frozen_after": after,
                        "sessions_ending_lower": sum(f < b for b, f in paired), "of_sessions": len(paired)}
    first = per_robot[robots[0]]
    res = {"experiment": "E5", "source": a.source, "source_runs": SOURCE_RUNS[a.source], "source_seeds": seeds,
           "source_weights": {s: str(p.relative_to(HERE.parent)) for s, p in sources.items()},
           "thesis": THESIS, "robot": first["config"], "ours": first["ours"],
           "frozen": {"frozen_real": first["frozen_before"]}
           | {f"frozen_{name}": frozen_counts(r) for name, r in refs.items()},
           "robots": per_robot, "wall_s_this_run": round(time.perf_counter() - t0, 1),
           "date": dt.date.today().isoformat(), "command": ".venv/bin/python bench/e5.py " + " ".join(sys.argv[1:])}
    name = SOURCES[a.source][1]
    png = HERE / "results" / name.replace(".json", "_stand_ups.png")
    curves = {r: {k: runs[r][k] for k in ("transfer", "scratch")} for r in robots}
    res["plot"] = str(plot(curves, png, a.trials).relative_to(HERE.parent))
    write_atomic(HERE / "results" / name, (json.dumps(res, indent=1) + "\n").encode())
    key = f"runs_reaching_{a.successes}_within_{a.trials}"
    for r, pr in per_robot.items():
        for kind, o in pr["ours"].items():
            print(f"{r} {kind}: {o[key]}/{o['of_runs']} runs reach {a.successes} stand-ups within {a.trials} "
                  f"trials (thesis {THESIS['runs_standing_within_200']}/{THESIS['of_runs']}), mean trials to the "
                  f"5th {o['mean_trials_to_5th']} (thesis {THESIS['mean_trials_to_5th_success']})")
        print(f"{r} frozen before {[b['stand_ups'] for b in pr['frozen_before']]}, after "
              f"{[f['stand_ups'] for f in pr['frozen_after']]} of {FROZEN_TRIALS}: "
              f"{pr['sessions_ending_lower']} of {pr['of_sessions']} sessions end lower")
    for name in refs:
        print(f"{name} frozen: {[f['stand_ups'] for f in res['frozen'][f'frozen_{name}']]} of {FROZEN_TRIALS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
