"""A peer of the thesis's learners: Stable-Baselines3's SAC and PPO on the Gymnasium environment
(sim_bus.gym_env), each for a fixed budget of simulated time, beside the hierarchy's figures.

    .venv/bin/pip install -e '.[bench]'
    .venv/bin/python bench/gym_peer.py [--minutes 2] [--seeds 0,1] [--algos sac,ppo] [--workers 2]
                                       [--hierarchy-runs bench/runs/E7r]

Each run learns on `standup/StandUp-v0` as registered (10-ms steps, eq. 3.22 integrated over
each step, the fall terminal -15, 10-s episodes, starts drawn by the seed as the daemon's reset
leaves the robot, observations scaled to order 1: angles in pi rad, rates in 10 rad/s) with
the discount of the thesis's tau = 0.5 s (eq. 3.12; gamma = exp(-dt / tau) = 0.9802),
Stable-Baselines3's default networks and hyperparameters otherwise, one CPU thread, until
`--minutes` of simulated time have been stepped. Per run: episodes and simulated minutes to
the first stand-up (the task rules' "stood": upright on the foot for 2 s), stand-ups and
outcomes in the budget, and the frozen (deterministic) policy's outcomes over 10 episodes
after it. The hierarchy's figures come from bench/results/E7r.json and E6.json (chapter 4's
learner with and without the teacher's via-points as sub-goals, 10 seeds each); the episode of
E7r's first stand-up from its per-trial records when `--hierarchy-runs` has them
(`bench/reproduce.py E7r` writes them to bench/runs/E7r; runs still going are left out).
Results to bench/results/gym_peer.json.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import multiprocessing as mp
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

from standup.sim_bus import gym_env

HERE = Path(__file__).resolve().parent
ALGOS = ("sac", "ppo")


def episode_log(budget_s: float):
    """A Stable-Baselines3 callback that records every finished episode's outcome and length
    in simulated seconds (the env's info), and ends learning once `budget_s` of simulated time
    has been stepped (PPO would otherwise finish its 2048-step rollout)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class EpisodeLog(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.episodes: list[tuple[str | None, float]] = []
            self.simulated = 0.0
            self._t = 0.0

        def _on_step(self) -> bool:
            (done,), (info,) = self.locals["dones"], self.locals["infos"]
            self.simulated += info["t"] - self._t
            self._t = 0.0 if done else info["t"]
            if done:
                self.episodes.append((info.get("outcome"), float(info["t"])))
            return self.simulated < budget_s - 1e-9

    return EpisodeLog()


def make_model(algo: str, env: gym.Env, seed: int):
    from stable_baselines3 import PPO, SAC

    cls = {"sac": SAC, "ppo": PPO}[algo]
    return cls("MlpPolicy", env, gamma=gym_env.discount(), seed=seed, device="cpu", verbose=0)


def frozen_outcomes(model, seed: int, episodes: int = 10) -> dict[str, int]:
    env = gym.make(gym_env.ENV_ID)
    counts: dict[str, int] = {}
    for i in range(episodes):
        obs, _ = env.reset(seed=10_000 + 100 * seed + i)
        while True:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                counts[info["outcome"]] = counts.get(info["outcome"], 0) + 1
                break
    return counts


def run(algo: str, seed: int, minutes: float) -> dict:
    import torch

    torch.set_num_threads(1)
    env = gym.make(gym_env.ENV_ID)
    model = make_model(algo, env, seed)
    log = episode_log(minutes * 60.0)
    cpu0 = time.process_time()
    # the callback ends learning at the budget; the step count only has to be beyond it
    model.learn(total_timesteps=2 * int(round(minutes * 60.0 / env.unwrapped.control_period)), callback=log)
    cpu = time.process_time() - cpu0
    eps = log.episodes
    first = next((i for i, (o, _) in enumerate(eps) if o == "stood"), None)
    outcomes: dict[str, int] = {}
    for o, _ in eps:
        outcomes[str(o)] = outcomes.get(str(o), 0) + 1
    return {
        "algo": algo, "seed": seed, "steps": model.num_timesteps, "episodes": len(eps),
        "simulated_minutes": round(log.simulated / 60.0, 2),
        "stand_ups": outcomes.get("stood", 0),
        "episode_of_first_stand_up": first + 1 if first is not None else None,
        "simulated_min_to_first_stand_up": round(sum(t for _, t in eps[:first + 1]) / 60.0, 2) if first is not None else None,
        "outcomes": outcomes,
        "mean_episode_s_last_100": round(float(np.mean([t for _, t in eps[-100:]])), 2) if eps else None,
        "frozen_outcomes_10": frozen_outcomes(model, seed),
        "cpu_s": round(cpu, 1),
    }


def hierarchy(runs_dir: Path | None) -> dict:
    """The hierarchy's figures: E7r and E6's summaries, and E7r's first stand-ups from its
    per-trial records when there are any."""
    out = {}
    for exp in ("E7r", "E6"):
        res = json.loads((HERE / "results" / f"{exp}.json").read_text())
        out[exp] = {k: res["ours"][k] for k in ("runs_with_a_stand_up", "of_runs", "mean_trials_to_10th_success",
                                                  "simulated_minutes")}
        out[exp]["trial_of_10th_success"] = [r["trial_of_10th_success"] for r in res["runs"]]
    if runs_dir is not None and runs_dir.is_dir():
        firsts, minutes, tenth = [], [], []
        for path in sorted(runs_dir.glob("seed_*/trials.jsonl")):
            rows = [json.loads(line) for line in path.read_text().splitlines()]
            hit = next((r["trial"] for r in rows if r.get("successes") == 10), None)
            if hit is None and len(rows) < 1000:
                continue                                  # a run still going: not counted
            i = next((k for k, r in enumerate(rows) if r["outcome"] == "stood"), None)
            tenth.append(hit)
            if i is not None:
                firsts.append(i + 1)
                minutes.append(sum(r["duration"] for r in rows[:i + 1]) / 60.0)
        out["E7r"]["rerun_runs"] = len(tenth)
        out["E7r"]["rerun_trial_of_10th_success"] = tenth
        out["E7r"]["episode_of_first_stand_up"] = firsts
        out["E7r"]["mean_episode_of_first_stand_up"] = float(np.mean(firsts)) if firsts else None
        out["E7r"]["mean_simulated_min_to_first_stand_up"] = round(float(np.mean(minutes)), 2) if minutes else None
    return out


def summary(runs: list[dict]) -> dict:
    out = {}
    for algo in sorted({r["algo"] for r in runs}):
        rs = [r for r in runs if r["algo"] == algo]
        hit = [r for r in rs if r["episode_of_first_stand_up"] is not None]
        out[algo] = {
            "runs": len(rs), "runs_with_a_stand_up": len(hit),
            "episodes": [r["episodes"] for r in rs],
            "episode_of_first_stand_up": [r["episode_of_first_stand_up"] for r in rs],
            "stand_ups": [r["stand_ups"] for r in rs],
            "frozen_stood_of_10": [r["frozen_outcomes_10"].get("stood", 0) for r in rs],
        }
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=2.0, help="simulated minutes per run (default 2)")
    ap.add_argument("--seeds", default="0,1", help="comma-separated seeds (default 0,1)")
    ap.add_argument("--algos", default=",".join(ALGOS), help="comma-separated, of sac, ppo")
    ap.add_argument("--workers", type=int, default=2, help="runs at a time, one process and CPU thread each")
    ap.add_argument("--hierarchy-runs", type=Path, default=HERE / "runs" / "E7r",
                    help="E7r's per-trial records (default bench/runs/E7r)")
    ap.add_argument("--out", type=Path, default=HERE / "results" / "gym_peer.json")
    ap.add_argument("--hierarchy-only", action="store_true",
                    help="no learning: read --out and write its hierarchy's figures again (once the E7r runs are in)")
    a = ap.parse_args(argv)
    if a.hierarchy_only:
        res = json.loads(a.out.read_text())
        res["hierarchy"] = hierarchy(a.hierarchy_runs)
        a.out.write_text(json.dumps(res, indent=1) + "\n")
        print(json.dumps(res["hierarchy"], indent=1))
        return 0
    algos = [s for s in a.algos.split(",") if s]
    if not set(algos) <= set(ALGOS):
        ap.error(f"--algos: expected of {', '.join(ALGOS)}, got {a.algos}")
    seeds = [int(s) for s in a.seeds.split(",") if s]
    jobs = [(algo, seed, a.minutes) for algo in algos for seed in seeds]
    if a.workers > 1:
        with mp.get_context("fork").Pool(a.workers) as pool:
            runs = pool.starmap(run, jobs)
    else:
        runs = [run(*j) for j in jobs]
    for r in runs:
        print(json.dumps(r), flush=True)
    res = {"experiment": "gym_peer", "env": gym_env.ENV_ID, "budget_simulated_minutes": a.minutes,
           "gamma": round(gym_env.discount(), 5), "observation_scale": [round(float(v), 6) for v in gym_env.OBS_SCALE],
           "summary": summary(runs), "hierarchy": hierarchy(a.hierarchy_runs),
           "runs": runs, "date": dt.date.today().isoformat(),
           "command": "python bench/gym_peer.py " + " ".join(sys.argv[1:] if argv is None else argv)}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(res, indent=1) + "\n")
    print(json.dumps(res["summary"], indent=1))
    print(json.dumps(res["hierarchy"], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
