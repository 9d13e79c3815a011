"""The teacher of E7 (sec. 4.9): the PD servo's own stand-up on the nominal simulated robot,
written to config/teacher-pd.csv, and its via-points at a few tolerances.

    .venv/bin/python bench/imitation.py [--seed 0] [--out config/teacher-pd.csv]

The motion is sim_bus.teacher.pd_stand_up's (PD_SEQUENCE_DEG: hip -143 / knee 5 deg, then
straight), as the learner sees it every 10 ms. Prints each tolerance's via-points in the upper
level's coordinates (theta_m, theta1, theta2) with their values (learning.imitation) and writes
bench/results/imitation.json.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import sys
from pathlib import Path

from standup.config import default_path
from standup.daemon.training.train import load_train_config
from standup.learning import imitation
from standup.sim_bus.learning_env import SimLearningEnv
from standup.sim_bus.teacher import PD_SEQUENCE_DEG, pd_stand_up

HERE = Path(__file__).parent


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(default_path("teacher-pd.csv")))
    a = ap.parse_args()
    teacher = pd_stand_up(SimLearningEnv(seed=a.seed))
    if not teacher.stood:
        print("the PD servo's sequence did not stand the robot up: no teacher written", file=sys.stderr)
        return 1
    imitation.save_teacher(a.out, teacher)
    p = load_train_config(default_path("train-ch4.toml"))[0].agent
    res = {"teacher": str(a.out), "sequence_deg": PD_SEQUENCE_DEG, "seed": a.seed,
           "duration_s": round(float(teacher.t[-1]), 2), "via_points": {}}
    for tol in (5.0, 10.0, 20.0):
        pts = imitation.via_points(teacher, tol)
        vals = imitation.via_point_values(teacher, pts, p.upper_tau, p.height_reward, total_length=p.total_length)
        rows = [{"t": round(float(teacher.t[i]), 2),
                 "posture_deg": [round(math.degrees(v), 1) for v in teacher.posture(i)],
                 "value": round(float(v), 3)} for i, v in zip(pts, vals)]
        res["via_points"][str(tol)] = rows
        print(f"tolerance {tol:g} deg: {len(pts)} via-points")
        for r in rows:
            print(f"  t {r['t']:5.2f} s  (theta_m, theta1, theta2) = {r['posture_deg']}  value {r['value']}")
    res |= {"date": dt.date.today().isoformat(), "command": "python bench/imitation.py " + " ".join(sys.argv[1:])}
    (HERE / "results" / "imitation.json").write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
