"""The published command schema: the committed files are what the generator writes, and a
client that knows only daemon/remote/commands.schema.json, a plain Zenoh session and a stock JSON
Schema validator (no standup code builds or checks its payloads) sends every command and every
form of it, and gets well-formed replies; what the schema refuses, the daemon refuses too,
naming the key.

The client's payloads are made from the schema alone: each key's example, else its default,
else the middle of its range; every key of a form is sent, so every key is exercised."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import zenoh

from standup.config import default_path
from standup.daemon.remote import commands
from standup.daemon.runtime.config import LearningConfig
from standup.daemon.sessions.calibration import MOVING_DEG_S
from standup.learning.hierarchy import HierarchicalAgent, HRLParams
from standup.learning.weights import robot_fingerprint, save_weights
from standup.sim_bus.config import load_robot_config
from tests.robot_constants import robot

SCHEMA_FILE = Path(__file__).parents[2] / "daemon" / "remote" / "commands.schema.json"


def test_the_committed_schema_and_table_are_what_the_generator_writes():
    assert SCHEMA_FILE.read_text() == commands.schema_text()
    remote_md = SCHEMA_FILE.with_name("REMOTE.md").read_text()
    assert commands.remote_md_text(remote_md) == remote_md
    assert commands.main(["--check"]) == 0


def test_the_schema_names_the_registry_s_controllers():
    from typing import get_args

    from standup.daemon.controllers import registry

    tags = [t.__struct_config__.tag for t in get_args(commands.Controllers)]
    assert tags == list(registry.NAMES)


# ---------------------------------------------------------------------- the client: schema only
class Client:
    """A client as one in any language would be written: JSON in, JSON out, over Zenoh."""

    def __init__(self, port: int, robot_id: str) -> None:
        self.schema = json.loads(SCHEMA_FILE.read_text())
        jsonschema.Draft202012Validator.check_schema(self.schema)
        self.prefix = f"standup/{robot_id}"
        self.session = zenoh.open(zenoh.Config.from_json5(json.dumps({
            "mode": "client", "connect": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
            "scouting": {"multicast": {"enabled": False}}})))

    def validator(self, node: dict) -> jsonschema.Draft202012Validator:
        return jsonschema.Draft202012Validator({**node, "$defs": self.schema["$defs"]})

    def resolve(self, node: dict) -> dict:
        return self.schema["$defs"][node["$ref"].rsplit("/", 1)[-1]] if "$ref" in node else node

    def forms(self, name: str) -> list[dict]:
        """The object schemas a payload of cmd/<name> may follow (its oneOf / anyOf members)."""
        node = self.resolve(self.schema["properties"][name])
        return [self.resolve(n) for n in node.get("oneOf", node.get("anyOf", [node]))]

    def value(self, node: dict):
        node = self.resolve(node)
        for key in ("examples", "enum"):
            if key in node:
                return node[key][0]
        if "default" in node:
            return node["default"]
        kind = node["type"]
        if kind == "object":
            return {k: self.value(v) for k, v in node.get("properties", {}).items()}
        if kind in ("number", "integer"):
            lo = node.get("minimum", node.get("exclusiveMinimum"))
            hi = node.get("maximum", node.get("exclusiveMaximum"))
            mid = (lo + hi) / 2
            return int(mid) if kind == "integer" else mid
        if kind == "array":
            if "prefixItems" in node:
                return [self.value(n) for n in node["prefixItems"]]
            return [self.value(node["items"])] * max(node.get("minItems", 0), 1)
        if kind == "string":
            return "x" * max(node.get("minLength", 0), 1)
        raise AssertionError(f"the client cannot fill {node}")

    def ask(self, key: str, payload: dict | bytes | None = None) -> dict:
        """One query, one reply: JSON by its encoding, and a reply the schema allows."""
        body = json.dumps(payload).encode() if isinstance(payload, dict) else payload
        replies = list(self.session.get(f"{self.prefix}/{key}", payload=body, timeout=10.0,
                                        encoding=zenoh.Encoding.APPLICATION_JSON))
        assert len(replies) == 1 and replies[0].ok is not None, (key, payload, replies)
        assert str(replies[0].ok.encoding) == "application/json", (key, replies[0].ok.encoding)
        reply = json.loads(replies[0].ok.payload.to_bytes())
        if key.startswith("cmd/"):
            self.validator({"$ref": "#/$defs/Reply"}).validate(reply)
        return reply

    def command(self, name: str, payload: dict) -> dict:
        self.validator(self.schema["properties"][name]).validate(payload)     # the schema's own check
        reply = self.ask(f"cmd/{name}", payload)
        assert reply["ok"] is True and reply["command"] == name, (name, payload, reply)
        return reply


@pytest.fixture
def daemon(served, tmp_path):
    s = served(telemetry=False, learning=LearningConfig(weights_dir=str(tmp_path / "weights"), rest_time=0.3,
                                                        sessions_dir=str(tmp_path / "sessions")))
    client = Client(s.port, s.robot_id)
    yield s, client
    client.session.close()


def test_a_client_with_only_the_json_schema_sends_every_command_in_every_form(daemon, tmp_path):
    s, c = daemon
    assert set(c.schema["properties"]) == set(commands.COMMANDS)
    payload = {name: [c.value(f) for f in c.forms(name)] for name in c.schema["properties"]}
    # the weights file the schema's example names, for `load` (a learner of this robot)
    toml = default_path("robot.toml")
    save_weights(tmp_path / "weights" / payload["load"][0]["name"],
                 HierarchicalAgent(robot(HRLParams()), np.random.default_rng(0)),
                 robot_fingerprint(load_robot_config(toml).model.path, toml))
    assert c.ask("status")["status"]["state"] == "IDLE"
    assert c.ask("schema") == c.schema                  # the daemon serves the file's schema
    posture, new, resumed = payload["start"]
    assert "sequence_deg" in posture and new["learning"] is True and resumed["resume"] == "latest"

    assert c.command("arm", payload["arm"][0])["state"] == "ARMED"
    # calibrate refuses a robot still settling after start-up: in lockstep how many ticks have
    # run by now depends on the host's speed, so wait for the lying robot to be still (in ticks)
    s.wait(lambda: settled(c.ask("status")["status"]), timeout=120.0)
    assert c.command("calibrate", payload["calibrate"][0])["state"] == "RUNNING"    # lying at rest: it starts
    assert c.command("stop", payload["stop"][0])["state"] == "ARMED"                # and stops, nothing stored
    assert c.command("load", payload["load"][0])["trials"] == 0
    for p in payload["controller"]:                                   # zero, damping, ..., learned
        assert c.command("controller", p)["controller"]["name"] == p["name"]
    c.command("controller", payload["controller"][1])                 # the learner is not driving: save
    assert c.command("save", payload["save"][0])["saved"].endswith(payload["save"][0]["name"])
    assert c.command("params", payload["params"][0])["safety"] == payload["params"][0]
    assert c.command("start", posture)["state"] == "RUNNING"
    assert c.command("estop", payload["estop"][0])["estop"] == "latched"
    s.wait(lambda: c.ask("status")["status"]["state"] == "FAULT")
    assert c.command("reset", payload["reset"][0])["state"] == "IDLE"
    c.command("arm", payload["arm"][0])
    assert c.command("start", new)["state"] == "RESETTING"
    s.wait(lambda: c.ask("status")["status"]["state"] == "RUNNING")  # a trial under way
    assert c.command("stop", payload["stop"][0])["state"] == "ARMED"
    s.wait(lambda: any((tmp_path / "sessions").glob("*/summary.json")))   # its final checkpoint written
    assert c.command("start", resumed)["state"] == "RESETTING"
    assert c.command("stop", payload["stop"][0])["state"] == "ARMED"
    assert c.command("disarm", payload["disarm"][0])["state"] == "IDLE"
    sent = {"arm", "load", "controller", "save", "params", "start", "estop", "reset", "stop", "disarm", "calibrate"}
    assert sent == set(c.schema["properties"])


def settled(status: dict) -> bool:
    """The robot still by the daemon's estimate: every rate well below calibrate's MOVING_DEG_S."""
    e = status.get("estimate_deg") or {}
    rates = [e.get(k) for k in ("pitch_rate", "hip_rate", "knee_rate")]
    return all(v is not None and abs(v) < 0.5 * MOVING_DEG_S for v in rates)


def wrong_values(node: dict) -> list:
    """Values a key's schema refuses: past each bound, of other types, off the pattern."""
    out: list = [{"x": [1]}, ["x" if node.get("type") in ("number", "integer") else 1]]
    out.append("x" if node.get("type") in ("number", "integer", "array") or "enum" in node else 3.5)
    for bound, step in (("minimum", -1), ("exclusiveMinimum", 0), ("maximum", 1), ("exclusiveMaximum", 0)):
        if bound in node:
            out.append(node[bound] + step)
    if node.get("type") == "integer":
        out.append(1.5)
    if "maxItems" in node:
        out.append([None] * (node["maxItems"] + 1))
    if "pattern" in node:
        out += ["../x.npz", "a/b.npz", "w.npz\n", ".hidden.npz"]
    if node.get("minLength"):
        out.append("")
    return out


