"""The project's physics against MuJoCo's: do the same motions end the same way?

    .venv/bin/python bench/engines.py [--sequences 300] [--seed 0]

Agreement: random PD sub-goal sequences, each run on both engines from their own settled lying
pose (sim_bus/robot.py; MuJoCo's model generated from the URDF, sim_bus/mujoco_physics.py) and
judged by the task rules (learning/task.py) on each engine's true theta_m and contacts. A
sequence is the stand-up's shape: a fold (hip -150..-90, knee 0..30 deg) for 0.2-0.8 s, a
rise (hip -60..0, knee 0..30 deg) for 0.1-0.6 s, then straight until the trial's 6 s, under the
PD servo of eq. 3.18 with no learned term. Counted: sequences with the same outcome on both,
and the stand-ups of each engine and of both.

Frozen: the bundled weights through the daemon and the CAN path on both robots, from
bench/results/frozen.json (`.venv/bin/python bench/frozen.py`, robots "nominal" and "mujoco"),
checked to be of the same weights file.

Writes bench/results/mujoco.json:
    {"agreement": {"sequences": n, "same_outcome": n, ...},
     "frozen": {"weights": path, "mujoco": {"stood": n, "trials": 20}, "ours": {...}}}
"""

from __future__ import annotations

import argparse
import datetime as dt
import hashlib
import json
import math
import sys
from pathlib import Path

import numpy as np

from standup.learning.task import TrialJudge
from standup.sim_bus.robot import SERVO_B, SERVO_K, SimRobot

HERE = Path(__file__).parent
TRIAL_S = 6.0
D = math.radians


def draw(rng: np.random.Generator) -> list[tuple[float, float, float]]:
    """[(hip rad, knee rad, seconds), ...]: fold, rise, straight for the rest of the trial."""
    fold = (D(rng.uniform(-150, -90)), D(rng.uniform(0, 30)), rng.uniform(0.2, 0.8))
    rise = (D(rng.uniform(-60, 0)), D(rng.uniform(0, 30)), rng.uniform(0.1, 0.6))
    return [fold, rise, (0.0, 0.0, TRIAL_S - fold[2] - rise[2])]


def run(robot: SimRobot, seq: list[tuple[float, float, float]]) -> str:
    robot.reset()
    judge = TrialJudge()
    steps = [(h, k) for h, k, s in seq for _ in range(int(round(s / robot.dt)))]
    for gh, gk in steps:
        q, v = robot.physics.q, robot.physics.v
        robot.step(SERVO_K * (gh - q[4]) - SERVO_B * v[4], SERVO_K * (gk - q[3]) - SERVO_B * v[3])
        t = robot.truth()
        out = judge.update(t.t, t.theta_m, *t.touching())
        if out is not None:
            return out.value
    return "time limit"


def agreement(n: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    ours, theirs = SimRobot(), SimRobot(engine="mujoco")
    same = 0
    counts: dict[str, dict[str, int]] = {"ours": {}, "mujoco": {}}
    both_stood = 0
    for i in range(n):
        seq = draw(rng)
        a, b = run(ours, seq), run(theirs, seq)
        same += a == b
        both_stood += a == b == "stood"
        for name, out in (("ours", a), ("mujoco", b)):
            counts[name][out] = counts[name].get(out, 0) + 1
        if (i + 1) % 50 == 0:
            print(f"{i + 1}/{n}: same outcome {same}", flush=True)
    return {"sequences": n, "same_outcome": same, "outcomes": counts, "both_stood": both_stood,
            "seed": seed}


def frozen() -> dict:
    res = json.loads((HERE / "results" / "frozen.json").read_text())
    weights = HERE.parent / res["weights"]
    if hashlib.sha256(weights.read_bytes()).hexdigest() != res["sha256"]:
        raise SystemExit(f"bench/results/frozen.json is of another {res['weights']}: run bench/frozen.py again")
    if "mujoco" not in res:
        raise SystemExit("bench/results/frozen.json has no MuJoCo run: run bench/frozen.py again")
    return {"weights": res["weights"], "sha256": res["sha256"], "mujoco": res["mujoco"],
            "ours": res["nominal"], "date": res["date"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sequences", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    import mujoco

    res = {"agreement": agreement(a.sequences, a.seed), "frozen": frozen(),
           "mujoco_version": mujoco.__version__, "date": dt.date.today().isoformat(),
           "command": ".venv/bin/python bench/engines.py " + " ".join(sys.argv[1:])}
    (HERE / "results" / "mujoco.json").write_text(json.dumps(res, indent=1) + "\n")
    g = res["agreement"]
    print(f"same outcome in {g['same_outcome']} of {g['sequences']}; stood: ours "
          f"{g['outcomes']['ours'].get('stood', 0)}, MuJoCo {g['outcomes']['mujoco'].get('stood', 0)}, "
          f"both {g['both_stood']}")
    f = res["frozen"]
    print(f"frozen {f['weights']}: MuJoCo {f['mujoco']['stood']}/{f['mujoco']['trials']}, "
          f"ours {f['ours']['stood']}/{f['ours']['trials']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
