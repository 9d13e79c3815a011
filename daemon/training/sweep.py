"""`standup sweep CONFIG.toml`: a grid or random search over training parameters, several seeds
per point, a results table and a plot of the measure against each parameter.

CONFIG names a training config (`train`, relative to CONFIG) and, under [parameters], dotted
keys of it with their values: a list for the grid (every combination), a list to choose from or
{low, high, log} to draw from for a random search (`samples` points drawn with `draw_seed`). A
key of several comma-separated dotted keys sets them all to one value (sigma1 and sigma2 of the
noise together). config/sweep-route-sigma.toml is an example.

Every (point, seed) is one `standup train` seed (traincmd.run_seed) in OUT/point_<i>/seed_<s>/,
run by daemon.training.pool in local processes or as Ray tasks, so a sweep resumes as training does:
started again with the same OUT, finished seeds are read back and the others resume from their
checkpoints; OUT/sweep.json holds the points, and an OUT of another sweep is refused.

Why not Ray Tune: Tune's unit is a trial that reports metrics as it goes, and its experiment
directory is resumed by Tuner.restore; ours is a seed that already checkpoints itself and whose
records are the result, and the default must run without Ray. Grid and random search need no
more than the few lines here, the same pool runs the points on a cluster, and the measure is
read from the records afterwards, so a new measure needs no new run.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import itertools
import json
import signal
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from standup.config.loader import ConfigError, bounded, choice, from_dict, read_toml
from standup.daemon.training import train as traincmd
from standup.daemon.training.progress import ordinal
from standup.learning.weights import write_atomic

#: Measures of a point, from its seeds' trial records; the sweep's `measure` is plotted and ranks
#: the points. trials_to_target: the trial of the target stand-up, averaged over the seeds, a seed
#: that did not reach it counted at its last trial (so the mean is a lower bound, and the table
#: says how many seeds it holds); stand_up_rate: stand-ups per trial over all trials; late_rate:
#: over the last third of the trials, what the learner has become.
MEASURES = {"trials_to_target": "lower", "stand_up_rate": "higher", "late_rate": "higher"}


@dataclass(frozen=True)
class SweepConfig:
    train: str = "train.toml"            # the training config every point changes, relative to this file
    trials: int = bounded(1, 100_000, default=300)   # per seed, over the training config's
    seeds: int = bounded(1, 1000, default=2)         # per point
    first_seed: int = bounded(0, None, default=0)
    search: str = choice("grid", "random", default="grid")
    samples: int = bounded(1, 10_000, default=8)     # random: points drawn
    draw_seed: int = bounded(0, None, default=0)     # random: the draws' seed
    measure: str = choice(*MEASURES, default="trials_to_target")


def load_sweep(path: Path) -> tuple[SweepConfig, dict[str, Any]]:
    """The sweep's settings and its [parameters] (checked here; their values against the
    training config when the points are built)."""
    data = read_toml(path)
    params = data.pop("parameters", None)
    cfg = from_dict(SweepConfig, data, path)
    if not isinstance(params, dict) or not params:
        raise ConfigError(path, "parameters", "a table of at least one parameter and its values")
    for name, spec in params.items():
        key = f"parameters.{name}"
        if isinstance(spec, list):
            if not spec:
                raise ConfigError(path, key, "no values")
        elif cfg.search == "grid":
            raise ConfigError(path, key, "a grid takes a list of values")
        elif not (isinstance(spec, dict) and {"low", "high"} <= set(spec) <= {"low", "high", "log"}
                  and all(isinstance(spec[k], (int, float)) for k in ("low", "high")) and spec["low"] < spec["high"]):
            raise ConfigError(path, key, "a list of values, or {low, high, log} with low < high")
    return cfg, params


def points(cfg: SweepConfig, params: dict[str, Any]) -> list[dict[str, Any]]:
    """The search's points, {parameter: value}, in a fixed order (the same every time)."""
    names = list(params)
    if cfg.search == "grid":
        return [dict(zip(names, combo)) for combo in itertools.product(*(params[n] for n in names))]
    rng = np.random.default_rng(cfg.draw_seed)
    drawn = []
    for _ in range(cfg.samples):
        point = {}
        for n in names:
            spec = params[n]
            if isinstance(spec, list):
                point[n] = spec[int(rng.integers(len(spec)))]
            elif spec.get("log"):
                point[n] = float(np.exp(rng.uniform(np.log(spec["low"]), np.log(spec["high"]))))
            elif isinstance(spec["low"], int) and isinstance(spec["high"], int):
                point[n] = int(rng.integers(spec["low"], spec["high"] + 1))
            else:
                point[n] = float(rng.uniform(spec["low"], spec["high"]))
        drawn.append(point)
    return drawn


