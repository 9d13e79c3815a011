"""A frozen learning session on a lossy bus: no trip, every loss counted.

    .venv/bin/python bench/soak.py [--minutes 10]

`standup demo --frozen --schedule none` (the bundled weights, learning off, no exploration
noise; trials with the daemon's own reset between them) in lockstep on config/sim-lossy.toml:
1 % of every sensor's and the motor driver's frames lost, 0.5 % of the torque commands. Trials
until the simulated time passes `--minutes`. Writes bench/results/soak.json: how the session
ended, the simulated minutes, the trials and stand-ups. Runs in bench/runs/soak/ (not in git).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import shutil
import subprocess
import sys
from pathlib import Path

from standup.config import default_path

HERE = Path(__file__).parent
TRIAL_S = 14.0          # simulated s a frozen trial and its reset take, about (bench/RESULTS.md)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="simulated minutes at least")
    ap.add_argument("--summary-only", action="store_true", help="summarise the last run again")
    a = ap.parse_args()
    out = HERE / "runs" / "soak"
    if not a.summary_only:
        shutil.rmtree(out, ignore_errors=True)
        run_session(out, int(a.minutes * 60 / TRIAL_S) + 2)
    demo = json.loads((out / "demo.json").read_text())
    [summary] = [json.loads(p.read_text()) for p in (out / "sessions").glob("*/summary.json")]
    # the session's runs (a new one after each turn-over by hand) cover one stretch of ticks
    first, last = summary["runs"][0], summary["runs"][-1]
    res = {"sim_config": "config/sim-lossy.toml", "end": demo["end"], "trials": demo["trials"],
           "stand_ups": demo["stand_ups"], "turnovers": demo["turnovers"],
           "simulated_minutes": round((last["tick_end"] - first["tick_start"]) / 60_000, 1),
           "wall_s": demo["wall_s"], "date": dt.date.today().isoformat(),
           "command": "python bench/soak.py " + " ".join(sys.argv[1:])}
    (HERE / "results" / "soak.json").write_text(json.dumps(res, indent=1) + "\n")
    print(json.dumps(res, indent=1))
    return 0 if demo["end"]["outcome"] == "trials done" else 1


def run_session(out: Path, trials: int) -> None:
    subprocess.run([sys.executable, "-m", "standup.daemon.cli", "demo", "--frozen", "--schedule", "none",
                    "--trials", str(trials), "--successes", "0", "--sim-config", str(default_path("sim-lossy.toml")),
                    "--out", str(out)], check=True, stdout=subprocess.DEVNULL)


if __name__ == "__main__":
    raise SystemExit(main())
