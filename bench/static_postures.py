"""Which of the upper level's grid postures can our robot be brought to slowly, at rest?

    .venv/bin/python bench/static_postures.py

From the settled lying start, the joint goals ramp at 20 deg/s (as the daemon's reset moves
them) to each (hip, knee) pair of a 10-deg x 5-deg sweep (hip 0..-150, knee 0..25 deg) under a
PD servo stiffer and better damped than eq. 3.18's (LINEAR_PD_DEG, N m/deg and N m s/deg: the PD
config/train-ch4-all.toml initialises 4.41's linear term as), then hold 2 s. Propped on its head
and toe, the robot's theta_m is fixed by the two joint angles; crouched on the foot it balances.
Every sample of the motion whose pitch rate is below 5 deg/s is a quasi-static posture. For each
grid posture of sec. 3.3.1 (theta_m 0..90 step 30, theta1 0..-150 step 50, theta2 0 and 25 deg)
the nearest such posture: within the thesis's 10-deg sub-goal test, the posture can be achieved
without a throw. Ground truth from the simulator (no sensor path). Writes
bench/results/static_postures.json.
"""

from __future__ import annotations

import datetime as dt
import json
import math
from pathlib import Path

import numpy as np

from standup.sim_bus.robot import SimRobot

HERE = Path(__file__).parent
D = math.pi / 180.0
LINEAR_PD_DEG = (1.05, 0.052)       # N m/deg, N m s/deg (eq. 3.18's: 0.26, 0.017)
RAMP_DEG_S = 20.0
HOLD_S = 2.0
SLOW_DEG_S = 5.0


def sweep(robot: SimRobot) -> tuple[list[dict], np.ndarray]:
    """The end pose of every target of the sweep, and every slow sample on the way (deg)."""
    k, b = (v / D for v in LINEAR_PD_DEG)
    robot.reset()
    lying = robot.snapshot()
    ends, slow = [], []
    for hip in range(0, -151, -10):
        for knee in range(0, 26, 5):
            robot.restore(lying)
            tr = robot.truth()
            goal = [tr.hip, tr.knee]
            step = RAMP_DEG_S * D * robot.dt
            held, n = 0.0, 0
            while held < HOLD_S:
                for i, target in enumerate((hip * D, knee * D)):
                    goal[i] += max(-step, min(step, target - goal[i]))
                tr = robot.truth()
                robot.step(k * (goal[0] - tr.hip) - b * tr.hip_rate, k * (goal[1] - tr.knee) - b * tr.knee_rate)
                if goal == [hip * D, knee * D]:
                    held += robot.dt
                n += 1
                if n % 20 == 0:
                    tr = robot.truth()
                    if abs(tr.pitch_rate) < SLOW_DEG_S * D:
                        slow.append((tr.theta_m / D, tr.hip / D, tr.knee / D))
            tr = robot.truth()
            ends.append({"target": [hip, knee], "end": [round(tr.theta_m / D, 1), round(tr.hip / D, 1), round(tr.knee / D, 1)],
                         "touching": sorted(n for n, c in tr.contacts.items() if c)})
    return ends, np.array(slow)


def main() -> int:
    ends, slow = sweep(SimRobot())
    nearest = {}
    for tm in (90, 60, 30, 0):
        for t1 in (0, -50, -100, -150):
            for t2 in (0, 25):
                d = np.linalg.norm(slow - np.array((tm, t1, t2)), axis=1)
                i = int(d.argmin())
                nearest[f"{tm},{t1},{t2}"] = {"distance_deg": round(float(d[i]), 1),
                                              "posture_deg": [round(float(v), 1) for v in slow[i]]}
    out = {"experiment": "static_postures", "date": dt.date.today().isoformat(),
           "command": ".venv/bin/python bench/static_postures.py",
           "pd_deg": list(LINEAR_PD_DEG), "ramp_deg_s": RAMP_DEG_S, "slow_deg_s": SLOW_DEG_S,
           "grid_nearest_quasi_static": nearest, "sweep_ends": ends}
    (HERE / "results" / "static_postures.json").write_text(json.dumps(out, indent=1) + "\n")
    print("| grid posture (theta_m, theta1, theta2) | nearest quasi-static posture | distance |")
    print("|---|---|---|")
    for key, v in nearest.items():
        mark = "**" if v["distance_deg"] < 10.0 else ""
        print(f"| ({key.replace(',', ', ')}) | {tuple(v['posture_deg'])} | {mark}{v['distance_deg']} deg{mark} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