def point_config(sweep_path: Path, cfg: SweepConfig, point: dict[str, Any]) -> tuple[traincmd.TrainConfig, Path]:
    """The training config of one point: the sweep's training file with the point's values."""
    overrides: dict[str, Any] = {"trials": cfg.trials}
    for name, value in point.items():
        overrides |= {k.strip(): value for k in name.split(",")}
    try:
        return traincmd.load_train_config(sweep_path.parent / cfg.train, overrides)
    except ConfigError as e:
        if e.not_found:
            raise ConfigError(sweep_path, "train", f"{e.file}: no such file") from None
        raise ConfigError(sweep_path, "parameters", f"{e}") from None


def measures(rows: list[dict[str, Any]], target: int) -> dict[str, Any]:
    """One seed's measures (MEASURES) from its trial records."""
    hit = next((r["trial"] for r in rows if r.get("successes") == target), None)
    stood = [r["outcome"] == "stood" for r in rows]
    late = stood[len(stood) - max(1, len(stood) // 3):] if stood else []
    return {"trials": len(rows), "stand_ups": int(sum(stood)), "trial_of_target": hit,
            "trials_to_target": hit if hit is not None else len(rows),
            "stand_up_rate": float(np.mean(stood)) if stood else 0.0,
            "late_rate": float(np.mean(late)) if late else 0.0}


def summarise(pts: list[dict[str, Any]], records: list[dict[int, list[dict[str, Any]]]], target: int) -> list[dict[str, Any]]:
    """A row per point: its values, its seeds' measures, their means."""
    table = []
    for i, (point, runs) in enumerate(zip(pts, records)):
        seeds = {s: measures(rows, target) for s, rows in sorted(runs.items())}
        row: dict[str, Any] = {"point": i, **point, "seeds": len(seeds),
                               "runs_reaching_target": sum(m["trial_of_target"] is not None for m in seeds.values())}
        for m in MEASURES:
            row[m] = float(np.mean([x[m] for x in seeds.values()])) if seeds else None
        row["per_seed"] = seeds
        table.append(row)
    return table


def write_table(out: Path, table: list[dict[str, Any]], names: list[str]) -> tuple[Path, Path]:
    """results.csv (one row per point, no per-seed detail) and results.json (all of it)."""
    buf = io.StringIO()
    cols = ["point", *names, "seeds", "runs_reaching_target", *MEASURES]
    w = csv.DictWriter(buf, cols, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    w.writerows(table)
    write_atomic(out / "results.csv", buf.getvalue().encode())
    write_atomic(out / "results.json", (json.dumps(table, indent=1) + "\n").encode())
    return out / "results.csv", out / "results.json"


def plot(out: Path, table: list[dict[str, Any]], names: list[str], measure: str, target: int) -> Path:
    """The measure against each parameter: each seed a small dot, each point's mean a large one
    (joined along the parameter when it is the only one); open circles: seeds that did not reach
    the target stand-up (their trials_to_target is their last trial)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(names), figsize=(max(6.0, 4.2 * len(names)), 4.2), squeeze=False)
    for ax, name in zip(axes[0], names):
        values = [row[name] for row in table]
        numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
        cats = sorted({str(v) for v in values})
        xs = [float(v) if numeric else cats.index(str(v)) for v in values]
        for x, row in zip(xs, table):
            for m in row["per_seed"].values():
                missed = measure == "trials_to_target" and m["trial_of_target"] is None
                ax.plot(x, m[measure], "o", ms=4, mfc="none" if missed else "0.5", mec="0.3", alpha=0.9,
                        zorder=3)      # over the means: a mean can sit on its seeds
        means = sorted(zip(xs, (row[measure] for row in table)))
        ax.plot([x for x, _ in means], [y for _, y in means], "D" + ("-" if len(names) == 1 else ""),
                color="tab:blue", ms=7, label="mean over seeds")
        if not numeric:
            ax.set_xticks(range(len(cats)), cats)
        ax.set_xlabel(name.replace(",", ",\n"), fontsize=9)
        ax.set_ylabel((f"trials to the {ordinal(target)} stand-up" if measure == "trials_to_target"
                       else measure.replace("_", " ")), fontsize=9)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8, loc="best")
    fig.suptitle(f"{len(table)} points x {table[0]['seeds'] if table else 0} seeds; small dots: seeds"
                 + ("\nopen: the target not reached, counted at its last trial" if measure == "trials_to_target" else ""),
                 fontsize=9)
    fig.tight_layout()
    path = out / "sweep.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def describe(table: list[dict[str, Any]], names: list[str], measure: str, target: int) -> list[str]:
    """The table as text, best point first; figures in words where there are none."""
    better_low = MEASURES[measure] == "lower"
    ranked = sorted(table, key=lambda r: (r[measure] if better_low else -r[measure]))
    lines = []
    for row in ranked:
        values = ", ".join(f"{n} = {row[n]:g}" if isinstance(row[n], float) else f"{n} = {row[n]}" for n in names)
        k, n = row["runs_reaching_target"], row["seeds"]
        reach = (f"the {ordinal(target)} stand-up in {row['trials_to_target']:.0f} trials on average" if k == n else
                 f"{k}/{n} seeds reached the {ordinal(target)} stand-up"
                 + (f" (mean, the others counted at their last trial: {row['trials_to_target']:.0f})" if k else ""))
        lines.append(f"point {row['point']}: {values}: {reach}; stand-ups {row['stand_up_rate']:.0%} of trials, "
                     f"{row['late_rate']:.0%} in the last third")
    return lines


def main(args) -> int:
    signal.signal(signal.SIGTERM, traincmd._interrupt)   # stops the sweep as Ctrl-C does
    path = Path(args.config)
    cfg, params = load_sweep(path)
    if args.trials:
        cfg = dataclasses.replace(cfg, trials=args.trials)
    if args.seeds:
        cfg = dataclasses.replace(cfg, seeds=args.seeds)
    out = Path(args.out) if args.out else Path("runs") / f"sweep-{path.stem}"
    pts = points(cfg, params)
    configs = [point_config(path, cfg, p) for p in pts]
    names = list(params)
    seeds = list(range(cfg.first_seed, cfg.first_seed + cfg.seeds))
    plan = json.loads(json.dumps({"sweep": str(path), "config": dataclasses.asdict(cfg), "points": pts}))
    out.mkdir(parents=True, exist_ok=True)
    try:
        old = json.loads((out / "sweep.json").read_text())
    except FileNotFoundError:
        old = None
    if old is not None and (old["points"], old["config"]) != (plan["points"], plan["config"]):
        raise ValueError(f"{out} holds another sweep ({old['sweep']}, {len(old['points'])} points): "
                         f"give another --out")
    write_atomic(out / "sweep.json", (json.dumps(plan, indent=1) + "\n").encode())
    jobs, labels = {}, {}
    for i, (tcfg, tpath) in enumerate(configs):
        pdir = out / f"point_{i}"
        pdir.mkdir(exist_ok=True)
        (pdir / traincmd.RUN_FILE).write_text(json.dumps({"config_file": str(tpath), "point": pts[i], "seeds": seeds,
                                                          "config": dataclasses.asdict(tcfg)}, indent=1, default=str))
        for s in seeds:
            jobs[(i, s)] = traincmd.SeedJob(s, pdir.resolve(), tcfg, tpath.resolve())
            labels[(i, s)] = f"p{i} seed {s}"
    print(f"sweep: {len(pts)} points x {len(seeds)} seeds x {cfg.trials} trials into {out}", flush=True)
    try:
        traincmd.train_jobs(jobs, labels, args.workers, args.ray)
    except KeyboardInterrupt:
        print(f"stopped: every seed stopped; started again with --out {out}, each resumes from its last "
              f"checkpoint", file=sys.stderr)
        return 130
    target = configs[0][0].target
    records = [traincmd.read_records(out / f"point_{i}", seeds) for i in range(len(pts))]
    for i, runs in enumerate(records):
        traincmd.plot_learning_curves(out / f"point_{i}", runs, target)
    table = summarise(pts, records, target)
    csv_path, json_path = write_table(out, table, names)
    png = plot(out, table, names, cfg.measure, target)
    if args.json:
        print(json.dumps(table))
    else:
        print("\n".join(describe(table, names, cfg.measure, target)))
        print(f"table {csv_path}, {json_path}; plot {png}")
    return 0
