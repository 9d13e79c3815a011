"""A listener on the bus that records what went to the motors: every TORQUE_CMD decoded,
numbered by the SYNC it answers (SYNC frames counted from the first one heard, tick 0), with
its arrival time. The tests use it to check what the motors were sent (zero torque on every
way out, e-stop latency); bench/bench_remote.py to time an e-stop from the wire."""

from __future__ import annotations

import threading
import time
from typing import NamedTuple

import can

from standup.drivers.protocol import BadFrame, FrameId, Protocol


class Command(NamedTuple):
    k: int           # ticks (SYNCs) heard before this command, from 0
    t: float         # time.monotonic() at reception, s
    hip: float       # N m
    knee: float      # N m
    enable: bool


class CommandLog:
    """Listens on `bus` (its own node's connection; closed by `close`) from a thread."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.protocol = Protocol()
        self.commands: list[Command] = []
        self.syncs = 0
        self.bad = 0
        self.misnumbered = 0      # commands whose SYNC counter is not that of the last SYNC heard
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.05)
            if msg is None:
                continue
            if msg.arbitration_id == FrameId.SYNC:
                try:
                    self.protocol.decode(msg)
                except BadFrame:       # a corrupt SYNC starts no tick, for the nodes either
                    self.bad += 1
                    continue
                self.syncs += 1
            elif msg.arbitration_id == FrameId.TORQUE_CMD:
                try:
                    c = self.protocol.decode(msg)
                except BadFrame:
                    self.bad += 1
                    continue
                k = self.syncs - 1
                if c.sync_counter != k % 256:
                    self.misnumbered += 1
                self.commands.append(Command(k, time.monotonic(), c.hip_torque, c.knee_torque, c.enable))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.bus.shutdown()
