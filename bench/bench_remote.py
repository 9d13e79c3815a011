"""Remote and telemetry benchmark -> bench/results/remote.json.

The daemon runs in this process in real time (1 kHz) against the simulated robot on a virtual
bus (its nodes in a thread), with the Zenoh remote and Rerun telemetry attached as `standup
daemon` attaches them; the client is another process. Measured:
- command round trip (client process: `status`, and `arm`/`disarm` through the control thread);
- e-stop latency: client send -> first zero-torque TORQUE_CMD on the bus (a listener on the
  bus, CLOCK_MONOTONIC shared by both processes), and in ticks from the query's arrival;
- the control thread's cost of telemetry per tick (the on_tick hook, timed around each call);
- the loop's wake-up lateness with telemetry on and off, in the same run, and their ratio.

    python bench/bench_remote.py [--seconds 20] [--rounds 200]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import can
import numpy as np

from standup.config import default_path
from standup.daemon.remote.server import Services
from standup.daemon.runtime.config import DaemonConfig, LoopConfig, TelemetryConfig, ZenohConfig
from standup.daemon.runtime.loop import Spine
from standup.daemon.runtime.safety import SafetyConfig
from standup.drivers.devices import InterfaceConfig, RobotInterface
from standup.drivers.listener import CommandLog
from standup.sim_bus.nodes import NodesConfig, SimNodes
from standup.sim_bus.robot import SimRobot

CLIENT = r"""
import json, sys, time, zenoh
from standup.daemon.remote.client import call, client_config
port, rid, rounds = sys.argv[1], sys.argv[2], int(sys.argv[3])
s = zenoh.open(client_config([f"tcp/127.0.0.1:{port}"]))
call(s, rid, "status")
out = {"status": [], "arm_disarm": [], "estop": []}
for i in range(rounds):
    t = time.perf_counter(); r = call(s, rid, "status"); out["status"].append(time.perf_counter() - t)
