"""The test-rig control channel: Zenoh queryables outside the robot's CAN protocol.

Under the rig's own prefix, `standup-rig/<robot_id>/`:

    reset       robot back to lying, settled; driver to power-on          -> {"ok": true}
    set_params  payload: JSON object of SimRobot.set_params keyword args   -> {"ok": true}
    pause       freeze the physics (the nodes keep answering SYNC)         -> {"ok": true}
    resume      let it run again                                           -> {"ok": true}
    truth       ground truth now (rad, m, s, N m)                          -> {"ok": true, "truth": {...}}
    stats       node counts and applied-fault counts                       -> {"ok": true, "stats": {...}}
    inject      payload {"device", "kind", "count"?, "delay_ticks"?}      -> {"ok": true}
    clear       payload {"device"?}: stop run-time faults                  -> {"ok": true}

A bad request gets {"ok": false, "error": "..."} and changes nothing. Replies are sent from the
query callback (Zenoh sends them when the query is finalised), encoded `application/json`.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from typing import Any, Callable

import zenoh

from standup.sim_bus.nodes import SimNodes, stats_dict

PREFIX = "standup-rig"


@dataclass(frozen=True)
class RigConfig:
    """robot_id: the key segment after the prefix. mode: Zenoh "peer" or "client".
    connect / listen: Zenoh endpoints, e.g. ["tcp/127.0.0.1:7447"]. multicast_scouting: off
    for tests and for rigs that must not find strangers on the network."""

    robot_id: str = "sim"
    mode: str = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    multicast_scouting: bool = False


def zenoh_config(mode: str, connect: tuple[str, ...] | list[str] = (),
                 listen: tuple[str, ...] | list[str] = (), multicast_scouting: bool = False) -> zenoh.Config:
    """A Zenoh config from plain values (JSON5 values, hence json.dumps)."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(multicast_scouting))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    return conf


class RigServer:
    """Serves the rig keys for `nodes` until `close()`."""

    def __init__(self, nodes: SimNodes, config: RigConfig) -> None:
        self.nodes = nodes
        self.prefix = f"{PREFIX}/{config.robot_id}"
        self.session = zenoh.open(zenoh_config(config.mode, config.connect, config.listen,
                                               config.multicast_scouting))
        handlers: dict[str, Callable[[dict[str, Any]], dict[str, Any]]] = {
            "reset": lambda _: self._ok(nodes.reset()),
            "set_params": lambda p: self._ok(nodes.set_params(**p)),
            "pause": lambda _: self._ok(nodes.pause()),
            "resume": lambda _: self._ok(nodes.resume()),
            "truth": lambda _: {"ok": True, "truth": dataclasses.asdict(nodes.truth())},
            "stats": lambda _: {"ok": True, "stats": stats_dict(nodes)},
            "inject": lambda p: self._ok(nodes.faults.inject(
                p["device"], p["kind"], int(p.get("count", 1)), int(p.get("delay_ticks", 1)))),
            "clear": lambda p: self._ok(nodes.faults.clear(p.get("device"))),
        }
        self._queryables = [
            self.session.declare_queryable(f"{self.prefix}/{name}", self._serve(handler))
            for name, handler in handlers.items()
        ]

    @staticmethod
    def _ok(_: object) -> dict[str, Any]:
        return {"ok": True}

    def _serve(self, handler: Callable[[dict[str, Any]], dict[str, Any]]) -> Callable[[zenoh.Query], None]:
        def callback(query: zenoh.Query) -> None:
            try:
                raw = query.payload.to_string() if query.payload is not None else ""
                params = json.loads(raw) if raw.strip() else {}
                if not isinstance(params, dict):
                    raise ValueError("payload: expected a JSON object")
                reply = handler(params)
            except (ValueError, TypeError, KeyError) as e:
                reply = {"ok": False, "error": f"{type(e).__name__}: {e}"}
            query.reply(query.key_expr, json.dumps(reply), encoding=zenoh.Encoding.APPLICATION_JSON)
        return callback

    def close(self) -> None:
        """Undeclare the keys and close the session."""
        for q in self._queryables:
            q.undeclare()
        self.session.close()


def rig_request(session: zenoh.Session, robot_id: str, name: str,
                payload: dict[str, Any] | None = None, timeout: float = 5.0) -> dict[str, Any]:
    """Ask the rig `robot_id` for `name`; the decoded JSON reply. Raises TimeoutError."""
    replies = session.get(f"{PREFIX}/{robot_id}/{name}",
                          payload=json.dumps(payload) if payload is not None else None,
                          timeout=timeout)
    for reply in replies:
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_string())
    raise TimeoutError(f"no reply from {PREFIX}/{robot_id}/{name}")
