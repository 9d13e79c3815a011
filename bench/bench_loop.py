"""Loop bench: the daemon's real-time timing, lockstep throughput, and the velocity estimate.

1. Real time (1 kHz absolute deadlines, sleep then spin), PD hold, the daemon's own code path
   (`run_daemon`: gc.freeze, real-time settings from config) against the simulated robot
   (a) in its own process (`standup sim`, lockstep nodes following SYNC) over udp_multicast,
   (b) in a thread of this process on a virtual bus, (c) on the loop's own thread (`standup
   run`; `--only-realtime services`: with Zenoh and Rerun attached as well). Period lateness (wake-up after the
   deadline) median / p99 / p99.9 / max, overruns (ticks skipped), and SYNC-to-command time
   (the spine's cycle: SYNC out, sensor frames in, estimate, controller, safety, command out).
   The stats are reset once the robot answers, so start-up is not in them.
2. Lockstep ticks per second through the whole bus path, in one process (virtual bus, sim
   thread) and across processes (udp_multicast), as a multiple of real time.
3. Joint-velocity estimate against ground truth during a stand-up-like motion (the demo's
   posture sequence, PostureSequence closed loop through the default estimator): the same
   encoder counts fed to DirtyDerivative at several cut-offs and to a plain backward
   difference; RMS error, and delay = the lag maximising the cross-correlation with the true
   rate (parabolic interpolation between ticks).

    /work/venv/bin/python bench/bench_loop.py [--seconds 60] [--lockstep-seconds 10]

Writes bench/results/loop.json and prints a markdown table. The machine is shared: the load
average before and after each run is recorded with it.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import can
import numpy as np

from standup.config import default_path
from standup.daemon.controllers.base import DEFAULT_SEQUENCE_DEG, PostureSequence
from standup.daemon.runtime import service as dmain
from standup.daemon.runtime.clock import RealTimeClock, TimingStats
from standup.daemon.runtime.config import ControllerConfig
from standup.drivers.bus import BusConfig, open_bus
from standup.drivers.estimator import DirtyDerivative, StateEstimator
from standup.learning.weights import write_atomic
from standup.sim_bus.nodes import NodesConfig, SimNodes
from standup.sim_bus.robot import SimRobot

HOLD = ControllerConfig(initial="pd_hold", hold_hip_deg=-60.0, hold_knee_deg=20.0, arm_on_start=True)
EXE = Path(sys.executable).with_name("standup")
STANDUP = [str(EXE)] if EXE.exists() else [sys.executable, "-m", "standup.daemon.cli"]
TARGETS = {"lateness_median_us": 20.0, "lateness_p99_us": 150.0, "cycle_p99_us": 300.0,
           "lockstep_one_process_x": 4.0, "lockstep_processes_x": 2.0}


def load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def busy_processes() -> list[str]:
    """Other processes using CPU right now (ps's lifetime %CPU > 5), for the record."""
    try:
        out = subprocess.run(["ps", "-eo", "pcpu,comm", "--sort=-pcpu"], capture_output=True,
                             text=True, timeout=5).stdout.splitlines()[1:]
    except (OSError, subprocess.SubprocessError):
        return []
    return [" ".join(line.split()) for line in out if line.split() and float(line.split()[0]) > 5.0][:8]


class SimProcess:
    """`standup sim` on a fresh udp_multicast group and port, with its own sim.toml."""

    def __init__(self) -> None:
        self.dir = Path(tempfile.mkdtemp(prefix="standup-bench-"))
        self.group = f"239.74.201.{os.getpid() % 250 + 1}"
        self.port = 30000 + (os.getpid() * 7 + int(time.time())) % 20000
        for name in ("sim.toml", "robot.toml", "robot.urdf"):
            shutil.copy(default_path(name), self.dir / name)
        text = (self.dir / "sim.toml").read_text()
        text = (text.replace('interface = "virtual"', 'interface = "udp_multicast"')
                .replace('channel = "standup"', f'channel = "{self.group}"')
                .replace("port = 43113", f"port = {self.port}"))
        if SIM_FIFO is not None:
            text = text.replace("sched_fifo_priority = 10", f"sched_fifo_priority = {SIM_FIFO}")
        (self.dir / "sim.toml").write_text(text)
        self.proc = subprocess.Popen([*STANDUP, "sim", "--config", str(self.dir / "sim.toml"), "--json"],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     start_new_session=True)
        line = self.proc.stdout.readline()
        if "serving" not in line:
            raise RuntimeError(f"standup sim did not start: {line}{self.proc.stderr.read()}")

    @property
    def bus(self) -> BusConfig:
        return BusConfig(interface="udp_multicast", channel=self.group, port=self.port)

    def close(self) -> dict:
        self.proc.send_signal(signal.SIGTERM)
        out, err = self.proc.communicate(timeout=20)
        shutil.rmtree(self.dir, ignore_errors=True)
        try:
            return json.loads(out.strip().splitlines()[-1])
        except (ValueError, IndexError):
            return {"error": err[-500:]}


def sensor_latency(latency: list[float]) -> dict:
    """SYNC-to-last-sensor-frame median and p99 (us) of the ticks whose frames all came."""
    lat = np.asarray(latency, dtype=float)
    lat = lat[np.isfinite(lat)]
    if not lat.size:
        return {"sensor_latency_median_us": None, "sensor_latency_p99_us": None}
    return {"sensor_latency_median_us": float(np.median(lat)) * 1e6,
            "sensor_latency_p99_us": float(np.percentile(lat, 99)) * 1e6}


def run_spine(bus: BusConfig, timing: str, seconds: float, local=None, services: bool = False) -> dict:
    """The daemon (`run_daemon`, as `standup daemon` runs it) for `seconds` after the robot
    answers; the timing stats of those seconds only. services: with the Zenoh remote (on a
    free loopback port, publishing state at 100 Hz) and the Rerun recording (to a temporary
    directory) attached, as `standup run` has them."""
    prep = dmain.prepare(None, bus=bus, timing=timing)
    # stale_ticks at its maximum: a VM stall must not trip FAULT and take the PD controller
    # out of the measured path (missing frames are counted and reported instead).
    prep.cfg = dataclasses.replace(prep.cfg, controller=HOLD,
                                   safety=dataclasses.replace(prep.cfg.safety, stale_ticks=1000))
    prep.cfg = overrides(prep.cfg)
    stop = threading.Event()
    box: dict = {}

    def watch(spine) -> None:
        box["spine"] = spine

        def wait_ready() -> None:
            while not spine.ready and not stop.is_set():
                time.sleep(0.01)

            def reset() -> None:            # on the control thread, between two ticks
                spine.clock.stats = TimingStats(window=int(seconds / spine.clock.dt) + 1000)
                box["bus0"] = spine.iface.stats().as_dict()
                box["t0"] = time.perf_counter()
                box["cpu0"] = time.process_time()
                lat = box["latency"] = []        # SYNC sent to the tick's last sensor frame, s (NaN: missing)
                spine.on_tick.append(lambda snap: lat.append(snap.readings.latency))
            spine.submit(reset).result(timeout=30)
            box["load0"] = load()
            box["tel0"] = telemetry_cpu(attached)
            stop.wait(seconds)
            box["tel1"] = telemetry_cpu(attached)
            stop.set()
        threading.Thread(target=wait_ready, daemon=True).start()

    attached = None
    tmp = None
    if services:
        from standup.daemon.remote.server import Services
        tmp = Path(tempfile.mkdtemp(prefix="standup-bench-rrd-"))
        tel = dataclasses.replace(prep.cfg.telemetry, dir=str(tmp))
        if TELEMETRY_EVERY is not None:
            tel = dataclasses.replace(tel, every=TELEMETRY_EVERY)
        prep.cfg = dataclasses.replace(prep.cfg, zenoh=dataclasses.replace(prep.cfg.zenoh, port=free_port()),
                                       telemetry=tel)
        attached = Services(prep.cfg, prep.path.parent)

    def ready(spine) -> None:
        if attached is not None:
            attached.attach(spine)
        watch(spine)

    t_wall = time.monotonic()
    try:
        code = dmain.run_daemon(prep, stop=stop, spine_ready=ready, local=local)
    finally:
        if attached is not None:
            attached.close()
            shutil.rmtree(tmp, ignore_errors=True)
    spine = box["spine"]
    if "t0" not in box:
        raise RuntimeError(f"the robot never answered (exit code {code})")
    wall = time.perf_counter() - box["t0"]
    cpu = time.process_time() - box["cpu0"]
    st = spine.clock.stats
    out = spine.clock.summary()
    margin = getattr(spine.clock, "margin", None)
    out.update(cpu_percent=100.0 * cpu / wall,
               spin_range_us=[margin.low * 1e6, margin.high * 1e6] if margin else [0.0, 0.0])
    bus1 = spine.iface.stats().as_dict()
    incomplete = bus1["incomplete_ticks"] - box["bus0"]["incomplete_ticks"]
    out.update(exit_code=code, wall_s=wall, ticks_per_s=st.n / wall, realtime_x=st.n * spine.clock.dt / wall,
               state=spine.sm.state.value, fault=spine.sm.fault_reason,
               incomplete_ticks=incomplete, incomplete_percent=100.0 * incomplete / max(st.n, 1),
               **sensor_latency(box["latency"]),
               load_before=box["load0"], load_after=load(), startup_s=box["t0"] and (time.monotonic() - t_wall - wall))
    if attached is not None:
        (th0, wr0), (th1, wr1) = box["tel0"], box["tel1"]
        out.update(telemetry_every=attached.cfg.telemetry.every,
                   telemetry_thread_cpu_percent=100.0 * (th1 - th0) / wall,
                   telemetry_writer_cpu_percent=None if wr0 is None else 100.0 * (wr1 - wr0) / wall)
    return out


def telemetry_cpu(services) -> tuple[float, float | None] | None:
    """CPU seconds so far of the telemetry thread (it runs in this process, under the loop's
    interpreter lock) and of the Rerun writer process, where there is one (None otherwise)."""
    if services is None or services.telemetry is None:
        return None
    tel = services.telemetry
    thread = time.clock_gettime(time.pthread_getcpuclockid(tel._thread.ident))
    writer = getattr(tel, "writer", None)
    if writer is None:
        return thread, None
    with open(f"/proc/{writer.proc.pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return thread, (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run_thread_sim(timing: str, seconds: float) -> dict:
    bus = BusConfig(interface="virtual", channel=f"bench-loop-{os.getpid()}-{timing}")
    robot = SimRobot(seed=0)
    nodes = SimNodes(robot, can.Bus(interface="virtual", channel=bus.channel), NodesConfig()).start()
    try:
        return run_spine(bus, timing, seconds)
    finally:
        nodes.stop()
        nodes.port.close()


def run_same_thread_sim(timing: str, seconds: float) -> dict:
    """As `standup run`: the simulated robot answers each SYNC on the control thread."""
    bus = BusConfig(interface="loopback", channel=f"bench-loop-st-{os.getpid()}-{timing}")
    nodes = SimNodes(SimRobot(seed=0), open_bus(bus), NodesConfig())
    try:
        return run_spine(bus, timing, seconds, local=nodes)
    finally:
        nodes.port.close()


def run_same_thread_services_sim(timing: str, seconds: float) -> dict:
    """`standup run` as it is: the robot on the control thread, Zenoh and Rerun attached."""
    bus = BusConfig(interface="loopback", channel=f"bench-loop-sts-{os.getpid()}-{timing}")
    nodes = SimNodes(SimRobot(seed=0), open_bus(bus), NodesConfig())
    try:
        return run_spine(bus, timing, seconds, local=nodes, services=True)
    finally:
        nodes.port.close()


def overrides(cfg):
    """The command line's --spin-us / --spin-max-us / --sched-fifo / --cpu on a daemon config."""
    if SPIN is not None:
        cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, spin_us=SPIN[0], spin_max_us=SPIN[1]))
        cfg.loop.validate()
    if REALTIME_SETTINGS:
        cfg = dataclasses.replace(cfg, realtime=dataclasses.replace(cfg.realtime, **REALTIME_SETTINGS))
    return cfg


