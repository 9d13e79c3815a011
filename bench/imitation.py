"""The teachers of E7 (sec. 4.9): the PD servo's own stand-up on the nominal simulated robot,
written to config/teacher-pd.csv, or a learned controller's recorded stand-up (`--from-weights`:
frozen, the first of its trials that stands), and their via-points at a few tolerances.

    .venv/bin/python bench/imitation.py [--seed 0] [--out config/teacher-pd.csv]
    .venv/bin/python bench/imitation.py --from-weights W.npz --out config/teacher-route-h.csv

The motion is sim_bus.teacher.pd_stand_up's (PD_SEQUENCE_DEG: hip -143 / knee 5 deg, then
straight), as the learner sees it every 10 ms. Prints each tolerance's via-points in the upper
level's coordinates (theta_m, theta1, theta2) with their values (learning.imitation) and writes
bench/results/imitation.json (with `--from-weights`, imitation_<the file's stem>.json).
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
from standup.learning.weights import load_weights, robot_fingerprint
from standup.sim_bus.learning_env import SimLearningEnv
from standup.sim_bus.teacher import PD_SEQUENCE_DEG, agent_stand_up, pd_stand_up

HERE = Path(__file__).parent


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(default_path("teacher-pd.csv")))
    ap.add_argument("--from-weights", default=None, help="a learned controller's weights: its recorded stand-up")
    ap.add_argument("--tries", type=int, default=20, help="with --from-weights: trials to find a stand-up in")
    a = ap.parse_args()
    env = SimLearningEnv(seed=a.seed)
    if a.from_weights:
        # refused if learned on another robot model than the one recorded on here
        agent = load_weights(a.from_weights, robot_fingerprint(default_path("robot.urdf"), default_path("robot.toml")))[0]
        teacher = next((t for t in (agent_stand_up(env, agent) for _ in range(a.tries)) if t.stood), None)
        if teacher is None:
            print(f"{a.from_weights}: no stand-up in {a.tries} frozen trials: no teacher written", file=sys.stderr)
            return 1
    else:
        teacher = pd_stand_up(env)
        if not teacher.stood:
            print("the PD servo's sequence did not stand the robot up: no teacher written", file=sys.stderr)
            return 1
    imitation.save_teacher(a.out, teacher)
    p = load_train_config(default_path("train-ch4.toml"))[0].agent
    source = {"weights": a.from_weights} if a.from_weights else {"sequence_deg": PD_SEQUENCE_DEG}
    res = {"teacher": str(a.out), **source, "seed": a.seed,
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
    name = f"imitation_{Path(a.out).stem}.json" if a.from_weights else "imitation.json"
    (HERE / "results" / name).write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
