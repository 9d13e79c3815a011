"""A learned controller judged where it runs: frozen, without exploration noise, through the
daemon and the CAN path, each trial from the daemon's own reset, on more than one robot.

    .venv/bin/python bench/frozen.py [--weights config/demo-weights.npz] [--trials 20] [--workers 2]
                                   [--no-realtime] [--robots sim_real,other] [--out FILE]

Each figure is one `standup demo --frozen --schedule none` process (the simulated robot on a
private bus, the daemon driving it with the learner frozen and sigma = 0): the nominal robot
(config/sim.toml), the perturbed one of the transfer test (config/sim-real.toml), the second
perturbed robot (config/sim-other.toml) and the nominal robot on MuJoCo's physics
(config/sim-mujoco.toml) in lockstep, `--workers` at a time, then the nominal robot in real
time at 1 kHz alone. The two perturbed robots, whose encoders are zeroed off by a few degrees
(their robot files' [sensors.encoder] zero_offset_deg), are calibrated first, anew each time,
through the daemon (bench/demo_runs.py's `calibrate`, as `standup ctl calibrate`; the files in
bench/runs/frozen/calibration/), and their runs load what it found. `--robots` judges some of
them only (names as in frozen.json): the others' figures are kept, each with the command and
date that made it, if they are of the same weights. Runs go to bench/runs/frozen/<robot>/ (kept
out of git); the counts go to bench/results/frozen.json (the bundled weights' record, which issue
13 asks for). `--out F` writes another file, for weights that are not bundled, and their runs to
bench/runs/frozen_out/<F's stem>/<robot>/:

    {"weights": path, "sha256": of the file, "one_joint": bool,
     "nominal": {"stood": n, "trials": N, "command": ..., "date": ...},
     "sim_real": {..., "calibration": {hip_offset_deg, knee_offset_deg, pitch_bias_deg, time}},
     "other": {...}, "mujoco": {...}, "realtime_nominal": {...}, "date": ..., "command": ...}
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

from demo_runs import CALIBRATED, calibrate, calibration_of, demo_command, run_demo  # noqa: E402
from demo_runs import ROBOTS as SIM  # noqa: E402

from standup.config import default_path  # noqa: E402
from standup.learning.weights import read_weights  # noqa: E402

#: name -> (the robot, timing)
ROBOTS = {"nominal": ("nominal", "lockstep"), "sim_real": ("sim_real", "lockstep"),
          "other": ("other", "lockstep"), "mujoco": ("mujoco", "lockstep"),
          "realtime_nominal": ("nominal", "realtime")}


def judge(weights: Path, robot: str, trials: int, calibration: dict[str, Path], runs: Path) -> dict:
    sim, timing = ROBOTS[robot]
    out = runs / robot
    shutil.rmtree(out, ignore_errors=True)
    cal = calibration.get(SIM[sim])
    code, res = run_demo(demo_command(weights, SIM[sim], out, trials, 0, timing, frozen=True, calibration=cal), out)
    if code != 0 or res is None:
        raise SystemExit(f"frozen run {out} failed (exit {code})")
    return {"stood": res["stand_ups"], "trials": res["trials"]} | ({"calibration": calibration_of(cal)} if cal else {})


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", default=str(default_path("demo-weights.npz")))
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--no-realtime", action="store_true", help="leave out the real-time run")
    ap.add_argument("--workers", type=int, default=2, help="lockstep runs at a time")
    ap.add_argument("--out", default=str(HERE / "results" / "frozen.json"),
                    help="the counts' file (default bench/results/frozen.json, the bundled weights')")
    ap.add_argument("--robots", default=",".join(ROBOTS),
                    help=f"comma-separated, of {', '.join(ROBOTS)}; the others' figures in frozen.json are kept")
    a = ap.parse_args()
    robots = [r for r in a.robots.split(",") if r]
    if unknown := set(robots) - set(ROBOTS):
        raise SystemExit(f"--robots: unknown {sorted(unknown)} (known: {', '.join(ROBOTS)})")
    weights = Path(a.weights).resolve()
    header, _ = read_weights(weights)
    res: dict = {"weights": str(weights.relative_to(HERE.parent)) if weights.is_relative_to(HERE.parent) else str(weights),
                 "sha256": hashlib.sha256(weights.read_bytes()).hexdigest(),
                 "one_joint": bool(header["params"]["one_joint"])}
    path = Path(a.out)
    kept = json.loads(path.read_text()) if path.exists() else {}
    if set(robots) != set(ROBOTS) and kept.get("sha256") == res["sha256"]:
        # the figures not run now, of the same weights: kept, each with the command that made it
        res |= {r: kept[r] | {k: kept[r].get(k, kept.get(k)) for k in ("command", "date")}
                for r in ROBOTS if r not in robots and r in kept}
    sims = {SIM[ROBOTS[r][0]] for r in robots}
    default = path.resolve() == (HERE / "results" / "frozen.json").resolve()
    # the bundled weights' runs in bench/runs/frozen/, another file's apart from them
    runs = HERE / "runs" / "frozen" if default else HERE / "runs" / "frozen_out" / path.stem
    calibration = {sim: calibrate(sim, runs / "calibration") for sim in sorted(sims & CALIBRATED)}
    command = ".venv/bin/python bench/frozen.py " + " ".join(sys.argv[1:])
    lockstep = [r for r in robots if ROBOTS[r][1] == "lockstep"]
    with ThreadPoolExecutor(a.workers) as pool:      # lockstep runs wait for nothing but the CPU
        for robot, out in zip(lockstep, pool.map(lambda r: judge(weights, r, a.trials, calibration, runs), lockstep)):
            res[robot] = out | {"command": command, "date": dt.date.today().isoformat()}
            print(f"{robot}: {out['stood']} of {out['trials']} stood", flush=True)
    if "realtime_nominal" in robots and not a.no_realtime:     # alone: real time wants a quiet machine
        res["realtime_nominal"] = judge(weights, "realtime_nominal", a.trials, calibration, runs) | {
            "command": command, "date": dt.date.today().isoformat()}
        print(f"realtime_nominal: {res['realtime_nominal']['stood']} of {a.trials} stood", flush=True)
    res = {k: v for k, v in res.items() if k not in ROBOTS} | {r: res[r] for r in ROBOTS if r in res}
    res |= {"date": dt.date.today().isoformat(), "command": command}
    path.write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