def run_clock_floor(timing: str, seconds: float) -> dict:
    """The host's floor: the daemon's clock and real-time settings with no robot and no bus, a
    tick that only busy-waits the same-thread loop's median tick (200 us) on the same thread,
    so whatever lateness is left is the machine's, not the loop's."""
    cfg = overrides(dmain.prepare(None, timing="realtime").cfg)
    dmain.apply_realtime(cfg)      # this bench process's main thread, as the daemon's
    clock = RealTimeClock(cfg.loop.dt, cfg.loop.spin_us * 1e-6, cfg.loop.spin_max_us * 1e-6)
    clock.stats = TimingStats(window=int(seconds / cfg.loop.dt) + 1000)
    load0, t0, cpu0 = load(), time.perf_counter(), time.process_time()
    clock.start()
    while time.perf_counter() - t0 < seconds:
        end = time.perf_counter() + 200e-6
        while time.perf_counter() < end:
            pass
        clock.wait(0.0)
    wall = time.perf_counter() - t0
    out = clock.summary()
    out.update(wall_s=wall, cpu_percent=100.0 * (time.process_time() - cpu0) / wall,
               spin_range_us=[clock.margin.low * 1e6, clock.margin.high * 1e6], incomplete_ticks=0,
               load_before=load0, load_after=load())
    out.update({f"cycle_{k}_us": None for k in ("median", "p99", "p999", "max")})     # no bus, no cycle
    return out


