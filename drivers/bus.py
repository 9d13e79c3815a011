"""Opening a python-can bus from config, and a port that hides a bus's own frames.

python-can's `BusABC` is the one seam: `virtual` (one process), `udp_multicast` (processes on
one machine), `socketcan` (Linux kernel CAN: vcan0, can0) or any other python-can interface.
`BusConfig` names the choice; `open_bus` opens it with errors that name the config key.
`udp_multicast` delivers every frame a bus sends back to that bus, so `BusPort` drops received
frames whose id is one this side sends (on a real CAN bus no other node may send those ids).
"""

from __future__ import annotations

import dataclasses
import ipaddress
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from standup.config.loader import bounded, from_dict


class BusError(RuntimeError):
    """The bus could not be opened or used; the message names the interface and channel."""


@dataclass(frozen=True)
class BusConfig:
    """Which CAN bus to open. Keys as in the `[bus]` table of a config file.

    interface: a python-can interface name (`virtual`, `udp_multicast`, `socketcan`, ...), or
        `loopback` (in-process, drivers/loopback.py: `virtual` without the per-frame deep copy).
    channel: the interface's channel: any name for `virtual`, a multicast group address for
        `udp_multicast` (e.g. "239.74.163.2"), a device for `socketcan` ("vcan0", "can0").
    bitrate: bit/s, 1 Mbit/s for this robot; passed to interfaces that set it (socketcan takes
        it from `ip link` instead).
    port: UDP port, `udp_multicast` only.
    receive_own_messages: ask the interface to echo sent frames (not supported by udp_multicast,
        which always does).
    options: further keyword arguments for the python-can interface, as strings.
    """

    interface: str = "virtual"
    channel: str = "standup"
    bitrate: int = bounded(10_000, 1_000_000, default=1_000_000)
    port: int = bounded(1, 65535, default=43113)
    receive_own_messages: bool = False
    options: dict[str, str] = field(default_factory=dict)

    def validate(self) -> None:
        """Raise ValueError naming the key of the first bad value."""
        if self.interface not in can.VALID_INTERFACES and self.interface != "loopback":
            raise ValueError(f"interface: {self.interface!r} is not a python-can interface "
                             f"(known: loopback, {', '.join(sorted(can.VALID_INTERFACES))})")
        if not self.channel:
            raise ValueError("channel: must not be empty")
        if self.interface == "udp_multicast":
            try:
                group = ipaddress.ip_address(self.channel)
            except ValueError:
                raise ValueError(f"channel: {self.channel!r} is not an IP address "
                                 "(udp_multicast wants a multicast group)") from None
            if not group.is_multicast:
                raise ValueError(f"channel: {self.channel!r} is not a multicast address "
                                 "(224.0.0.0/4 or ff00::/8)")
            if self.receive_own_messages:
                raise ValueError("receive_own_messages: udp_multicast always receives its own "
                                 "frames and refuses this option; set it false")
        if not 10_000 <= self.bitrate <= 1_000_000:
            raise ValueError(f"bitrate: {self.bitrate} is out of range (10000..1000000 bit/s)")
        if not 1 <= self.port <= 65535:
            raise ValueError(f"port: {self.port} is out of range (1..65535)")
        reserved = {"interface", "channel", "bitrate", "port", "receive_own_messages"}
        clash = reserved & set(self.options)
        if clash:
            raise ValueError(f"options: {', '.join(sorted(clash))} must be given as keys of their own")


    def override(self, interface: str | None = None, channel: str | None = None,
                 port: int | None = None) -> BusConfig:
        """This config with the command line's --interface, --channel and --port in place of
        its own (None: keep), validated; the ValueError names the flag at fault."""
        if interface is None and channel is None and port is None:
            return self
        bus = dataclasses.replace(self, interface=interface or self.interface, channel=channel or self.channel,
                                  port=self.port if port is None else port)
        if port is not None and bus.interface != "udp_multicast":
            raise ValueError(f"--port: only udp_multicast has a port (the interface is {bus.interface})")
        try:
            bus.validate()
        except ValueError as e:
            flags = {"interface": interface, "channel": channel, "port": port}
            key = str(e).split(":", 1)[0]
            raise ValueError(f"--{e}" if flags.get(key) is not None else str(e)) from None
        return bus


def load_bus_config(data: dict[str, Any], file: str | Path = "<bus config>",
                    prefix: str = "bus.") -> BusConfig:
    """Build a BusConfig from a config table; a bad value raises ConfigError with file and key."""
    return from_dict(BusConfig, data, file, prefix)


def open_bus(config: BusConfig) -> can.BusABC:
    """Open the python-can bus `config` names. Raises ValueError (bad key) or BusError."""
    config.validate()
    if config.interface == "loopback":
        from standup.drivers.loopback import LoopbackBus
        return LoopbackBus(config.channel, receive_own_messages=config.receive_own_messages)
    kwargs: dict[str, Any] = dict(config.options)
    kwargs.update(interface=config.interface, channel=config.channel)
    if config.interface == "udp_multicast":
        kwargs["port"] = config.port
        kwargs["fd"] = False          # the robot is classical CAN; refuse FD frames on send
    else:
        kwargs["bitrate"] = config.bitrate
        kwargs["receive_own_messages"] = config.receive_own_messages
    try:
        return can.Bus(**kwargs)
    except (can.CanError, OSError, ImportError, ValueError, TypeError) as e:
        raise BusError(f"cannot open CAN bus interface={config.interface!r} "
                       f"channel={config.channel!r}: {e}") from e


class BusPort:
    """A bus as one node sees it: `send`, and `recv` without the node's own frames.

    own_ids: the arbitration ids this node sends; frames received with them are echoes (from
    udp_multicast or receive_own_messages) and are skipped and counted in `echoes`.
    """

    def __init__(self, bus: can.BusABC, own_ids: frozenset[int] | set[int]) -> None:
        self.bus = bus
        self.own_ids = frozenset(own_ids)
        self.echoes = 0

    def send(self, msg: can.Message) -> None:
        """Send one frame; raises can.CanError (or OSError) when the interface refuses it."""
        self.bus.send(msg)

    def recv(self, timeout: float | None) -> can.Message | None:
        """The next frame from another node, or None after `timeout` seconds (None: block)."""
        if timeout is None:
            while True:
                msg = self.bus.recv(None)
                if msg is None:
                    continue
                if msg.arbitration_id not in self.own_ids:
                    return msg
                self.echoes += 1
        deadline = time.monotonic() + timeout
        remaining = timeout
        while True:
            msg = self.bus.recv(remaining)
            if msg is None:
                return None
            if msg.arbitration_id not in self.own_ids:
                return msg
            self.echoes += 1
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                remaining = 0.0

    def close(self) -> None:
        """Shut the bus down."""
        self.bus.shutdown()

    def __enter__(self) -> BusPort:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
