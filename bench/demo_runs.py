"""`standup demo` runs for the benchmarks that judge controllers through the daemon and the CAN
path (bench/frozen.py, bench/e5.py): one process each, the simulated robot on a private bus, the
daemon's own reset between trials. One home for the command, the robots' sim configs and their
calibration. The runs keep no Rerun recording (`--no-recording`: the writer's process is the
slow part of a start on a loaded machine, and the benches read the sessions' trial records)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

from standup.config import default_path

#: The robots controllers are judged on: name -> sim config (config/)
ROBOTS = {"nominal": "sim.toml", "sim_real": "sim-real.toml", "other": "sim-other.toml",
          "mujoco": "sim-mujoco.toml"}
#: The robots whose encoders were zeroed off as mounted (their robot files' [sensors.encoder]
#: zero_offset_deg, a few degrees per joint): a bench calibrates them first, through the daemon
#: (`calibrate`), and every run on them loads what it found. The nominal robots are as
#: modelled: calibrating them would only add the calibration's own error.
CALIBRATED = {"sim-real.toml", "sim-other.toml"}


def demo_command(weights: Path, sim: str, out: Path, trials: int, successes: int,
                 timing: str = "lockstep", frozen: bool = False, resume: bool = False,
                 calibration: Path | None = None) -> list[str]:
    """The `standup demo` command line: `frozen` runs the controller as it is (no learning, no
    noise: `--frozen --schedule none`), otherwise it learns with sec. 3.4's schedule
    (`--schedule thesis`, daemon.toml [learning]); `calibration`: the robot's calibration file
    (`calibrate`'s), loaded at start."""
    cmd = [sys.executable, "-m", "standup.daemon.cli", "demo", "--sim-config", str(default_path(sim)),
           "--weights", str(weights), "--trials", str(trials), "--successes", str(successes),
           "--timing", timing, "--out", str(out), "--no-recording"]
    cmd += ["--frozen", "--schedule", "none"] if frozen else ["--schedule", "thesis"]
    cmd += ["--calibration", str(calibration)] if calibration is not None else []
    return cmd + (["--resume"] if resume else [])


def calibrate(sim: str, where: Path, again: bool = True) -> Path:
    """The robot of `sim` calibrated through the daemon, as `standup ctl calibrate` does (`standup
    demo --calibrate --trials 0`: the daemon's calibration session homes the joints against
    their stops from lying at rest, daemon/sessions/calibration.py); the file it stored,
    where/<sim without .toml>.json (its run in where/<the same>/). `again`: measured anew (a
    bench that starts its runs afresh); otherwise a file already there is kept (a bench that
    resumes runs, which must go on with the calibration they began with). SystemExit if the
    calibration was refused or failed."""
    name = Path(sim).stem
    out, file = where / name, where / f"{name}.json"
    if file.exists() and not again:
        return file
    shutil.rmtree(out, ignore_errors=True)
    file.unlink(missing_ok=True)
    cmd = [sys.executable, "-m", "standup.daemon.cli", "demo", "--sim-config", str(default_path(sim)),
           "--calibrate", "--trials", "0", "--calibration", str(file), "--out", str(out), "--no-recording"]
    code, res = run_demo(cmd, out, out / "demo.log")
    if code != 0 or res is None or res["calibration"]["state"] != "calibrated" or not file.exists():
        raise SystemExit(f"calibration of {sim} failed (exit {code}); see {out / 'demo.log'}")
    return file


def calibration_of(file: Path | None) -> dict | None:
    """What a calibration file says, for a results file: offsets and bias (deg), when."""
    if file is None:
        return None
    c = json.loads(file.read_text())
    return {k: c[k] for k in ("hip_offset_deg", "knee_offset_deg", "pitch_bias_deg", "time")}


def run_demo(cmd: list[str], out: Path, log: Path | None = None) -> tuple[int, dict | None]:
    """Run it (output appended to `log`, or dropped); (exit code, its demo.json or None)."""
    out.mkdir(parents=True, exist_ok=True)
    if log is None:
        p = subprocess.run(cmd, stdout=subprocess.DEVNULL)
    else:
        with log.open("a") as f:
            p = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT)
    done = out / "demo.json"
    return p.returncode, json.loads(done.read_text()) if done.exists() else None