def free_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_process_sim(timing: str, seconds: float) -> dict:
    sim = SimProcess()
    try:
        out = run_spine(sim.bus, timing, seconds)
    finally:
        sim_stats = sim.close()
    out["sim"] = {k: sim_stats.get(k) for k in ("syncs", "steps", "commands_accepted", "watchdog_trips")}
    return out


# ------------------------------------------------------------------------------ velocity

def record_motion(seconds: float, cutoff_hz: float = 40.0, seed: int = 0) -> dict[str, np.ndarray]:
    """The demo's posture sequence, closed loop through the estimator at `cutoff_hz`: per tick,
    the encoder counts sampled and the true joint rates at that instant."""
    robot = SimRobot(seed=seed)
    cpr = robot.cfg.sensors.encoder.counts_per_rev
    est = StateEstimator(robot.dt, cpr, cutoff_hz)
    ctrl = PostureSequence([(math.radians(h), math.radians(k)) for h, k in DEFAULT_SEQUENCE_DEG])
    n = int(round(seconds / robot.dt))
    counts = np.zeros((n, 2), dtype=np.int64)
    true = np.zeros((n, 2))
    started = False
    for k in range(n):
        s = robot.sample_sensors()
        t = robot.truth()
        counts[k] = (s.hip_counts, s.knee_counts)
        true[k] = (t.hip_rate, t.knee_rate)
        e = est.update(k, s.hip_counts, s.knee_counts, s.pitch, s.pitch_rate)
        if e.valid and not started:
            ctrl.start(e, k * robot.dt)
            started = True
        tau = ctrl.compute(e, k * robot.dt) if e.valid else (0.0, 0.0)
        robot.step(*tau)
    return {"counts": counts, "true": true, "dt": np.array(robot.dt), "cpr": np.array(cpr)}