for i in range(rounds // 2):
    for name in ("arm", "disarm"):
        t = time.perf_counter(); r = call(s, rid, name); out["arm_disarm"].append(time.perf_counter() - t)
        assert r["ok"], r
for i in range(int(sys.argv[4])):
    assert call(s, rid, "controller", {"name": "pd_hold", "hip_deg": -30.0, "knee_deg": 10.0})["ok"]
    assert call(s, rid, "arm")["ok"]
    time.sleep(0.1)
    t_send = time.monotonic()
    r = call(s, rid, "estop")
    out["estop"].append({"t_send": t_send, "tick_at_arrival": r["tick_at_arrival"]})
    time.sleep(0.1)
    for _ in range(50):
        if call(s, rid, "reset")["ok"]:
            break
        time.sleep(0.05)
print(json.dumps(out))
s.close()
"""


def make(telemetry: bool, port: int, out: Path, channel: str, every: int):
    robot = SimRobot(seed=3)
    sim = SimNodes(robot, can.Bus(interface="virtual", channel=channel), NodesConfig()).start()
    # Stale-sensor trips at 3 ticks are the product's setting; on this shared 2-core VM a stall
    # of a few ms would trip it and end the measurement, so the bench allows 50.
    cfg = DaemonConfig(robot_id=f"bench{port}", loop=LoopConfig(timing="realtime"),
                       safety=SafetyConfig(stale_ticks=50),
                       zenoh=ZenohConfig(port=port, config=str(default_path("zenoh.json5"))),
                       telemetry=TelemetryConfig(enabled=telemetry, every=every))
    cpr = robot.cfg.sensors.encoder.counts_per_rev
    iface = RobotInterface(can.Bus(interface="virtual", channel=channel),
                           InterfaceConfig(counts_per_rev=cpr, deadline=cfg.loop.sensor_deadline_us * 1e-6))
    spine = Spine(cfg, iface, cpr)
    services = Services(cfg, default_path("daemon.toml").parent, telemetry_path=out / f"bench-{port}.rrd")
    services.attach(spine)
    return spine, sim, services


def timed_hooks(spine: Spine, costs: list[float]) -> None:
    """Wrap the telemetry hook to time each call (perf_counter pair: ~0.1 us of its own)."""
    for i, hook in enumerate(spine.on_tick):
        if getattr(hook, "__self__", None).__class__.__name__ == "Telemetry":
            def timed(snap, _h=hook):
                t = time.perf_counter()
                _h(snap)
                costs.append(time.perf_counter() - t)
            spine.on_tick[i] = timed


def phase(telemetry: bool, seconds: float, out: Path, rounds: int, estops: int, every: int) -> dict:
    port = 20000 + os.getpid() % 20000 + (1 if telemetry else 0)
    channel = f"bench-remote-{os.getpid()}-{telemetry}"
    spine, sim, services = make(telemetry, port, out, channel, every)
    watch = CommandLog(can.Bus(interface="virtual", channel=channel))
    costs: list[float] = []
    timed_hooks(spine, costs)
    stop = threading.Event()
    th = threading.Thread(target=spine.run, args=(stop,), daemon=True)
    th.start()
    while not spine.ready:
        time.sleep(0.01)
    t0 = time.monotonic()
    client = None
    if rounds:
        client = subprocess.run([sys.executable, "-c", CLIENT, str(port), spine.cfg.robot_id, str(rounds), str(estops)],
                                capture_output=True, text=True, timeout=600)
        assert client.returncode == 0, client.stderr
    time.sleep(max(0.0, seconds - (time.monotonic() - t0)))
    load = os.getloadavg()
    timing = spine.clock.summary()
    lat = spine.clock.stats.lateness[:min(spine.clock.stats.n, spine.clock.stats.window)] * 1e6
    stop.set()
    th.join(10)
    tel = services.telemetry.status()["telemetry"] if services.telemetry else None
    services.close()
    watch.close()
    sim.stop()
    sim.port.close()
    spine.iface.close()
    res = {"telemetry": telemetry, "every": every, "seconds": seconds, "ticks": timing["ticks"], "overruns": timing["overruns"],
           "lateness_median_us": float(np.median(lat)), "lateness_p99_us": float(np.percentile(lat, 99)),
           "lateness_mean_us": float(np.mean(lat)), "loadavg_1m_after": load[0], "telemetry_stats": tel}
    if costs:
        c = np.asarray(costs) * 1e6
        res["hook_us"] = {"mean": float(c.mean()), "median": float(np.median(c)), "p99": float(np.percentile(c, 99)),
                          "max": float(c.max()), "calls": len(c)}
    if client is not None:
        data = json.loads(client.stdout)
        rt = {k: np.asarray(v) * 1e3 for k, v in data.items() if k != "estop"}
        res["round_trip_ms"] = {k: {"median": float(np.median(v)), "p99": float(np.percentile(v, 99)), "n": len(v)}
                                for k, v in rt.items()}
        lat_ms, ticks = [], []
        for e in data["estop"]:
            zero = next(c for c in watch.commands
                        if c.t >= e["t_send"] and not c.enable and c.k >= e["tick_at_arrival"])
            lat_ms.append((zero.t - e["t_send"]) * 1e3)
            ticks.append(zero.k - e["tick_at_arrival"])
        res["estop"] = {"n": len(lat_ms), "latency_ms_median": float(np.median(lat_ms)),
                        "latency_ms_p99": float(np.percentile(lat_ms, 99)), "latency_ms_max": float(max(lat_ms)),
                        "ticks_after_arrival_max": int(max(ticks)), "ticks_after_arrival": ticks}
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="s per phase (telemetry on, off)")
    ap.add_argument("--rounds", type=int, default=200, help="status queries; arm/disarm pairs are half")
    ap.add_argument("--estops", type=int, default=20)
    ap.add_argument("--every", type=int, default=10,
                    help="[telemetry] every: record every n-th tick (default: the config default)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        on = phase(True, args.seconds, Path(d), args.rounds, args.estops, args.every)
        off = phase(False, args.seconds, Path(d), args.rounds, args.estops, args.every)
    result = {
        "experiment": "remote", "thesis_figure": None, "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        "command": "python bench/bench_remote.py " + " ".join(sys.argv[1:]), "cpus": os.cpu_count(),
        "telemetry_on": on, "telemetry_off": off,
        "lateness_ratio_on_off": {"median": on["lateness_median_us"] / max(off["lateness_median_us"], 1e-9),
                                  "p99": on["lateness_p99_us"] / max(off["lateness_p99_us"], 1e-9),
                                  "mean": on["lateness_mean_us"] / max(off["lateness_mean_us"], 1e-9)},
        "note": "shared 2-core VM, other jobs running; both phases serve the same client "
                "commands (status, arm/disarm, e-stops); stale_ticks raised to 50 for the bench only",
    }
    out = Path(__file__).parent / "results" / ("remote.json" if args.every == 10 else f"remote_every{args.every}.json")
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps({k: v for k, v in result.items() if k not in ("telemetry_on", "telemetry_off")}, indent=2))
    for ph in (on, off):
        print(json.dumps({k: v for k, v in ph.items() if k not in ("estop",)}, indent=1))
    if "estop" in on:
        print(json.dumps(on["estop"]))


if __name__ == "__main__":
    main()
