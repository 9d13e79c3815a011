"""`standup demo` runs for the benchmarks that judge controllers through the daemon and the CAN
path (bench/frozen.py, bench/e5.py): one process each, the simulated robot on a private bus, the
daemon's own reset between trials. One home for the command and the robots' sim configs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from standup.config import default_path

#: The robots controllers are judged on: name -> sim config (config/)
ROBOTS = {"nominal": "sim.toml", "sim_real": "sim-real.toml", "other": "sim-other.toml",
          "mujoco": "sim-mujoco.toml"}


def demo_command(weights: Path, sim: str, out: Path, trials: int, successes: int,
                 timing: str = "lockstep", frozen: bool = False, resume: bool = False) -> list[str]:
    """The `standup demo` command line: `frozen` runs the controller as it is (no learning, no
    noise: `--frozen --schedule none`), otherwise it learns with sec. 3.4's schedule
    (`--schedule thesis`, daemon.toml [learning])."""
    cmd = [sys.executable, "-m", "standup.daemon.cli", "demo", "--sim-config", str(default_path(sim)),
           "--weights", str(weights), "--trials", str(trials), "--successes", str(successes),
           "--timing", timing, "--out", str(out)]
    cmd += ["--frozen", "--schedule", "none"] if frozen else ["--schedule", "thesis"]
    return cmd + (["--resume"] if resume else [])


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
