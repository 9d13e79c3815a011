"""A learned controller judged where it runs: frozen, without exploration noise, through the
daemon and the CAN path, each trial from the daemon's own reset, on more than one robot.

    .venv/bin/python bench/frozen.py [--weights config/demo-weights.npz] [--trials 20] [--workers 2]
                                   [--no-realtime]

Each figure is one `standup demo --frozen --schedule none` process (the simulated robot on a
private bus, the daemon driving it with the learner frozen and sigma = 0): the nominal robot
(config/sim.toml), the perturbed one of the transfer test (config/sim-real.toml), the second
perturbed robot (config/sim-other.toml) and the nominal robot on MuJoCo's physics
(config/sim-mujoco.toml) in lockstep, `--workers` at a time, then the nominal robot in real
time at 1 kHz alone. Runs go to bench/runs/frozen/<robot>/ (kept out of
git); the counts go to bench/results/frozen.json:

    {"weights": path, "sha256": of the file, "one_joint": bool,
     "nominal": {"stood": n, "trials": N}, "sim_real": {...}, "other": {...}, "mujoco": {...},
     "realtime_nominal": {...}}
"""

from __future__ import annotations

import argparse
import datetime as dt
import hashlib
import json
import shutil
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))

from demo_runs import ROBOTS as SIM  # noqa: E402
from demo_runs import demo_command, run_demo  # noqa: E402

from standup.config import default_path  # noqa: E402
from standup.learning.weights import read_weights  # noqa: E402

#: name -> (the robot, timing)
ROBOTS = {"nominal": ("nominal", "lockstep"), "sim_real": ("sim_real", "lockstep"),
          "other": ("other", "lockstep"), "mujoco": ("mujoco", "lockstep"),
          "realtime_nominal": ("nominal", "realtime")}


def judge(weights: Path, robot: str, trials: int) -> dict:
    sim, timing = ROBOTS[robot]
    out = HERE / "runs" / "frozen" / robot
    shutil.rmtree(out, ignore_errors=True)
    code, res = run_demo(demo_command(weights, SIM[sim], out, trials, 0, timing, frozen=True), out)
    if code != 0 or res is None:
        raise SystemExit(f"frozen run {out} failed (exit {code})")
    return {"stood": res["stand_ups"], "trials": res["trials"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", default=str(default_path("demo-weights.npz")))
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--no-realtime", action="store_true", help="leave out the real-time run")
    ap.add_argument("--workers", type=int, default=2, help="lockstep runs at a time")
    a = ap.parse_args()
    weights = Path(a.weights).resolve()
    header, _ = read_weights(weights)
    res: dict = {"weights": str(weights.relative_to(HERE.parent)) if weights.is_relative_to(HERE.parent) else str(weights),
                 "sha256": hashlib.sha256(weights.read_bytes()).hexdigest(),
                 "one_joint": bool(header["params"]["one_joint"])}
    lockstep = [r for r in ROBOTS if ROBOTS[r][1] == "lockstep"]
    with ThreadPoolExecutor(a.workers) as pool:      # lockstep runs wait for nothing but the CPU
        for robot, out in zip(lockstep, pool.map(lambda r: judge(weights, r, a.trials), lockstep)):
            res[robot] = out
            print(f"{robot}: {out['stood']} of {out['trials']} stood", flush=True)
    if not a.no_realtime:                            # alone: real time wants a quiet machine
        res["realtime_nominal"] = judge(weights, "realtime_nominal", a.trials)
        print(f"realtime_nominal: {res['realtime_nominal']['stood']} of {a.trials} stood", flush=True)
    res |= {"date": dt.date.today().isoformat(), "command": ".venv/bin/python bench/frozen.py " + " ".join(sys.argv[1:])}
    (HERE / "results" / "frozen.json").write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
