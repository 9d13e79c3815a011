"""The DBC and the codec: every message round-trips, and agrees with cantools bit for bit."""

from __future__ import annotations

import math
import random

import can
import pytest

from standup.config.loader import ConfigError
from standup.drivers.bus import BusConfig, BusPort, load_bus_config, open_bus
from standup.drivers.protocol import (
    DEG,
    BadFrame,
    CounterCheck,
    CounterSource,
    DriverFault,
    DriverStatusFrame,
    EncoderFrame,
    FrameFault,
    FrameId,
    Heartbeat,
    InclinometerFrame,
    NmtState,
    Node,
    Protocol,
    Sync,
    TorqueCommand,
    crc8,
)


@pytest.fixture(scope="module")
def proto() -> Protocol:
    return Protocol()


def all_frames() -> list:
    return [
        Sync(0), Sync(255),
        TorqueCommand(1.23, -23.99, True, 17, 5), TorqueCommand(math.nan, 0.0, False, 0, 15),
        EncoderFrame(Node.HIP_ENCODER, -4096, 3, 1, error=True),
        EncoderFrame(Node.KNEE_ENCODER, 8191, 200, 14, warning=True, not_referenced=True),
        InclinometerFrame(100 * DEG, -999.95 * DEG, 9, 2, rate_saturated=True),
        InclinometerFrame(-180 * DEG, 1000 * DEG, 255, 0, error=True, not_settled=True),
        DriverStatusFrame(23.5, -0.01, 41.0, DriverFault.WATCHDOG | DriverFault.HARDWARE,
                          False, True, 7),
        DriverStatusFrame(0.0, 0.0, -40.0, DriverFault.NONE, True, False, 0),
        *[Heartbeat(n, s, i) for i, (n, s) in enumerate(zip(Node, NmtState))],
    ]


def test_crc8_is_autosar() -> None:
    assert crc8(b"123456789") == 0xDF          # CRC-8/AUTOSAR check value
    assert crc8(b"") == 0x00


def test_dbc_ids_lengths_and_priorities(proto: Protocol) -> None:
    lengths = {m.name: m.length for m in proto.db.messages}
    assert lengths == {"SYNC": 2, "TORQUE_CMD": 7, "HIP_ENCODER": 7, "KNEE_ENCODER": 7,
                       "INCLINOMETER": 7, "DRIVER_STATUS": 8, "HEARTBEAT_DRIVER": 3,
                       "HEARTBEAT_HIP_ENCODER": 3, "HEARTBEAT_KNEE_ENCODER": 3,
                       "HEARTBEAT_INCLINOMETER": 3, "HEARTBEAT_CONTROLLER": 3}
    ids = sorted(proto.db.messages, key=lambda m: m.frame_id)
    assert [m.name for m in ids[:2]] == ["SYNC", "TORQUE_CMD"]   # highest priority
    for m in proto.db.messages:
        assert not m.is_extended_frame and m.length <= 8
        assert m.signals[-1].name == "Crc" and m.get_signal_by_name("Crc").start == 8 * (m.length - 1)


@pytest.mark.parametrize("frame", all_frames(), ids=lambda f: type(f).__name__)
def test_every_message_round_trips(proto: Protocol, frame) -> None:
    msg = proto.encode(frame)
    back = proto.decode(msg)
    for name in type(frame).__dataclass_fields__:
        a, b = getattr(frame, name), getattr(back, name)
        if isinstance(a, float) and math.isnan(a):
            assert math.isnan(b)
        elif isinstance(a, float):
            assert b == pytest.approx(a, abs=0.05 * DEG if "pitch" in name else 0.005)
        else:
            assert a == b, name
    # cantools itself decodes our bytes, CRC included
    values = proto.db.decode_message(msg.arbitration_id, msg.data, decode_choices=False)
    assert values["Crc"] == crc8(msg.data[:-1])


