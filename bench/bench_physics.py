"""Physics speed: microseconds per 1 ms step, and simulated/wall time of physics + sensors.

The motion is a stand-up attempt (the demo's posture sequence under the PD servo), so the
contact law is exercised as in learning. If MuJoCo is installed (the `bench` extra), the same
robot is built there (same links, masses, inertias, planar base, contact spheres at the same
points, the same servo) as the peer to compare against; it is not a dependency of standup.

    python bench/bench_physics.py [--seconds 20] [--repeats 5]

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

from standup.daemon.controllers import DEFAULT_SEQUENCE_DEG
from standup.sim_bus.robot import SERVO_B, SERVO_K, SimRobot

SEGMENT = 1.0    # s per sub-goal of the cycle


def goal_at(t: float) -> tuple[float, float]:
    """The demo's sub-goals in a loop, SEGMENT seconds each (hip, knee in rad)."""
    i = int(t / SEGMENT) % len(DEFAULT_SEQUENCE_DEG)
    h, k = DEFAULT_SEQUENCE_DEG[i]
    return math.radians(h), math.radians(k)


def bench_standup(seconds: float, with_sensors: bool) -> tuple[float, float]:
    """(median us per step over 1000-step blocks, simulated/wall ratio) for our physics."""
    robot = SimRobot(seed=0)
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


MJCF = """
<mujoco model="standup">
  <option timestep="0.001" gravity="0 0 -9.81" integrator="Euler"/>
  <default><geom contype="1" conaffinity="1" friction="0.8 0.005 0.0001"/></default>
  <worldbody>
    <geom name="floor" type="plane" size="5 5 0.1"/>
    <body name="link3" pos="0 0 0.2">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="z" type="slide" axis="0 0 1"/>
      <joint name="pitch" type="hinge" axis="0 1 0"/>
      <inertial pos="0 0 0.075" mass="0.46" diaginertia="0.011 0.011 0.00011"/>
      <geom type="sphere" pos="0.06 0 0" size="0.005" mass="0"/>
      <geom type="sphere" pos="-0.04 0 0" size="0.005" mass="0"/>
      <body name="link2" pos="0 0 0.15">
        <joint name="knee" type="hinge" axis="0 -1 0" range="-150 150" damping="0.1"/>
        <inertial pos="0 0 0.075" mass="3.5" diaginertia="0.11 0.11 0.0011"/>
        <geom type="sphere" pos="0 0 0" size="0.005" mass="0"/>
        <body name="link1" pos="0 0 0.15">
          <joint name="hip" type="hinge" axis="0 -1 0" range="-150 150" damping="0.1"/>
          <inertial pos="0 0 0.2" mass="0.85" diaginertia="0.064 0.064 0.00064"/>
          <geom type="sphere" pos="0 0 0" size="0.005" mass="0"/>
          <geom type="sphere" pos="0 0 0.4" size="0.005" mass="0"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="hip" ctrlrange="-24 24"/>
    <motor joint="knee" ctrlrange="-24 24"/>
  </actuator>
</mujoco>
"""


def bench_mujoco(seconds: float) -> float | None:
    """Median us per step of the same robot and servo in MuJoCo, or None if not installed."""
    try:
        import mujoco
    except ImportError:
        return None
    model = mujoco.MjModel.from_xml_string(MJCF)
    data = mujoco.MjData(model)
    qpos0 = data.qpos.copy()
    qpos0[2] = math.pi / 2
    steps = int(seconds / model.opt.timestep)
    blocks: list[float] = []
    t_block = time.perf_counter()
    for n in range(steps):
        if n % 5000 == 0:
            data.qpos[:] = qpos0
            data.qvel[:] = 0
        gh, gk = goal_at((n % 5000) * model.opt.timestep)
        # qpos: x, z, pitch, knee, hip (same order as ours)
        data.ctrl[0] = SERVO_K * (gh - data.qpos[4]) - SERVO_B * data.qvel[4]
        data.ctrl[1] = SERVO_K * (gk - data.qpos[3]) - SERVO_B * data.qvel[3]
        mujoco.mj_step(model, data)
        if n % 1000 == 999:
            now = time.perf_counter()
            blocks.append((now - t_block) / 1000 * 1e6)
            t_block = now
    return statistics.median(blocks)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="physics step benchmark")
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per repeat")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "physics.json"))
    a = ap.parse_args(argv)
    ours, ours_ratio, full, full_ratio, peer = [], [], [], [], []
    for _ in range(a.repeats):
        us, r = bench_standup(a.seconds, with_sensors=False)
        ours.append(us)
        ours_ratio.append(r)
        us, r = bench_standup(a.seconds, with_sensors=True)
        full.append(us)
        full_ratio.append(r)
        m = bench_mujoco(a.seconds)
        if m is not None:
            peer.append(m)
    res = {
        "experiment": "physics_step",
        "physics_us_per_step_median": round(statistics.median(ours), 2),
        "physics_sim_over_wall": round(statistics.median(ours_ratio), 1),
        "physics_sensors_us_per_tick_median": round(statistics.median(full), 2),
        "physics_sensors_sim_over_wall": round(statistics.median(full_ratio), 1),
        "mujoco_us_per_step_median": round(statistics.median(peer), 2) if peer else None,
        "ours_over_mujoco_time_ratio": round(statistics.median(ours) / statistics.median(peer), 2) if peer else None,
        "targets": {"us_per_step": "<= 25", "sim_over_wall": ">= 40"},
        "repeats": a.repeats, "seconds_per_repeat": a.seconds,
        "date": dt.date.today().isoformat(),
        "command": "python bench/bench_physics.py " + " ".join(argv if argv is not None else sys.argv[1:]),
    }
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(res, indent=1) + "\n")
    print("| measure | ours | MuJoCo (peer) | target |")
    print("|---|---|---|---|")
    print(f"| physics step, median us | {res['physics_us_per_step_median']} | {res['mujoco_us_per_step_median']} | <= 25 |")
    print(f"| physics + sensors, median us per tick | {res['physics_sensors_us_per_tick_median']} | | |")
    print(f"| simulated / wall, physics + sensors | {res['physics_sensors_sim_over_wall']}x | | >= 40x |")
    print(f"| ours / MuJoCo time per step | {res['ours_over_mujoco_time_ratio']} | 1 | |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
