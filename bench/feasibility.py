"""Does the stand-up exist on our simulated robot, and does it need momentum?

Random sequences of posture sub-goals (hip theta1 in [-150, 0] deg, knee theta2 in [0, 25]
deg, the upper level's one-sided ranges of sec. 3.3.1), each held by the thesis's PD servo
(eq. 3.18 without learned feedback) until the posture is within 10 deg or a time limit, then
the upright posture (0, 0). A try succeeds when the robot then stands by the task rules of
learning.task (upright with only the foot touching for 2 s, without a fall or a jump).
Prints the success fraction and the best sequences, and
writes bench/results/feasibility.json.

    .venv/bin/python bench/feasibility.py --tries 2000 --subgoals 3 --workers 2
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

from standup.learning.task import Outcome, TaskRules, TrialJudge
from standup.sim_bus.robot import SERVO_B, SERVO_K, SimRobot

SUBGOAL_TIME = 1.0     # s per sub-goal
FINAL_TIME = 4.0       # s for the upright sub-goal (the 2 s hold included)
REACH = math.radians(10.0)


def run_sequence(robot: SimRobot, goals: list[tuple[float, float]], judge: TrialJudge) -> dict:
    """Drive `goals` (hip, knee in rad) then upright; return what happened."""
    robot.reset()
    judge.reset()
    for i, (gh, gk) in enumerate(goals + [(0.0, 0.0)]):
        final = i == len(goals)
        for _ in range(int((FINAL_TIME if final else SUBGOAL_TIME) / robot.dt)):
            q, v = robot.physics.q, robot.physics.v
            robot.step(SERVO_K * (gh - q[4]) - SERVO_B * v[4], SERVO_K * (gk - q[3]) - SERVO_B * v[3])
            t = robot.truth()
            verdict = judge.update(t.t, t.theta_m, *t.touching())
            if verdict is not None:
                return {"success": verdict is Outcome.STOOD, "outcome": verdict.value, "reached": i}
            if not final and math.hypot(t.hip - gh, t.knee - gk) < REACH:
                break
    return {"success": False, "outcome": "time limit", "reached": len(goals)}


def _worker(args: tuple[int, int, int]) -> list[dict]:
    seed, tries, n = args
    rng = np.random.default_rng(seed)
    robot = SimRobot(seed=seed)
    judge = TrialJudge(TaskRules())
    out = []
    for _ in range(tries):
        goals = [(math.radians(rng.uniform(-150, 0)), math.radians(rng.uniform(0, 25))) for _ in range(n)]
        res = run_sequence(robot, goals, judge)
        res["goals_deg"] = [(round(math.degrees(a), 1), round(math.degrees(b), 1)) for a, b in goals]
        out.append(res)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tries", type=int, default=1000)
    ap.add_argument("--subgoals", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "feasibility.json"))
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    per = a.tries // a.workers
    with mp.Pool(a.workers) as pool:
        results = [r for chunk in pool.map(_worker, [(s, per, a.subgoals) for s in range(a.workers)]) for r in chunk]
    wall = time.perf_counter() - t0
    wins = [r for r in results if r["success"]]
    summary = {
        "experiment": "feasibility",
        "subgoals": a.subgoals, "tries": len(results), "successes": len(wins),
        "success_fraction": len(wins) / len(results),
        "outcomes": {o: sum(r["outcome"] == o for r in results) for o in ("stood", "fell", "jumped", "time limit")},
        "examples": [r["goals_deg"] for r in wins[:10]],
        "wall_s": round(wall, 1), "date": dt.date.today().isoformat(),
        "command": ".venv/bin/python bench/feasibility.py " + " ".join(argv if argv is not None else sys.argv[1:]),
    }
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(summary, indent=1))
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