def test_codec_agrees_with_cantools_on_random_values(proto: Protocol) -> None:
    rng = random.Random(3)
    for codec in proto.codecs.values():
        m = codec.message
        for _ in range(200):
            values = {}
            for s in m.signals:
                lo = s.minimum if s.minimum is not None else 0
                hi = s.maximum if s.maximum is not None else 0
                raw = rng.randint(round((lo - s.offset) / s.scale), round((hi - s.offset) / s.scale))
                values[s.name] = raw * s.scale + s.offset if s.scale != 1 or s.offset else raw
            ours = codec.pack(dict(values))
            ref = bytearray(m.encode(dict(values, Crc=0), strict=False))
            ref[-1] = crc8(ref[:-1])
            assert ours == bytes(ref), m.name
            if m.frame_id in (FrameId.HEARTBEAT_CONTROLLER, FrameId.HEARTBEAT_DRIVER):
                continue      # random state bytes are not NMT states
            decoded = codec.unpack(ours)
            for k, v in decoded.items():
                assert v == pytest.approx(values[k]), (m.name, k)


def test_not_commanded_travels_as_its_raw_value(proto: Protocol) -> None:
    msg = proto.encode(TorqueCommand(math.nan, 2.0, True, 1, 0))
    assert msg.data[0:2] == (-32768).to_bytes(2, "little", signed=True)
    assert proto.db.decode_message(msg.arbitration_id, msg.data)["HipTorque"] == "NotCommanded"
    assert math.isnan(proto.decode(msg).hip_torque)


def test_out_of_range_is_sent_saturated_and_refused_on_receipt(proto: Protocol) -> None:
    msg = proto.encode(TorqueCommand(30.0, -1e6, True, 1, 0))
    raw = proto.db.decode_message(msg.arbitration_id, msg.data, decode_choices=False)
    assert raw["HipTorque"] == pytest.approx(30.0)
    assert raw["KneeTorque"] == pytest.approx(-327.67)      # saturated, not wrapped to a small value
    with pytest.raises(BadFrame) as e:
        proto.decode(msg)
    assert e.value.fault is FrameFault.OUT_OF_RANGE and e.value.rolling_counter == 0


def test_every_signal_refuses_raw_values_outside_its_dbc_range(proto: Protocol) -> None:
    """For every signal whose [min|max] is narrower than its bits, the raw values just outside
    are refused with OUT_OF_RANGE and the frame's rolling counter; the ones just inside pass."""
    from standup.drivers.protocol import crc8

    checked = 0
    for codec in proto.codecs.values():
        msg = codec.message
        base = {s.name: min(max(0, s.minimum if s.minimum is not None else 0), s.maximum if s.maximum is not None else 0)
                for s in msg.signals if s.name != "Crc"}
        if "RollingCounter" in base:
            base["RollingCounter"] = 9
        good = int.from_bytes(codec.pack(base), "little")
        for sig in msg.signals:
            if sig.name == "Crc" or sig.minimum is None:
                continue
            lo_raw, hi_raw = ((-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1) if sig.is_signed
                              else (0, (1 << sig.length) - 1))
            limits = sorted(((sig.minimum - sig.offset) / sig.scale, (sig.maximum - sig.offset) / sig.scale))
            cases = []
            if math.floor(limits[0]) - 1 >= lo_raw and math.floor(limits[0]) - 1 != -32768:
                cases += [(math.ceil(limits[0]) - 1, False), (math.ceil(limits[0]), True)]
            if math.ceil(limits[1]) + 1 <= hi_raw:
                cases += [(math.floor(limits[1]) + 1, False), (math.floor(limits[1]), True)]
            for raw_value, ok in cases:
                mask = (1 << sig.length) - 1
                raw = (good & ~(mask << sig.start)) | ((raw_value & mask) << sig.start)
                data = bytearray(raw.to_bytes(codec.length, "little"))
                data[-1] = crc8(memoryview(data)[:-1])
                if ok:
                    codec.unpack(data)
                else:
                    with pytest.raises(BadFrame) as e:
                        codec.unpack(data)
                    assert e.value.fault is FrameFault.OUT_OF_RANGE and sig.name in str(e.value)
                    assert e.value.rolling_counter == (9 if "RollingCounter" in base else None)
                checked += 1
    assert checked == 16         # the two commanded torques, pitch and pitch rate, both sides of each


