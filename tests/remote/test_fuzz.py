"""Hostile payloads on every command and on status, through a real Zenoh session on loopback:
every query is answered, a refused one changes nothing, the loop keeps ticking, and the e-stop
latches whatever it is sent.

Payloads come from a seeded generator (`hostile`): bytes that are not UTF-8, JSON nested
thousands deep, payloads past the size limit, every key with values of the wrong type,
non-finite numbers, long and traversing file names, unknown keys, random JSON documents.
"""

from __future__ import annotations

import json
import random

import pytest
import zenoh

from standup.daemon.remote.client import client_config
from standup.daemon.remote.commands import COMMANDS, MAX_PAYLOAD
from standup.daemon.runtime.states import State

PER_KEY = 500
KEYS = {"start": ["sequence_deg", "reach_deg", "time_limit", "final_time", "learning", "resume", "trials"],
        "stop": [], "arm": [], "disarm": [], "estop": ["reason"], "reset": [],
        "controller": ["name", "b", "hip_deg", "knee_deg", "sequence_deg", "reach_deg", "time_limit"],
        "load": ["name"], "save": ["name"],
        "params": ["torque_limit", "soft_limit_deg", "hard_limit_deg", "stale_ticks"], "calibrate": []}
assert set(KEYS) == set(COMMANDS)

# wrong for every key that takes them (no value here is in any key's range)
WRONG = [None, False, 10 ** 30, -1e308, 1e300, "", "x" * 5000, [], [[]], {}, {"a": 1},
         [1, "a", None], "../../etc/passwd", "/etc/passwd", "a/b.npz", "..npz", ".hidden.npz",
         "w" * 300 + ".npz", "con\x00.npz", "ok.txt", "\u202e.npz", "\ud7ff.npz"]
NON_FINITE = ["NaN", "Infinity", "-Infinity", "1e999"]


def _deep(depth: int, rng: random.Random) -> bytes:
    o, c = rng.choice([("[", "]"), ('{"a":', "}")])
    return (o * depth + "1" + c * depth).encode()


def _random_json(rng: random.Random, depth: int = 0):
    kind = rng.randrange(7 if depth < 4 else 4)
    if kind == 0:
        return rng.choice([None, True, False])
    if kind == 1:
        return rng.choice([rng.randint(-10 ** 6, 10 ** 6), rng.uniform(-1e6, 1e6)])
    if kind == 2:
        return "".join(chr(rng.randrange(32, 0x2FFF)) for _ in range(rng.randrange(12)))
    if kind == 3:
        return rng.choice(WRONG)
    if kind == 4:
        return [_random_json(rng, depth + 1) for _ in range(rng.randrange(4))]
    return {rng.choice(["name", "path", "x", "reason", "learning", "b", "\x00"]): _random_json(rng, depth + 1)
            for _ in range(rng.randrange(4))}


def hostile(command: str, n: int, seed: int) -> list[bytes]:
    """n payloads for `command`, each of them wrong (the e-stop's are all still e-stops)."""
    rng = random.Random(seed)
    keys = KEYS.get(command, []) or ["name"]
    out: list[bytes] = []
    while len(out) < n:
        kind = len(out) % 9
        if kind == 0:                                            # not UTF-8
            out.append(bytes([rng.choice([0x80, 0xC3, 0xFF, 0xFE, 0xED])]) + rng.randbytes(rng.randrange(1, 40)))
        elif kind == 1:                                          # nested deep
            out.append(_deep(rng.choice([1000, 5000, 50_000, 200_000]), rng))
        elif kind == 2:                                          # too large
            out.append(b'{"reason": "' + b"a" * (MAX_PAYLOAD + rng.randrange(1, 1000)) + b'"}')
        elif kind == 3:                                          # a key with a wrong value
            key = rng.choice(keys)
            out.append(json.dumps({key: rng.choice(WRONG)}).encode())
        elif kind == 4:                                          # non-finite numbers
            key = rng.choice(keys)
            out.append(f'{{"{key}": {rng.choice(NON_FINITE)}}}'.encode())
        elif kind == 5:                                          # unknown keys
            out.append(json.dumps({f"k{rng.randrange(10 ** 6)}": 1, rng.choice(keys): rng.choice(WRONG)}).encode())
        elif kind == 6:                                          # random documents (not objects, or wrong)
            doc = _random_json(rng)
            if doc != {}:                                        # {} is a valid request of some commands
                out.append(json.dumps(doc).encode())
        elif kind == 7:                                          # long and traversing names
            name = rng.choice(["../" * rng.randrange(1, 200) + "x.npz", "/" + "d/" * 3000 + "x.npz",
                               "x" * rng.randrange(64, 5000) + ".npz", "a\\b.npz", "~/.bashrc", "."])
            out.append(json.dumps({"name": name, "path": name}).encode())
        else:                                                    # broken JSON
            doc = json.dumps({rng.choice(keys): _random_json(rng)})
            cut = rng.randrange(1, len(doc))                    # a proper prefix: never valid JSON
            out.append(doc[:cut].encode() + rng.choice([b"", b"\xff", b"}}}", b",,"]))
    return out


@pytest.fixture
def client(served):
    s = served(telemetry=False)
    session = zenoh.open(client_config([f"tcp/127.0.0.1:{s.port}"]))
    yield s, session
    session.close()


def _ask(session, s, key: str, payload: bytes) -> dict:
    replies = list(session.get(f"standup/{s.robot_id}/{key}", payload=payload, timeout=10.0))
    assert len(replies) == 1, (key, payload[:80], replies)
    assert replies[0].ok is not None, (key, payload[:80])
    return json.loads(replies[0].ok.payload.to_string())


def test_every_command_and_status_answers_every_hostile_payload_and_nothing_changes(client, tmp_path):
    s, session = client
    spine = s.spine
    before = (spine.sm.state, spine.controller.name, spine.safety.config, spine.cfg.learning)
    k0 = spine.k
    for i, command in enumerate(sorted(c for c in KEYS if c != "estop")):
        for payload in hostile(command, PER_KEY, seed=i):
            reply = _ask(session, s, f"cmd/{command}", payload)
            assert reply["ok"] is False and isinstance(reply["error"], str) and reply["error"], \
                (command, payload[:80], reply)
            assert "internal error" not in reply["error"], (command, payload[:80], reply)   # refused, not crashed
            assert len(reply["error"]) <= 600
        assert (spine.sm.state, spine.controller.name, spine.safety.config, spine.cfg.learning) == before, command
    for payload in hostile("status", PER_KEY, seed=99):
        reply = _ask(session, s, "status", payload)
        assert reply["ok"] is True and reply["status"]["state"] == "IDLE"
    assert spine.k > k0 + 1000                     # the loop went on ticking all along
    assert spine.sm.state is State.IDLE and spine.status()["timing"]["overruns"] == 0
    # no file was written anywhere the commands could name
    assert not (tmp_path / "weights").exists() or not any((tmp_path / "weights").iterdir())


def test_the_estop_latches_on_every_payload_it_is_sent(client):
    s, session = client
    spine = s.spine
    for payload in hostile("estop", PER_KEY, seed=7):
        k = spine.k
        reply = _ask(session, s, "cmd/estop", payload)
        assert reply["ok"] is True and reply["estop"] == "latched", payload[:80]
        assert spine.safety.estop_latched
        s.wait(lambda: spine.sm.state is State.FAULT)
        assert spine.k >= k
        assert _ask(session, s, "cmd/reset", b"")["state"] == "IDLE"
