"""E10 (sec. 5.5): robust RL in the hierarchy's lower level. The three-link robot's stand-up
learned with plain actor-critic modules and with actor-disturber-critic modules
(learning/robust_lower.py: u_max = 24 N m, w_max = 10 N m), the upper level's sub-goals the
fixed route of the learned E7r run (the teacher's fold, then upright); both trained on the
nominal robot of sec. 5.5 (hip Coulomb friction 0.5 N m), then judged frozen, 100 trials each,
on that robot and on the new one (hip Coulomb friction 3.0 N m), through the daemon and the
CAN path.

    .venv/bin/python bench/e10.py [--trials 100] [--workers 2] [--seed 0] [--variants plain robust]

1. Training, offline (`standup train --config config/train-e10-<variant>.toml --seeds 1
   --first-seed SEED`, bench/runs/E10/<variant>/, resumed from its checkpoints if cut).
2. The weights judged, by a rule fixed before any was judged: the final weights of the seed
   (final.npz, seed 0 by default) of each variant's run. Nothing is chosen on the new robot.
3. Frozen trials: `standup demo --frozen --schedule none --trials N --successes 0 --timing
   lockstep` on config/sim-e10.toml (the learned robot) and config/sim-e10-new.toml (the new
   one): the simulated robot on a private bus, the daemon driving it with the learner frozen,
   no exploration and no disturber (w = 0), every trial from the daemon's own reset (bench/e5.py's
   `run_one`: a finished run is kept, a cut one resumes). Runs in bench/runs/E10/frozen/.

4. The same frozen controllers offline too, N trials each (bench/demo_weights.py's
   `evaluate`: the offline environment and the same trial stepper, starts like the daemon's
   reset, no noise, robot.toml with the hip's Coulomb friction at 0.5 or 3.0 N m): a second
   count, beside the daemon's.

`--friction-scan` adds the frozen controllers' offline counts on robots between the two (hip
Coulomb friction 0.5 to 3.0 N m, `--scan-trials` each, cached like the offline counts):
where each controller stops standing up, not only whether it does at 3.0 N m.

`--collect` runs nothing and counts what the daemon's runs did so far (a run cut by a deadline
counts its finished trials; "trials_done" then says how many each did) and the offline counts
kept; `--offline-only` runs the offline counts alone. Summary
bench/results/E10.json:

    {"thesis": {"plain": {"learned_env": 27, "new_env": 11}, "robust": {...}, "trials": 100},
     "ours": {"plain": {"learned_env": n, "new_env": n}, "robust": {...}, "trials": N},
     "ours_offline": {the same, offline},
     "weights": {variant: {"path", "sha256", "training": {...}}}, "date", "command"}

and the bar plot bench/results/E10.png.
"""

from __future__ import annotations

import argparse
import datetime as dt
import hashlib
import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))

from demo_weights import evaluate  # noqa: E402
from e5 import rows_of, run_one  # noqa: E402

from standup.config import default_path  # noqa: E402
from standup.sim_bus.learning_env import Randomization  # noqa: E402

#: Sec. 5.5's results: stand-ups in 100 trials.
THESIS = {"plain": {"learned_env": 27, "new_env": 11}, "robust": {"learned_env": 17, "new_env": 17}, "trials": 100}
VARIANTS = ("plain", "robust")
#: the robot of each column: the learned one (hip Coulomb 0.5 N m) and the new one (3.0 N m)
ROBOTS = {"learned_env": "sim-e10.toml", "new_env": "sim-e10-new.toml"}
#: the same robots offline: robot.toml with the hip's Coulomb friction (N m) drawn at this value
HIP_COULOMB = {"learned_env": 0.5, "new_env": 3.0}
RUNS = HERE / "runs" / "E10"
#: N m: the hip Coulomb frictions of --friction-scan, from the learned robot's to the new one's
SCAN_COULOMB = (0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0, 2.5, 3.0)


def train(variant: str, seed: int) -> Path:
    """Train (or resume) the variant's seed; its final weights."""
    out = RUNS / variant
    final = out / f"seed_{seed}" / "final.npz"
    if not final.exists():
        cmd = [sys.executable, "-m", "standup.daemon.cli", "train", "--config",
               str(default_path(f"train-e10-{variant}.toml")), "--out", str(out), "--seeds", "1",
               "--first-seed", str(seed)]
        out.mkdir(parents=True, exist_ok=True)
        with (RUNS / f"{variant}.log").open("a") as log:
            subprocess.run(cmd, check=True, stdout=log, stderr=subprocess.STDOUT)
    return final