def test_length_crc_and_unknown_id_are_refused(proto: Protocol) -> None:
    msg = proto.encode(EncoderFrame(Node.HIP_ENCODER, 5, 1, 1))
    with pytest.raises(BadFrame, match="length"):
        proto.decode_data(msg.arbitration_id, msg.data[:6])
    bad = bytearray(msg.data)
    bad[0] ^= 0x01
    with pytest.raises(BadFrame, match="crc"):
        proto.decode_data(msg.arbitration_id, bad)
    with pytest.raises(BadFrame, match="unknown_id"):
        proto.decode_data(0x555, msg.data)


def test_rolling_counter_checks() -> None:
    src, chk = CounterSource(), CounterCheck()
    seq = [src.next() for _ in range(20)]
    assert seq[:3] == [0, 1, 2] and seq[16] == 0
    assert [chk.check(c) for c in seq] == [None] * 20
    assert chk.check(seq[-1]) is FrameFault.COUNTER_REPEAT
    last = seq[-1]
    assert chk.check((last + 3) % 16) is None and chk.lost == 2      # two lost: within the window
    assert chk.check((last + 3 + 4) % 16) is FrameFault.COUNTER_JUMP  # beyond it
    assert chk.check((last + 3 + 5) % 16) is None and chk.lost == 2  # resynchronised on the jump
    assert chk.check((last + 3) % 16) is FrameFault.COUNTER_JUMP      # backwards is a jump too
    with pytest.raises(ValueError, match="max_delta"):
        CounterCheck(8)


def test_a_bad_crc_does_not_restart_the_stream() -> None:
    from standup.drivers.protocol import BadFrame

    chk = CounterCheck()
    for c in range(5):
        assert chk.check(c) is None
    chk.refused(BadFrame(FrameFault.CRC, 0x181, "crc"))
    # a frame that passed its CRC by chance with a counter out of the stream is not believed
    assert chk.check(11) is FrameFault.COUNTER_JUMP
    assert chk.check(5) is FrameFault.COUNTER_JUMP                    # nor is the stream's own, once
    assert chk.check(6) is None


def test_bus_config_errors_name_the_key() -> None:
    with pytest.raises(ValueError, match="interface: 'nosuch'"):
        open_bus(BusConfig(interface="nosuch"))
    with pytest.raises(ValueError, match="channel: '10.0.0.1' is not a multicast"):
        open_bus(BusConfig(interface="udp_multicast", channel="10.0.0.1"))
    with pytest.raises(ValueError, match="receive_own_messages"):
        open_bus(BusConfig(interface="udp_multicast", channel="239.1.2.3", receive_own_messages=True))
    with pytest.raises(ConfigError, match=r"daemon.toml: bus.bitrate: 2000000 is out of range"):
        load_bus_config({"interface": "virtual", "bitrate": 2_000_000}, "daemon.toml")
    with pytest.raises(ConfigError, match=r"bus.chanel: unknown key"):
        load_bus_config({"chanel": "x"}, "daemon.toml")
    assert load_bus_config({"interface": "udp_multicast", "channel": "239.1.2.3", "port": 5000}).port == 5000


def test_udp_multicast_echoes_are_skipped(udp_group) -> None:
    group, port = udp_group
    cfg = BusConfig(interface="udp_multicast", channel=group, port=port)
    with BusPort(open_bus(cfg), {0x080}) as a, BusPort(open_bus(cfg), {0x182}) as b:
        a.send(can.Message(arbitration_id=0x080, data=b"\x01\x02", is_extended_id=False))
        got = b.recv(1.0)
        assert got is not None and got.arbitration_id == 0x080
        assert a.recv(0.05) is None and a.echoes == 1      # its own SYNC came back, skipped