def backward_difference(angles: np.ndarray, dt: float) -> np.ndarray:
    out = np.zeros_like(angles)
    out[1:] = np.diff(angles) / dt
    return out


def delay_ms(est: np.ndarray, true: np.ndarray, dt: float, max_lag: int = 60) -> float:
    """The lag (ms) at which est best matches true delayed, i.e. maximising
    sum_k est[k] true[k - lag] over -max_lag..max_lag ticks; parabolic interpolation around
    the best integer lag gives fractions of a tick."""
    n = len(true)
    lags = np.arange(-max_lag, max_lag + 1)
    c = np.array([np.dot(est[lag:], true[: n - lag]) if lag >= 0 else np.dot(est[: n + lag], true[-lag:])
                  for lag in lags])
    i = int(np.argmax(c))
    frac = 0.0
    if 0 < i < len(lags) - 1:
        y0, y1, y2 = c[i - 1], c[i], c[i + 1]
        den = y0 - 2 * y1 + y2
        frac = 0.5 * (y0 - y2) / den if den != 0 else 0.0
    return (lags[i] + frac) * dt * 1e3


def velocity_bench(seconds: float, cutoffs=(20.0, 40.0, 80.0, 160.0)) -> dict:
    rec = record_motion(seconds)
    dt, cpr = float(rec["dt"]), int(rec["cpr"])
    angles = rec["counts"] * (2 * math.pi / cpr)
    true = rec["true"]
    skip = 20                                     # the filters' start-up
    results = {}
    filters = {"backward difference": None, **{f"dirty derivative {c:g} Hz": c for c in cutoffs}}
    for name, fc in filters.items():
        est = np.zeros_like(angles)
        for j in range(2):
            if fc is None:
                est[:, j] = backward_difference(angles[:, j], dt)
            else:
                d = DirtyDerivative(dt, fc)
                est[:, j] = [d.update(k, a) for k, a in enumerate(angles[:, j])]
        err = np.degrees(est[skip:] - true[skip:])
        row = {"cutoff_hz": fc}
        for j, joint in enumerate(("hip", "knee")):
            lag = delay_ms(est[skip:, j], true[skip:, j], dt)
            shift = max(0, int(round(lag / 1e3 / dt)))
            e_al = np.degrees(est[skip + shift:, j] - true[skip:len(true) - shift, j])
            row[joint] = {"rms_deg_s": float(np.sqrt(np.mean(err[:, j] ** 2))),
                          "max_abs_deg_s": float(np.max(np.abs(err[:, j]))),
                          "delay_ms": lag,
                          "rms_after_delay_deg_s": float(np.sqrt(np.mean(e_al ** 2))),
                          # the low-pass's group delay at low frequency, 1 / (2 pi f_c); the
                          # backward difference itself adds none here: the physics' semi-implicit
                          # Euler makes (q_k - q_k-1) / dt exactly v_k, so only quantisation is left
                          "lowpass_delay_ms": 1e3 / (2 * math.pi * fc) if fc else 0.0}
        results[name] = row
    peak = np.degrees(np.max(np.abs(true), axis=0))
    rms_true = np.degrees(np.sqrt(np.mean(true ** 2, axis=0)))
    return {"seconds": seconds, "sequence_deg": [list(s) for s in DEFAULT_SEQUENCE_DEG],
            "closed_loop_cutoff_hz": 40.0, "quantum_deg": 360.0 / cpr,
            "backward_difference_step_deg_s": 360.0 / cpr / dt,
            "true_peak_deg_s": {"hip": float(peak[0]), "knee": float(peak[1])},
            "true_rms_deg_s": {"hip": float(rms_true[0]), "knee": float(rms_true[1])},
            "filters": results}


