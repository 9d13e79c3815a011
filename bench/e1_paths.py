"""How close does our robot's own stand-up pass the upper level's grid postures (sec. 3.3.1)?

    python bench/e1_paths.py

The PD servo of eq. 3.18 alone (no learned feedback) stands our simulated robot up with the
two-step sequence hip -143 deg / knee 5 deg, then upright (bench/feasibility.py found it among
random sequences). Along that trajectory, sampled every 10 ms as the learner sees it (sensor
models, state estimator, kinematics), this prints for every grid posture
(theta_m, theta1, theta2) of sec. 3.3.1 within 30 deg of the path the closest approach and
the offsets there: a sub-goal counts as achieved within 10 deg (sec. 3.2.3). Writes
bench/results/e1_paths.json.
"""

from __future__ import annotations

import datetime as dt
import itertools
import json
import math
from pathlib import Path

import numpy as np

from standup.learning.episode import ServoCommand
from standup.sim_bus.learning_env import SimLearningEnv

HERE = Path(__file__).parent
D = math.pi / 180.0
SEQUENCE_DEG = ((-143.0, 5.0), (0.0, 0.0))        # held 1 s (or until within 7 deg), then 4 s
GRID = list(itertools.product((90, 60, 30, 0), (0, -50, -100, -150), (0, 25)))


def trajectory(seed: int = 0) -> tuple[np.ndarray, str]:
    env = SimLearningEnv(seed=seed)
    o = env.reset()
    path = []
    for i, (h, k) in enumerate(SEQUENCE_DEG):
        final = i == len(SEQUENCE_DEG) - 1
        t0 = o.t
        while o.t - t0 < (4.0 if final else 1.0):
            o = env.advance(ServoCommand(h * D, k * D))
            path.append((o.theta_m / D, o.x[1] / D, o.x[2] / D))
            if o.outcome is not None:
                return np.array(path), o.outcome.value
            if not final and abs(o.x[1] / D - h) < 7 and abs(o.x[2] / D - k) < 7:
                break
    return np.array(path), "time limit"


def main() -> int:
    path, outcome = trajectory()
    rows = []
    for g in GRID:
        d = np.linalg.norm(path - np.array(g, dtype=float), axis=1)
        i = int(np.argmin(d))
        if d[i] < 30.0:
            rows.append({"posture": g, "closest_deg": round(float(d[i]), 1),
                         "offsets_deg": [round(float(v), 1) for v in path[i] - np.array(g)], "t": round(0.01 * (i + 1), 2)})
    rows.sort(key=lambda r: r["t"])
    print(f"PD servo, sequence {SEQUENCE_DEG}: {outcome}")
    print("| grid posture (theta_m, theta1, theta2) | closest approach | offsets there (theta_m, theta1, theta2) | t s |")
    print("|---|---|---|---|")
    for r in rows:
        print(f"| {tuple(r['posture'])} | {r['closest_deg']} deg | {tuple(r['offsets_deg'])} | {r['t']} |")
    res = {"sequence_deg": SEQUENCE_DEG, "outcome": outcome, "postures_within_30_deg": rows,
           "within_10_deg": [r["posture"] for r in rows if r["closest_deg"] < 10.0],
           "date": dt.date.today().isoformat(), "command": "python bench/e1_paths.py"}
    (HERE / "results" / "e1_paths.json").write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
