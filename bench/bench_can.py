"""CAN bench: bus load of the 1 kHz tick, codec cost, frames/s and SYNC-to-sensor latency per backend.

Bus load is computed from config/robot.dbc: a classical CAN frame with a standard id and n data
bytes takes at most 47 + 8n + floor((34 + 8n - 1) / 4) bits with worst-case bit stuffing
(the stuff bits fall in the 34 + 8n bits from start of frame to the CRC).

Per backend, the controller (`RobotInterface`) runs lockstep ticks against the simulated nodes:
virtual with the nodes in a thread, udp_multicast with the nodes in their own process.
Latency is from SYNC sent to the tick's last sensor frame accepted.

    /work/venv/bin/python bench/bench_can.py [--ticks 2000]

Writes bench/results/can.json and prints a markdown table.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import signal
import statistics
import subprocess
import sys
import time
import timeit
from pathlib import Path

import can

from standup.drivers.bus import BusConfig, open_bus
from standup.drivers.devices import InterfaceConfig, RobotInterface
from standup.drivers.protocol import EncoderFrame, FrameId, Node, Protocol, TorqueCommand
from standup.learning.weights import write_atomic
from standup.sim_bus.nodes import NodesConfig, SimNodes
from standup.sim_bus.robot import SimRobot

BITRATE = 1_000_000
TICK_FRAMES = ("SYNC", "HIP_ENCODER", "KNEE_ENCODER", "INCLINOMETER", "TORQUE_CMD")
SIM_PROCESS = """
import sys
from standup.drivers.bus import BusConfig
from standup.sim_bus.nodes import SimConfig, run_sim
run_sim(SimConfig(), BusConfig(interface="udp_multicast", channel=sys.argv[1], port=int(sys.argv[2])))
"""


def frame_bits(n: int) -> int:
    """Worst-case bits of a classical standard-id frame with n data bytes (3-bit IFS included)."""
    return 47 + 8 * n + (34 + 8 * n - 1) // 4


def bus_load(proto: Protocol) -> dict[str, float]:
    by_name = {m.name: m for m in proto.db.messages}
    tick_bits = sum(frame_bits(by_name[n].length) for n in TICK_FRAMES)
    periodic = sum(frame_bits(m.length) / (m.cycle_time / 1000.0)
                   for m in proto.db.messages if m.name not in TICK_FRAMES and m.cycle_time)
    return {"tick_bits": tick_bits,
            "tick_load": tick_bits * 1000.0 / BITRATE,
            "all_load": (tick_bits * 1000.0 + periodic) / BITRATE,
            "tick_load_if_8_byte_frames": 5 * frame_bits(8) * 1000.0 / BITRATE}


def codec_costs(proto: Protocol) -> dict[str, float]:
    """us per call, best of 5."""
    enc = EncoderFrame(Node.HIP_ENCODER, 1234, 5, 1)
    msg = proto.encode(enc)
    data = bytes(msg.data)
    cmd = TorqueCommand(1.2, -3.4, True, 5, 1)
    m = proto.codecs[FrameId.HIP_ENCODER].message
    values = m.decode(data, decode_choices=False)
    n = 20000

    def best(fn) -> float:
        return min(timeit.repeat(fn, number=n, repeat=5)) / n * 1e6

    return {"encode_command_us": best(lambda: proto.encode(cmd)),
            "decode_encoder_us": best(lambda: proto.decode_data(FrameId.HIP_ENCODER, data)),
            "cantools_encode_us": best(lambda: m.encode(values, strict=False)),
            "cantools_decode_us": best(lambda: m.decode(data, decode_choices=False))}


def measure(ri: RobotInterface, ticks: int) -> dict[str, float]:
    for _ in range(50):                 # warm-up, and wait for the far end
        ri.tick()
        ri.send_command(0.0, 0.0, True)
    before = ri.stats()
    lat = []
    t0 = time.perf_counter()
    for _ in range(ticks):
        r = ri.tick()
        ri.send_command(0.0, 0.0, True)
        if r.complete:
            lat.append(r.latency)
    wall = time.perf_counter() - t0
    after = ri.stats()
    frames = sum(getattr(after, d).received - getattr(before, d).received
                 for d in ("hip_encoder", "knee_encoder", "inclinometer", "motor_driver",
                           "heartbeats")) + 2 * ticks          # + SYNC and command sent
    lat.sort()
    return {"ticks": ticks, "ticks_per_s": ticks / wall, "frames_per_s": frames / wall,
            "incomplete_ticks": after.incomplete_ticks - before.incomplete_ticks,
            "latency_median_us": statistics.median(lat) * 1e6,
            "latency_p99_us": lat[int(0.99 * (len(lat) - 1))] * 1e6}


def bench_virtual(ticks: int) -> dict[str, float]:
    cfg = BusConfig(interface="virtual", channel="bench")
    robot = SimRobot()
    nodes = SimNodes(robot, open_bus(cfg), NodesConfig()).start()
    ri = RobotInterface(open_bus(cfg), InterfaceConfig(
        counts_per_rev=robot.cfg.sensors.encoder.counts_per_rev, deadline=0.05))
    try:
        return measure(ri, ticks)
    finally:
        nodes.stop()
        nodes.port.close()
        ri.close()


def bench_udp(ticks: int) -> dict[str, float]:
    group, port = "239.74.200.1", 40000 + os.getpid() % 20000
    proc = subprocess.Popen([sys.executable, "-c", SIM_PROCESS, group, str(port)])
    ri = RobotInterface(open_bus(BusConfig(interface="udp_multicast", channel=group, port=port)),
                        InterfaceConfig(counts_per_rev=SimRobot().cfg.sensors.encoder.counts_per_rev,
                                        deadline=0.05))
    try:
        end = time.monotonic() + 30
        while not ri.tick().complete:
            if time.monotonic() > end:
                raise RuntimeError("simulated robot process did not answer")
        return measure(ri, ticks)
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(10)
        ri.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=2000)
    args = ap.parse_args()
    proto = Protocol()
    load = bus_load(proto)
    codec = codec_costs(proto)
    backends = {"virtual": bench_virtual(args.ticks), "udp_multicast": bench_udp(args.ticks)}
    try:
        can.Bus(interface="socketcan", channel="vcan0").shutdown()
        backends["socketcan"] = {"skipped": "vcan0 present but not benchmarked"}
    except (OSError, can.CanError) as e:
        backends["socketcan"] = {"skipped": f"no kernel CAN: {e}"}
    result = {
        "experiment": "can_bus",
        "figures": {"bus_load": load, "codec": codec, "backends": backends,
                    "target": {"tick_load_below": 0.60}},
        "date": datetime.date.today().isoformat(),
        "command": "python bench/bench_can.py --ticks " + str(args.ticks),
    }
    write_atomic(Path(__file__).parent / "results" / "can.json", json.dumps(result, indent=2).encode())

    print("| figure | value |\n|---|---|")
    print(f"| 1 kHz tick (SYNC, 2 encoders, inclinometer, command), worst-case stuffing | "
          f"{load['tick_bits']} bit/tick = {100 * load['tick_load']:.1f} % of 1 Mbit/s (target < 60 %) |")
    print(f"| with driver status (100 Hz) and heartbeats (1 Hz) | {100 * load['all_load']:.1f} % |")
    print(f"| same tick with 8-byte frames | {100 * load['tick_load_if_8_byte_frames']:.1f} % |")
    print(f"| encode TORQUE_CMD / decode HIP_ENCODER (checks included) | "
          f"{codec['encode_command_us']:.1f} / {codec['decode_encoder_us']:.1f} us |")
    print(f"| cantools encode / decode, same frame, no checks | "
          f"{codec['cantools_encode_us']:.1f} / {codec['cantools_decode_us']:.1f} us |")
    print("\n| backend | ticks/s (lockstep) | frames/s | SYNC-to-last-sensor median | p99 | incomplete ticks |")
    print("|---|---|---|---|---|---|")
    for name, b in backends.items():
        if "skipped" in b:
            print(f"| {name} | skipped: {b['skipped']} | | | | |")
        else:
            print(f"| {name} | {b['ticks_per_s']:.0f} | {b['frames_per_s']:.0f} | "
                  f"{b['latency_median_us']:.0f} us | {b['latency_p99_us']:.0f} us | "
                  f"{b['incomplete_ticks']} of {b['ticks']} |")


if __name__ == "__main__":
    main()