# ------------------------------------------------------------------------------ main

def write(result: dict, name: str = "loop") -> Path:
    out = Path(__file__).parent / "results" / f"{name}.json"
    write_atomic(out, json.dumps(result, indent=2).encode())
    return out


def us(x: float | None) -> str:
    return "-" if x is None else f"{x:.0f}"


def table(fig: dict) -> str:
    lines = ["| real time, 1 kHz, PD hold | sim | lateness median / p99 / p99.9 / max | overruns | "
             "SYNC-to-command median / p99 | SYNC to last sensor frame median / p99 | incomplete ticks | "
             "spin margin (range) | process CPU | load before / after |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in fig["realtime"].items():
        lines.append(f"| {r['ticks']:.0f} ticks ({r['wall_s']:.0f} s) | {name} | "
                     f"{r['lateness_median_us']:.1f} / {r['lateness_p99_us']:.0f} / {r['lateness_p999_us']:.0f} / "
                     f"{r['lateness_max_us'] / 1e3:.1f} ms | {r['overruns']:.0f} | "
                     f"{us(r['cycle_median_us'])} / {us(r['cycle_p99_us'])} us | "
                     f"{us(r.get('sensor_latency_median_us'))} / {us(r.get('sensor_latency_p99_us'))} us | "
                     f"{r['incomplete_ticks']} ({r.get('incomplete_percent', float('nan')):.2f} %) | "
                     f"{r['spin_us']:.0f} us ({r['spin_range_us'][0]:.0f}-{r['spin_range_us'][1]:.0f}) | "
                     f"{r['cpu_percent']:.0f} % | {r['load_before'][0]} / {r['load_after'][0]} |")
    lines.append(f"\ntargets: lateness median < {TARGETS['lateness_median_us']:.0f} us, p99 < "
                 f"{TARGETS['lateness_p99_us']:.0f} us; SYNC-to-command p99 < {TARGETS['cycle_p99_us']:.0f} us\n")
    for r in fig["realtime"].values():
        if "telemetry_thread_cpu_percent" in r:
            writer = r["telemetry_writer_cpu_percent"]
            lines.append(f"telemetry (every {r['telemetry_every']}): telemetry thread {r['telemetry_thread_cpu_percent']:.1f} % "
                         "of a core under the loop's interpreter lock; writer process "
                         + ("none (in the thread)" if writer is None else f"{writer:.1f} %") + "\n")
    if "lockstep" not in fig:
        return "\n".join(lines)
    lines += ["| lockstep, whole bus path | ticks/s | x real time | target | SYNC-to-command median / p99 |",
              "|---|---|---|---|---|"]
    for name, r in fig["lockstep"].items():
        tgt = TARGETS["lockstep_one_process_x" if "one process" in name else "lockstep_processes_x"]
        lines.append(f"| {name} | {r['ticks_per_s']:.0f} | {r['realtime_x']:.2f}x | >= {tgt:g}x | "
                     f"{r['cycle_median_us']:.0f} / {r['cycle_p99_us']:.0f} us |")
    v = fig["velocity"]
    lines += [f"\nvelocity estimate, {v['seconds']:g} s of the demo's posture sequence "
              f"(true peak hip {v['true_peak_deg_s']['hip']:.0f}, knee {v['true_peak_deg_s']['knee']:.0f} deg/s; "
              f"encoder quantum {v['quantum_deg']:.4f} deg = {v['backward_difference_step_deg_s']:.1f} deg/s "
              "per tick of backward difference)\n",
              "| estimator | hip RMS err | hip delay | hip RMS err, delay removed | knee RMS err | knee delay | "
              "knee RMS err, delay removed | max abs err hip / knee |",
              "|---|---|---|---|---|---|---|---|"]
    for name, r in v["filters"].items():
        h, k = r["hip"], r["knee"]
        lines.append(f"| {name} | {h['rms_deg_s']:.1f} deg/s | {h['delay_ms']:.1f} ms | "
                     f"{h['rms_after_delay_deg_s']:.1f} deg/s | {k['rms_deg_s']:.1f} deg/s | "
                     f"{k['delay_ms']:.1f} ms | {k['rms_after_delay_deg_s']:.1f} deg/s | "
                     f"{h['max_abs_deg_s']:.0f} / {k['max_abs_deg_s']:.0f} deg/s |")
    return "\n".join(lines)


SPIN: tuple[float, float] | None = None     # --spin-us / --spin-max-us: [loop] spin_us, spin_max_us
REALTIME_SETTINGS: dict = {}                # --sched-fifo / --cpu: [realtime] for this run
SIM_FIFO: int | None = None                 # --sim-fifo: sim.toml [realtime] sched_fifo_priority
TELEMETRY_EVERY: int | None = None          # --telemetry-every: [telemetry] every, services run


REALTIME = {"process": ("process (udp_multicast, standup sim)", run_process_sim),
            "thread": ("thread (virtual bus)", run_thread_sim),
            "same-thread": ("same thread (standup run, loopback bus)", run_same_thread_sim),
            "services": ("same thread, Zenoh and Rerun attached (standup run)", run_same_thread_services_sim),
            "floor": ("none: the clock alone, a 200-us busy tick (the host's floor)", run_clock_floor)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="each real-time run (default 60)")
    ap.add_argument("--lockstep-seconds", type=float, default=10.0, help="each lockstep run (default 10)")
    ap.add_argument("--motion-seconds", type=float, default=7.5, help="velocity bench motion (default 7.5)")
    ap.add_argument("--skip-realtime", action="store_true", help="only the lockstep and velocity parts")
    ap.add_argument("--only-realtime", choices=sorted(REALTIME),
                    help="only this real-time run, written to bench/results/loop_<name>.json")
    ap.add_argument("--spin-us", type=float, help="override daemon.toml's [loop] spin_us (alone: a fixed "
                    "margin, spin_max_us the same)")
    ap.add_argument("--spin-max-us", type=float, help="override daemon.toml's [loop] spin_max_us")
    ap.add_argument("--sched-fifo", type=int, help="[realtime] sched_fifo_priority for the loop (needs privileges)")
    ap.add_argument("--cpu", type=int, help="[realtime] cpu_affinity: run the loop on this CPU")
    ap.add_argument("--telemetry-every", type=int, help="[telemetry] every for the services run (1: all 1 kHz ticks)")
    ap.add_argument("--sim-fifo", type=int, help="`standup sim`'s [realtime] sched_fifo_priority (default sim.toml's; 0: off)")
    args = ap.parse_args()
    global SPIN, TELEMETRY_EVERY, SIM_FIFO
    SIM_FIFO = args.sim_fifo
    TELEMETRY_EVERY = args.telemetry_every
    if args.sched_fifo is not None:
        REALTIME_SETTINGS["sched_fifo_priority"] = args.sched_fifo
    if args.cpu is not None:
        REALTIME_SETTINGS["cpu_affinity"] = [args.cpu]
    if args.spin_us is not None or args.spin_max_us is not None:
        loop = dmain.prepare(None).cfg.loop
        low = args.spin_us if args.spin_us is not None else loop.spin_us
        SPIN = (low, args.spin_max_us if args.spin_max_us is not None else low)
    import logging
    logging.basicConfig(level=logging.WARNING)
    fig: dict = {"machine": {"cpus": os.cpu_count(), "load_start": load(), "busy_processes": busy_processes(),
                             "python": sys.version.split()[0]}}
    if args.only_realtime:
        label, run = REALTIME[args.only_realtime]
        fig["realtime"] = {label: run("realtime", args.seconds)}
        fig["machine"]["load_end"] = load()
        fig["targets"] = TARGETS
        out = write({"experiment": "daemon_loop_realtime", "figures": fig, "runs": 1,
                     "date": datetime.date.today().isoformat(),
                     "command": " ".join(["python", "bench/bench_loop.py", *sys.argv[1:]])},
                    "loop_" + args.only_realtime.replace("-", "_"))
        print(table(fig))
        print(f"\nload {fig['machine']['load_start']} -> {fig['machine']['load_end']}; written: {out}")
        return
    fig["velocity"] = velocity_bench(args.motion_seconds)
    fig["lockstep"] = {"one process, same thread (standup run, loopback bus)":
                       run_same_thread_sim("lockstep", args.lockstep_seconds),
                       "one process (virtual bus, sim thread)": run_thread_sim("lockstep", args.lockstep_seconds),
                       "two processes (udp_multicast, standup sim)": run_process_sim("lockstep", args.lockstep_seconds)}
    fig["realtime"] = {}
    if not args.skip_realtime:
        fig["realtime"]["process (udp_multicast, standup sim)"] = run_process_sim("realtime", args.seconds)
        fig["realtime"]["thread (virtual bus)"] = run_thread_sim("realtime", args.seconds)
        fig["realtime"]["same thread (standup run, loopback bus)"] = run_same_thread_sim("realtime", args.seconds)
    fig["machine"]["load_end"] = load()
    fig["targets"] = TARGETS
    cmd = " ".join(["python", "bench/bench_loop.py", *sys.argv[1:]])
    result = {"experiment": "daemon_loop", "thesis_figure": None,
              "note": "thesis: servo 1 ms, learning 10 ms (sec. 3.4); no timing figures to compare",
              "figures": fig, "runs": 1, "date": datetime.date.today().isoformat(), "command": cmd}
    out = write(result)
    print(table(fig))
    print(f"\nmachine: {fig['machine']['cpus']} CPUs, load average (1/5/15 min) at start "
          f"{fig['machine']['load_start']}, at end {fig['machine']['load_end']}; busy: "
          f"{', '.join(fig['machine']['busy_processes']) or '-'}\nwritten: {out}")


if __name__ == "__main__":
    main()