def training_summary(weights: Path) -> dict:
    """Stand-ups while learning (exploring, and the robust runs disturbed every other trial)."""
    rows = [json.loads(line) for line in (weights.parent / "trials.jsonl").read_text().splitlines()]
    last = rows[-100:]
    return {"trials": len(rows), "stand_ups": sum(r["outcome"] == "stood" for r in rows),
            "stand_ups_last_100": sum(r["outcome"] == "stood" for r in last)}


def offline_count(weights: Path, env: str, trials: int, compute: bool) -> tuple[int, int]:
    """(stand-ups, trials) of the frozen controller offline (sim_bus.learning_env, the same
    trial stepper, starts like the daemon's reset, no noise) on the robot `env`: beside the
    daemon's count, not instead of it. Kept in bench/runs/E10/offline/ per weights file, robot
    and number of trials; not `compute`: the largest count kept, (0, 0) if none."""
    sha = hashlib.sha256(weights.read_bytes()).hexdigest()[:16]
    cache = RUNS / "offline" / f"{sha}-{env}-{trials}.json"
    if not cache.exists() and compute:
        res = evaluate(weights, trials, 0.0, randomization=Randomization(
            hip_coulomb=(HIP_COULOMB[env],) * 2, start_jitter_deg=3.0))
        cache.parent.mkdir(parents=True, exist_ok=True)
        cache.write_text(json.dumps(res | {"weights": str(weights)}) + "\n")
    kept = [json.loads(f.read_text()) for f in (RUNS / "offline").glob(f"{sha}-{env}-*.json")]
    best = max(kept, key=lambda r: r["trials"], default={"stood": 0, "trials": 0})
    return int(best["stood"]), int(best["trials"])


def scan_count(weights: Path, hip_coulomb: float, trials: int) -> int:
    """Stand-ups of the frozen controller offline (as `offline_count`) with the hip's Coulomb
    friction at `hip_coulomb` N m; cached in bench/runs/E10/offline/."""
    sha = hashlib.sha256(weights.read_bytes()).hexdigest()[:16]
    cache = RUNS / "offline" / f"{sha}-hip{hip_coulomb:g}-{trials}.json"
    if not cache.exists():
        res = evaluate(weights, trials, 0.0, randomization=Randomization(
            hip_coulomb=(hip_coulomb,) * 2, start_jitter_deg=3.0))
        cache.parent.mkdir(parents=True, exist_ok=True)
        cache.write_text(json.dumps(res | {"weights": str(weights)}) + "\n")
    return int(json.loads(cache.read_text())["stood"])