def test_what_the_schema_refuses_the_daemon_refuses_naming_the_key(daemon):
    s, c = daemon
    before = (s.spine.sm.state, s.spine.controller.name, s.spine.safety.config)
    refused = 0
    for name in c.schema["properties"]:
        validator = c.validator(c.schema["properties"][name])
        forms = c.forms(name)
        by_keys = "oneOf" in c.schema["properties"][name]      # `start`: its form is told by its keys
        for form in forms:
            good = c.value(form)
            cases = [({**good, "bogus": 1}, "'bogus'")]
            for key, node in form.get("properties", {}).items():
                cases += [({**good, key: bad}, f"'{key}") for bad in wrong_values(c.resolve(node))]
                # without the key that tells a later form of `start` from the first, it is the first form
                if key in form.get("required", ()) and not (by_keys and form is not forms[0]):
                    cases.append(({k: v for k, v in good.items() if k != key}, f"'{key}'"))
            for bad, why in cases:
                assert not validator.is_valid(bad), (name, bad)
                reply = c.ask(f"cmd/{name}", bad)
                if name == "estop":                   # latches on anything: the payload is only reported
                    assert reply["ok"] is True and why in reply["warning"], (bad, reply)
                    s.wait(lambda: c.ask("status")["status"]["state"] == "FAULT")
                    assert c.ask("cmd/reset")["state"] == "IDLE"
                    continue
                assert reply["ok"] is False and why in reply["error"], (name, bad, reply)
                refused += 1
    assert refused > 80                          # every key of every form, a few ways each
    assert (s.spine.sm.state, s.spine.controller.name, s.spine.safety.config) == before
