"""Physics speed: microseconds per 1 ms step, and simulated/wall time of physics + sensors.

The motion is a stand-up attempt (the demo's posture sequence under the PD servo), so the
contact law is exercised as in learning. If MuJoCo is installed (the `mujoco` extra), the peer
is the model `physics = "mujoco"` runs (sim_bus/mujoco_physics.py: generated from the URDF,
started from its own settled pose), with the same motion: raw `mj_step`, and through `SimRobot`
(MuJoCo's step plus reading its contacts back into the project's interface).

    .venv/bin/python bench/bench_physics.py [--seconds 20] [--repeats 3]

Writes bench/results/physics.json and prints a markdown table for bench/RESULTS.md.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import statistics
import sys
import time
from pathlib import Path

from standup.daemon.controllers.base import DEFAULT_SEQUENCE_DEG
from standup.sim_bus.robot import SERVO_B, SERVO_K, SimRobot

SEGMENT = 1.0    # s per sub-goal of the cycle


def goal_at(t: float) -> tuple[float, float]:
    """The demo's sub-goals in a loop, SEGMENT seconds each (hip, knee in rad)."""
    i = int(t / SEGMENT) % len(DEFAULT_SEQUENCE_DEG)
    h, k = DEFAULT_SEQUENCE_DEG[i]
    return math.radians(h), math.radians(k)


def bench_standup(seconds: float, with_sensors: bool, engine: str = "builtin") -> tuple[float, float]:
    """(median us per step over 1000-step blocks, simulated/wall ratio) through `SimRobot`."""
    robot = SimRobot(seed=0, engine=engine)
    ph = robot.physics
    steps = int(seconds / robot.dt)
    blocks: list[float] = []
    t_start = time.perf_counter()
    t_block = t_start
    for n in range(steps):
        if n % 5000 == 0:
            robot.reset()                       # a new trial every 5 s, as in learning
        gh, gk = goal_at((n % 5000) * robot.dt)
        q, v = ph.q, ph.v
        robot.step(SERVO_K * (gh - q[4]) - SERVO_B * v[4], SERVO_K * (gk - q[3]) - SERVO_B * v[3])
        if with_sensors:
            robot.sample_sensors()
        if n % 1000 == 999:
            now = time.perf_counter()
            blocks.append((now - t_block) / 1000 * 1e6)
            t_block = now
    wall = time.perf_counter() - t_start
    return statistics.median(blocks), seconds / wall


def bench_mujoco(seconds: float) -> tuple[float, float] | None:
    """(median us per raw `mj_step`, median us per step through `SimRobot`) for the same robot
    in MuJoCo, or None if it is not installed. The model is the one `physics = "mujoco"` runs
    (sim_bus/mujoco_physics.py, generated from config/robot.urdf + robot.toml), started from its
    own settled lying pose, with the same motion and servo as `bench_standup`."""
    try:
        import mujoco
    except ImportError:
        return None
    robot = SimRobot(seed=0, engine="mujoco")
    ph = robot.physics
    model, data = ph.mj_model, ph.mj_data
    hip, knee = ph._mj_dof["hip"], ph._mj_dof["knee"]
    settled = robot._settled
    steps = int(seconds / robot.dt)
    blocks: list[float] = []
    t_block = time.perf_counter()
    for n in range(steps):
        if n % 5000 == 0:
            ph.load(settled)                    # the settled pose, as SimRobot.reset
        gh, gk = goal_at((n % 5000) * robot.dt)
        # qpos: x, z, pitch, knee, hip (as ours); the torque straight onto the joints' dofs
        data.qfrc_applied[hip] = SERVO_K * (gh - data.qpos[hip]) - SERVO_B * data.qvel[hip]
        data.qfrc_applied[knee] = SERVO_K * (gk - data.qpos[knee]) - SERVO_B * data.qvel[knee]
        mujoco.mj_step(model, data)
        if n % 1000 == 999:
            now = time.perf_counter()
            blocks.append((now - t_block) / 1000 * 1e6)
            t_block = now
    raw = statistics.median(blocks)
    through, _ = bench_standup(seconds, with_sensors=False, engine="mujoco")
    return raw, through


def _mujoco_version() -> str | None:
    try:
        import mujoco
    except ImportError:
        return None
    return mujoco.__version__


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="physics step benchmark")
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per repeat")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "physics.json"))
    a = ap.parse_args(argv)
    ours, ours_ratio, full, full_ratio, peer, peer_through = [], [], [], [], [], []
    for _ in range(a.repeats):
        us, r = bench_standup(a.seconds, with_sensors=False)
        ours.append(us)
        ours_ratio.append(r)
        us, r = bench_standup(a.seconds, with_sensors=True)
        full.append(us)
        full_ratio.append(r)
        m = bench_mujoco(a.seconds)
        if m is not None:
            peer.append(m[0])
            peer_through.append(m[1])
    res = {
        "experiment": "physics_step",
        "physics_us_per_step_median": round(statistics.median(ours), 2),
        "physics_sim_over_wall": round(statistics.median(ours_ratio), 1),
        "physics_sensors_us_per_tick_median": round(statistics.median(full), 2),
        "physics_sensors_sim_over_wall": round(statistics.median(full_ratio), 1),
        "mujoco_us_per_step_median": round(statistics.median(peer), 2) if peer else None,
        "mujoco_through_simrobot_us_per_step_median": round(statistics.median(peer_through), 2) if peer else None,
        "mujoco_version": _mujoco_version(),
        "ours_over_mujoco_time_ratio": round(statistics.median(ours) / statistics.median(peer), 2) if peer else None,
        "targets": {"us_per_step": "<= 25", "sim_over_wall": ">= 40"},
        "repeats": a.repeats, "seconds_per_repeat": a.seconds,
        "date": dt.date.today().isoformat(),
        "command": ".venv/bin/python bench/bench_physics.py " + " ".join(argv if argv is not None else sys.argv[1:]),
    }
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(res, indent=1) + "\n")
    print("| measure | ours | MuJoCo (peer) | target |")
    print("|---|---|---|---|")
    print(f"| physics step, median us | {res['physics_us_per_step_median']} | {res['mujoco_us_per_step_median']} | <= 25 |")
    print(f"| physics + sensors, median us per tick | {res['physics_sensors_us_per_tick_median']} | | |")
    print(f"| simulated / wall, physics + sensors | {res['physics_sensors_sim_over_wall']}x | | >= 40x |")
    print(f"| ours / MuJoCo time per step | {res['ours_over_mujoco_time_ratio']} | 1 | |")
    print(f"| through SimRobot, median us per step | {res['physics_us_per_step_median']} | "
          f"{res['mujoco_through_simrobot_us_per_step_median']} | |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