def plot(ours: dict, offline: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = (("thesis (sec. 5.5)", THESIS), ("ours, through the daemon", ours), ("ours, offline", offline))
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.2), sharey=True)
    for ax, (who, res) in zip(axes, panels):
        done = res.get("trials_done") or {v: dict.fromkeys(ROBOTS, res["trials"]) for v in VARIANTS}
        for i, variant in enumerate(VARIANTS):
            vals = [100.0 * res[variant][env] / max(done[variant][env], 1) for env in ROBOTS]
            ax.bar([i - 0.18, i + 0.18], vals, width=0.34, color=["tab:blue", "tab:orange"])
            for x, v, env in zip((i - 0.18, i + 0.18), vals, ROBOTS):
                ax.text(x, v + 1, f"{res[variant][env]}/{done[variant][env]}", ha="center", fontsize=8)
        ax.set_xticks(range(len(VARIANTS)), VARIANTS)
        ax.set_title(who)
        ax.set_ylim(0, 110)
    axes[0].set_ylabel("stand-ups, % of frozen trials")
    axes[2].legend(handles=[plt.Rectangle((0, 0), 1, 1, color=c) for c in ("tab:blue", "tab:orange")],
                   labels=["learned robot (hip Coulomb 0.5 N m)", "new robot (3.0 N m)"], fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=100, help="frozen trials per controller and robot")
    ap.add_argument("--workers", type=int, default=2, help="lockstep runs at a time")
    ap.add_argument("--seed", type=int, default=0, help="the training seed whose final weights are judged")
    ap.add_argument("--variants", nargs="+", choices=VARIANTS, default=list(VARIANTS),
                    help="train and judge these only (the summary needs both: runs are kept for the next call)")
    ap.add_argument("--collect", action="store_true",
                    help="run nothing: count the trials the daemon's runs have done so far and the offline counts kept")
    ap.add_argument("--offline-only", action="store_true",
                    help="run nothing through the daemon (count its runs so far); the offline counts as usual")
    ap.add_argument("--offline-trials", type=int, help="offline trials per controller and robot (default: --trials)")
    ap.add_argument("--friction-scan", action="store_true",
                    help="also count offline on hip Coulomb friction 0.5 to 3.0 N m (friction_scan_offline)")
    ap.add_argument("--scan-trials", type=int, default=20, help="offline trials per friction of --friction-scan")
    a = ap.parse_args()
    weights = {v: train(v, a.seed) for v in a.variants}
    jobs = [(v, env) for v in a.variants for env in ROBOTS]

    def judge(job: tuple[str, str]) -> tuple[int, int]:
        v, env = job
        out = RUNS / "frozen" / f"seed_{a.seed}" / f"{v}-{env}"
        if not (a.collect or a.offline_only):
            run_one(weights[v], out, a.trials, 0, ROBOTS[env], frozen=True)
        rows = rows_of(out)
        stood = sum(r["outcome"] == "stood" for r in rows)
        print(f"{v} on {env}: {stood} of {len(rows)} stood", flush=True)
        return stood, len(rows)

    with ThreadPoolExecutor(a.workers) as pool:          # lockstep runs wait for nothing but the CPU
        counts = dict(zip(jobs, pool.map(judge, jobs)))
    n_off = a.offline_trials or a.trials
    off = {(v, env): offline_count(w, env, n_off, not a.collect) for v, w in weights.items() for env in ROBOTS}
    if set(a.variants) != set(VARIANTS):
        return 0
    ours: dict = {v: {env: counts[(v, env)][0] for env in ROBOTS} for v in VARIANTS} | {"trials": a.trials}
    if any(counts[j][1] != a.trials for j in jobs):      # runs cut short (--collect): what each did
        ours["trials_done"] = {v: {env: counts[(v, env)][1] for env in ROBOTS} for v in VARIANTS}
    offline: dict = {v: {env: off[(v, env)][0] for env in ROBOTS} for v in VARIANTS} | {"trials": n_off}
    if any(off[j][1] != n_off for j in jobs):
        offline["trials_done"] = {v: {env: off[(v, env)][1] for env in ROBOTS} for v in VARIANTS}
    res = {"thesis": THESIS, "ours": ours, "ours_offline": offline,
           "weights": {v: {"path": str(w.relative_to(HERE.parent)), "sha256": hashlib.sha256(w.read_bytes()).hexdigest(),
                           "training": training_summary(w)} for v, w in weights.items()},
           "rule": f"the final weights of seed {a.seed} of each variant's training run, fixed before judging",
           "robots": {env: f"config/{sim}" for env, sim in ROBOTS.items()},
           "date": dt.date.today().isoformat(),
           "command": ".venv/bin/python bench/e10.py " + " ".join(sys.argv[1:])}
    if a.friction_scan:
        res["friction_scan_offline"] = {"hip_coulomb_n_m": list(SCAN_COULOMB), "trials": a.scan_trials} | {
            v: [scan_count(w, c, a.scan_trials) for c in SCAN_COULOMB] for v, w in weights.items()}
    name = "E10" if a.seed == 0 else f"E10_seed{a.seed}"
    (HERE / "results" / f"{name}.json").write_text(json.dumps(res, indent=1) + "\n")
    plot(ours, offline, HERE / "results" / f"{name}.png")
    for v in VARIANTS:
        lost = ours[v]["learned_env"] - ours[v]["new_env"]
        print(f"{v}: {ours[v]['learned_env']} then {ours[v]['new_env']} of {a.trials} "
              f"(thesis {THESIS[v]['learned_env']} then {THESIS[v]['new_env']}); lost {lost}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
