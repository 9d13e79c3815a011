"""`standup train`: independent seeds of a learner in parallel: the hierarchical
agent (sec. 3.2, `agent_kind = "hierarchical"`, parameters in [agent]) or the plain actor-critic
of sec. 3.3.3 on the one-joint robot (`agent_kind = "plain"`, parameters in [plain]).

Each seed writes to OUT/seed_<n>/: trials.jsonl (one record per trial: outcome, sub-goals,
the head-height index of Fig. 3.5, duration), checkpoint.npz every `checkpoint_every` trials,
final.npz at the end, best.npz (the agent after its best stand-up). The plain agent's files
have their own format name (PLAIN_FORMAT), so a hierarchical loader (the daemon's cmd/load)
refuses them as "not a weights file" instead of misreading them. A killed run started again
with the same OUT resumes each seed from its checkpoint, losing only the trials after it.
OUT/summary.json and OUT/learning_curve.png (Fig. 3.5: head-height index per trial, sub-goals
per 50 trials, a circle at each run's 10th stand-up) are written at the end.

Seeds run in local processes, or as Ray tasks (`--ray`, daemon.training.pool). On Ray every seed writes
its files itself, under OUT as the driver names it: OUT must be a path every node of the cluster
sees the same (a shared file system; on one machine it is). Nothing is pulled back, so a seed
whose worker or node dies resumes from the checkpoint it last wrote there, wherever Ray runs it
again; a worker that does not see OUT refuses to start instead of writing elsewhere.
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import signal
import socket
import sys
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Hashable, TextIO

import numpy as np

from standup.config import default_path
from standup.config.loader import ConfigError, bounded, choice, from_dict, read_toml
from standup.daemon.training import pool
from standup.daemon.training.progress import Progress, standups
from standup.learning import weights
from standup.learning.hierarchy import HierarchicalAgent, HRLParams, TrialRecord, for_robot, with_learning_params
from standup.learning.plain import PlainAgent, PlainParams, plain_state, restore_plain
from standup.learning.trainer import run_trial
from standup.learning.weights import WeightsError, load_weights, robot_fingerprint, save_weights, write_atomic
from standup.model.robot import load_robot_model
from standup.sim_bus.learning_env import Randomization

PLAIN_FORMAT = "standup-plain-weights"


@dataclass(frozen=True)
class ImitationConfig:
    """Imitation from via-points (sec. 4.9, learning.imitation): a teacher's stand-up whose
    via-points give the upper level its initial action values. No teacher: no imitation."""

    teacher: str = ""                     # a teacher file (learning.imitation), relative to train.toml
    tolerance_deg: float = bounded(0.1, 90.0, default=10.0)   # the via-point fit's tolerance
    subgoals: str = choice("q", "route", default="q")   # "q": initial Q near the via-points (sec. 4.9);
    # "route": the first route_points via-points extracted are the sub-goals (HRLParams.route_deg)
    route_points: int = bounded(1, 18, default=1)


@dataclass(frozen=True)
class TrainConfig:
    robot: str = "robot.toml"
    trials: int = bounded(1, 100_000, default=1000)
    stop_after_successes: int = bounded(0, 100_000, default=10)

    @property
    def target(self) -> int:
        """The stand-up a run is measured to (Fig. 3.5: the 10th when the run does not stop)."""
        return self.stop_after_successes or 10
    checkpoint_every: int = bounded(1, 100_000, default=25)
    velocity_cutoff_hz: float = bounded(1.0, 500.0, default=80.0)
    agent_kind: str = choice("hierarchical", "plain", default="hierarchical")
    agent: HRLParams = field(default_factory=HRLParams)
    plain: PlainParams = field(default_factory=PlainParams)
    imitation: ImitationConfig = field(default_factory=ImitationConfig)
    randomize: Randomization = field(default_factory=Randomization)   # each trial's robot

    @property
    def one_joint(self) -> bool:
        """The plain agent runs on the one-joint robot only (sec. 3.3.3)."""
        return self.agent_kind == "plain" or self.agent.one_joint

    @property
    def learning_dt(self) -> float:
        ac = self.plain.actor_critic if self.agent_kind == "plain" else self.agent.actor_critic
        return ac.dt


def load_train_config(path: str | Path | None, overrides: dict[str, Any] | None = None) -> tuple[TrainConfig, Path]:
    """The config in `path` (train.toml by default), with `overrides` ({"agent.noise.sigma1":
    0.2, ...}: dotted keys, checked as the file's own) laid over it; with `[imitation] subgoals =
    "route"` its agent's route taken from the teacher's via-points here, once; its learners given
    the robot's L and u_max (`with_robot`)."""
    path = Path(path) if path else default_path("train.toml")
    data = read_toml(path)
    for key, value in (overrides or {}).items():
        *tables, name = key.split(".")
        table = data
        for t in tables:
            table = table.setdefault(t, {})
            if not isinstance(table, dict):
                raise ConfigError(path, key, f"{t} is not a table")
        table[name] = value
    cfg = from_dict(TrainConfig, data, path)
    im = cfg.imitation
    if im.teacher and im.subgoals == "route":
        from standup.learning import imitation

        try:
            teacher = imitation.load_teacher(path.parent / im.teacher)
        except imitation.TeacherError as e:
            raise ConfigError(path, "imitation.teacher", str(e)) from None
        cfg = dataclasses.replace(cfg, agent=dataclasses.replace(
            cfg.agent, route_deg=imitation.route(teacher, im.route_points)))
    return with_robot(cfg, path), path


def with_robot(cfg: TrainConfig, path: Path) -> TrainConfig:
    """`cfg` with its learners given the robot's constants, L and u_max, from the robot model of
    `cfg.robot` (relative to the config `path`): the learners take them from here, not from the
    file. A config that states one ([agent] total_length, [agent.actor_critic] u_max, the same in
    [plain]) must state the robot's (ConfigError naming the key otherwise)."""
    robot = load_robot_model(path.parent / cfg.robot)
    changes = {}
    for table in ("agent", "plain"):
        try:
            changes[table] = for_robot(getattr(cfg, table), robot.total_length, robot.torque_limit)
        except ValueError as e:
            key, _, why = str(e).partition(": ")
            raise ConfigError(path, f"{table}.{key}", f"{why}: the robot model ({cfg.robot}) gives it, "
                              "leave it out") from None
    return dataclasses.replace(cfg, **changes)


@dataclass(frozen=True)
class SeedJob:
    seed: int
    out: Path
    config: TrainConfig
    config_path: Path
    init_weights: Path | None = None


Agent = HierarchicalAgent | PlainAgent


def save_agent(path: Path, agent: Agent, robot_fp: str, extra: dict[str, Any] | None = None) -> None:
    """Write either kind of agent atomically; the hierarchical one through learning.weights."""
    if isinstance(agent, HierarchicalAgent):
        save_weights(path, agent, robot_fp, extra)
        return
    meta_agent, arrays = plain_state(agent)
    params = json.loads(json.dumps(dataclasses.asdict(agent.params)))
    meta = {"format": PLAIN_FORMAT, "version": weights.FORMAT_VERSION, "robot_fingerprint": robot_fp,
            "params": params, "checksum": weights.state_checksum(arrays), "agent": meta_agent,
            "extra": extra or {}}
    buf = io.BytesIO()
    np.savez(buf, __meta__=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays)
    write_atomic(Path(path), buf.getvalue())


def read_plain(path: Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """(header, arrays) of a plain agent's weights file, checked for format, version, checksum."""
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(arrays.pop("__meta__").tobytes().decode())
    except FileNotFoundError:
        raise WeightsError(f"{path}: no such file") from None
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError, UnicodeDecodeError) as e:
        raise WeightsError(f"{path}: not a readable weights file (truncated or corrupt: {e})") from None
    if meta.get("format") != PLAIN_FORMAT:
        raise WeightsError(f"{path}: not a plain actor-critic weights file (format {meta.get('format')!r})")
    if meta.get("version") != weights.FORMAT_VERSION:
        raise WeightsError(f"{path}: format version {meta.get('version')} is not supported")
    if weights.state_checksum(arrays) != meta.get("checksum"):
        raise WeightsError(f"{path}: bad checksum: the arrays do not match the header (corrupt file)")
    return meta, arrays


def load_agent(path: Path, robot_fp: str, cfg: TrainConfig, check_params: bool) -> Agent:
    """The agent of `cfg.agent_kind` stored in `path`, refused (WeightsError, saying why) when
    it is corrupt, of the other kind, of another robot, or (`check_params`) of other parameters."""
    if cfg.agent_kind == "hierarchical":
        return load_weights(path, robot_fp, cfg.agent if check_params else None)[0]
    meta, arrays = read_plain(path)
    if meta.get("robot_fingerprint") != robot_fp:
        raise WeightsError(f"{path}: learned on another robot model")
    if check_params and json.loads(json.dumps(dataclasses.asdict(cfg.plain))) != meta["params"]:
        raise WeightsError(f"{path}: made with other agent parameters")
    try:
        return restore_plain(cfg.plain, meta["agent"], arrays)
    except (KeyError, ValueError) as e:
        raise WeightsError(f"{path}: inconsistent contents ({e})") from None


def new_agent(cfg: TrainConfig, seed: int, config_dir: Path | None = None) -> Agent:
    """A fresh agent; with a teacher (`[imitation]`), its upper level's initial action values
    from the teacher's via-points (sec. 4.9)."""
    rng = np.random.default_rng(seed)
    if cfg.agent_kind == "plain":
        return PlainAgent(cfg.plain, rng)
    agent = HierarchicalAgent(cfg.agent, rng)
    if cfg.imitation.teacher and cfg.imitation.subgoals == "q":
        from standup.learning import imitation

        teacher = imitation.load_teacher((config_dir or Path.cwd()) / cfg.imitation.teacher)
        points = imitation.via_points(teacher, cfg.imitation.tolerance_deg)
        p = cfg.agent
        values = imitation.via_point_values(teacher, points, p.upper_tau, p.height_reward,
                                           total_length=p.total_length)
        imitation.seed_q(agent.q.q, agent.grid, teacher, points, values)
    return agent


def _robot_files(job: SeedJob) -> tuple[Path, Path]:
    from standup.sim_bus.config import load_robot_config

    toml = job.config_path.parent / job.config.robot
    cfg = load_robot_config(toml)
    return toml, cfg.model.path  # type: ignore[union-attr]


def run_seed(job: SeedJob, report: pool.Report | None = None) -> dict[str, Any]:
    """Train one seed (resuming from its checkpoint if there is one); returns its summary.
    `report` gets {"event": "start", ...} (where it starts from), {"event": "trial", ...} after
    every trial and {"event": "end", ...} (daemon.training.progress reads them)."""
    from standup.sim_bus.config import load_robot_config
    from standup.sim_bus.learning_env import SimLearningEnv

    report = report or (lambda msg: None)
    cfg = job.config
    toml, urdf = _robot_files(job)
    fp = robot_fingerprint(urdf, toml)
    out = job.out / f"seed_{job.seed}"
    out.mkdir(parents=True, exist_ok=True)
    ckpt, trials_file = out / "checkpoint.npz", out / "trials.jsonl"
    records: list[dict[str, Any]] = []
    agent: Agent
    start: dict[str, Any] = {"event": "start", "host": socket.gethostname(), "pid": os.getpid()}
    if ckpt.exists():
        agent = load_agent(ckpt, fp, cfg, check_params=True)
        if trials_file.exists():
            lines = trials_file.read_text().splitlines()
            records = [json.loads(l) for l in lines[:agent.trials]]
        start.update({"from": "checkpoint", "checkpoint": str(ckpt)})
    elif job.init_weights is not None:
        # Transfer (sec. 3.4): what the weights learned, with this config's learning rates and
        # noise schedule, counting trials from 0.
        agent = load_agent(job.init_weights, fp, cfg, check_params=False)
        agent.trials = agent.successes = 0
        if isinstance(agent, HierarchicalAgent):
            with_learning_params(agent, cfg.agent.actor_critic, cfg.agent.noise)
        start.update({"from": "weights", "weights": str(job.init_weights)})
    else:
        agent = new_agent(cfg, job.seed, job.config_path.parent)
        start["from"] = "new"
    with trials_file.open("w") as f:
        for r in records:
            f.write(json.dumps(r) + "\n")
    env = SimLearningEnv(load_robot_config(toml), seed=job.seed, one_joint=cfg.one_joint,
                         learning_dt=cfg.learning_dt, velocity_cutoff_hz=cfg.velocity_cutoff_hz,
                         randomization=cfg.randomize if cfg.randomize != Randomization() else None)
    if isinstance(agent, HierarchicalAgent):
        agent.disturb = True         # this robot takes a robust lower level's disturbance (sec. 5.5)
    best = max((r["performance"] for r in records if r["outcome"] == "stood"), default=None)
    t0 = time.perf_counter()
    sim_time = 0.0
    tenth = next((r["trial"] for r in records if r.get("successes") == cfg.target), None)
    report(start | {"trials": agent.trials, "successes": agent.successes, "hit": tenth})
    with trials_file.open("a") as f:
        while agent.trials < cfg.trials and not (cfg.stop_after_successes and agent.successes >= cfg.stop_after_successes):
            rec: TrialRecord = run_trial(agent, env)
            sim_time += rec.duration
            row = dataclasses.asdict(rec) | {"successes": agent.successes}
            records.append(row)
            f.write(json.dumps(row) + "\n")
            f.flush()
            if rec.outcome == "stood":
                if best is None or rec.performance > best:
                    best = rec.performance
                    save_agent(out / "best.npz", agent, fp, {"seed": job.seed, "trial": rec.trial})
                if agent.successes == cfg.target:
                    tenth = rec.trial
            if agent.trials % cfg.checkpoint_every == 0:
                save_agent(ckpt, agent, fp, {"seed": job.seed})
            report({"event": "trial", "trials": agent.trials, "successes": agent.successes, "hit": tenth})
    save_agent(out / "final.npz", agent, fp, {"seed": job.seed})
    save_agent(ckpt, agent, fp, {"seed": job.seed})
    wall = time.perf_counter() - t0
    stood = [r for r in records if r["outcome"] == "stood"]
    report({"event": "end", "trials": agent.trials, "successes": agent.successes, "hit": tenth})
    return {"seed": job.seed, "trials": agent.trials, "successes": agent.successes,
            "trial_of_last_needed_success": tenth,
            "subgoals_in_successes": float(np.mean([r["subgoals"] for r in stood])) if stood else None,
            "simulated_s": round(sum(r["duration"] for r in records), 1),
            "wall_s_this_run": round(wall, 1), "sim_over_wall_this_run": round(sim_time / wall, 1) if wall > 0 else None}


#: The file the parent writes in OUT before any seed starts; a worker that does not see it is
#: not on OUT's file system.
RUN_FILE = "config.json"


def seed_task(job: SeedJob, report: pool.Report) -> dict[str, Any]:
    """One seed as a pool job: refused on a worker that does not see OUT (on a cluster, OUT must
    be shared), else run_seed."""
    if not (job.out / RUN_FILE).exists():
        # a ValueError: standup's command line says it as a bad --out, without a traceback
        raise ValueError(f"{job.out} is not visible on {socket.gethostname()}: with --ray ADDRESS, "
                         f"--out must be a path every node of the cluster shares")
    return run_seed(job, report)


def _binned(rows: list[dict[str, Any]], key: Any, width: int) -> list[float]:
    """Mean of key(row) over each `width` trials of one run."""
    return [float(np.mean([key(r) for r in rows[i:i + width]])) for i in range(0, len(rows), width)]


def plot_learning_curves(out: Path, records: dict[int, list[dict[str, Any]]], needed: int,
                         name: str = "learning_curve.png", width: int = 50) -> Path:
    """Fig. 3.5 for several seeds, readable: per `width` trials, the mean over the runs still
    going (line) with the band between their quartiles, each run thin; stand-up rate,
    head-height index, sub-goals per trial. A circle marks a run's `needed`th stand-up."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = (("stand-ups per trial", lambda r: r["outcome"] == "stood"),
              ("performance: integral of head height (m s)", lambda r: r["performance"]),
              ("sub-goals per trial", lambda r: r["subgoals"]))
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 8.5), sharex=True)
    for ax, (label, key) in zip(axes, panels):
        runs = [_binned(rows, key, width) for _, rows in sorted(records.items()) if rows]
        if not runs:
            continue
        n = max(len(r) for r in runs)
        x = np.arange(n) * width + width / 2
        for r in runs:
            ax.plot(x[:len(r)], r, lw=0.5, color="0.6", alpha=0.7)
        cols = [[r[i] for r in runs if i < len(r)] for i in range(n)]
        mean = np.array([np.mean(c) for c in cols])
        lo, hi = (np.array([np.percentile(c, q) for c in cols]) for q in (25, 75))
        ax.fill_between(x, lo, hi, color="tab:blue", alpha=0.25, lw=0, label="quartiles of the runs")
        ax.plot(x, mean, color="tab:blue", lw=2, label=f"mean of the runs ({len(runs)})")
        ax.set_ylabel(label, fontsize=9)
    for rows in records.values():
        hit = next((r for r in rows if r.get("successes") == needed), None)
        if hit is not None:
            axes[0].plot(hit["trial"], 1.0, "o", mfc="none", mec="k", ms=7)
    axes[0].set_title(f"Learning to stand up: {len(records)} runs, {width}-trial bins "
                      f"(circles: a run's {needed}th stand-up)", fontsize=10)
    axes[0].legend(fontsize=8, loc="upper left")
    axes[-1].set_xlabel("trial")
    fig.tight_layout()
    path = out / name
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _interrupt(signum, _frame):
    raise KeyboardInterrupt(f"signal {signal.Signals(signum).name}")


def describe(summary: dict[str, Any], target: int) -> list[str]:
    """A finished run's figures in words, one line per seed and one for the run."""
    lines = [f"seed {s['seed']}: {s['trials']} trials, "
             + standups(s["successes"], target, s["trial_of_last_needed_success"])
             + (f" (not yet {target})" if s["successes"] and s["trial_of_last_needed_success"] is None else "")
             for s in summary["seeds"]]
    k, n, mean = summary["runs_reaching_target"], summary["runs"], summary["mean_trials_to_target"]
    lines.append((f"{k}/{n} runs reached {target} stand-ups, in {mean:.0f} trials on average" if k else
                  f"no run of {n} has reached {target} stand-ups yet") + f"; plot {summary['plot']}")
    return lines


def main(args) -> int:
    # SIGTERM stops training as Ctrl-C does: no new seed starts, each resumes from its checkpoint.
    signal.signal(signal.SIGTERM, _interrupt)
    cfg, path = load_train_config(args.config)
    if args.trials:
        cfg = dataclasses.replace(cfg, trials=args.trials)
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    try:
        summary = train_seeds(cfg, path, Path(args.out), seeds, args.workers,
                              Path(args.init) if args.init else None, ray=args.ray)
    except KeyboardInterrupt:
        print(f"stopped: every seed stopped; started again with --out {args.out}, each resumes from its "
              f"last checkpoint (every {cfg.checkpoint_every} trials)", file=sys.stderr)
        return 130
    if args.json:
        print(json.dumps(summary))
    else:
        print("\n".join(describe(summary, cfg.target)))
    return 0


def train_jobs(jobs: dict[Hashable, SeedJob], labels: dict[Hashable, str], workers: int | None,
               ray: str | None = None, stream: TextIO | None = None) -> dict[Hashable, dict[str, Any]]:
    """Run seed jobs (daemon.training.pool: local processes, or Ray tasks when `ray` is an address) with
    progress on `stream`; {key: the seed's summary}. Each writes its files under its job's OUT,
    which must exist (with RUN_FILE in it) before."""
    target = next(iter(jobs.values())).config.target
    progress = Progress(labels, {k: j.config.trials for k, j in jobs.items()}, target, stream)
    try:
        return pool.run_jobs(seed_task, jobs, workers, ray, progress)
    finally:
        progress.close()


def train_seeds(cfg: TrainConfig, path: Path, out: Path, seeds: list[int], workers: int | None,
                init: Path | None = None, ray: str | None = None, stream: TextIO | None = None) -> dict[str, Any]:
    """Train `seeds` into `out` (resuming what is there), at most `workers` at a time, in local
    processes or (`ray`) as Ray tasks; the summary."""
    if init is not None:             # refuse a bad file before any work starts
        (weights.read_weights if cfg.agent_kind == "hierarchical" else read_plain)(init)
    # absolute: a Ray worker on another machine starts in a directory of its own
    jobs = {s: SeedJob(s, out.resolve(), cfg, path.resolve(), init and init.resolve()) for s in seeds}
    _robot_files(jobs[seeds[0]])     # a bad robot.toml stops here, naming file and key
    out.mkdir(parents=True, exist_ok=True)
    (out / RUN_FILE).write_text(json.dumps({"config_file": str(path), "seeds": seeds,
                                            "config": dataclasses.asdict(cfg)}, indent=1, default=str))
    t0 = time.perf_counter()
    results = train_jobs(jobs, {s: f"seed {s}" for s in seeds}, workers, ray, stream)
    summaries = [results[s] for s in seeds]
    plot = plot_learning_curves(out, read_records(out, seeds), cfg.target)
    done = [s for s in summaries if s["trial_of_last_needed_success"] is not None]
    summary = {"seeds": summaries, "runs_reaching_target": len(done), "runs": len(summaries),
               "mean_trials_to_target": float(np.mean([s["trial_of_last_needed_success"] for s in done])) if done else None,
               "wall_s": round(time.perf_counter() - t0, 1), "plot": str(plot)}
    write_atomic(out / "summary.json", json.dumps(summary, indent=1).encode())
    return summary


def read_records(out: Path, seeds: list[int]) -> dict[int, list[dict[str, Any]]]:
    """Each seed's trial records under `out` (seeds without any left out)."""
    return {s: [json.loads(line) for line in (out / f"seed_{s}" / "trials.jsonl").read_text().splitlines()]
            for s in seeds if (out / f"seed_{s}" / "trials.jsonl").exists()}
