"""A Zenoh client of a running daemon (REMOTE.md has the key space): the session's config, one
command and its reply, a calibration run's outcome. `standup ctl` (daemon/cli/ctl.py) is its
front-end; tests and bench/ use it as they are."""

from __future__ import annotations

import json
import time
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import zenoh


class NoReply(RuntimeError):
    """No daemon answered (not running, unreachable, or the query was refused by ACL)."""


def client_config(connect: list[str], zenoh_config: str | None = None, user: str | None = None,
                  password: str | None = None) -> zenoh.Config:
    """A Zenoh client session config: connect to the daemon's endpoints, no scouting."""
    import zenoh  # here, not at the top: `standup --help` and the other commands need no Zenoh
    conf = zenoh.Config.from_file(zenoh_config) if zenoh_config else zenoh.Config()
    conf.insert_json5("mode", json.dumps("client"))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if user:
        conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password or ""}))
    return conf


def call(session: zenoh.Session, robot_id: str, name: str, payload: str | dict[str, Any] | None = None,
         timeout: float = 5.0) -> dict[str, Any]:
    """Send `cmd/<name>` (or `status`) and return the daemon's decoded reply; NoReply if none."""
    key = f"standup/{robot_id}/{'status' if name == 'status' else 'cmd/' + name}"
    body = payload if isinstance(payload, str) or payload is None else json.dumps(payload)
    for reply in session.get(key, payload=body, timeout=timeout):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_string())
        return {"ok": False, "error": f"zenoh error reply: {reply.err.payload.to_string()}"}
    raise NoReply(f"no reply from {key} within {timeout} s (daemon not running or not reachable, "
                  f"or access control does not allow this client to query it)")


def await_calibration(session: zenoh.Session, robot_id: str, run: int, wait: float,
                      timeout: float = 5.0) -> dict[str, Any]:
    """status polled until calibration run `run` has an outcome (stored, refused, failed); its
    `calibration` then. NoReply if the daemon stops answering, TimeoutError after `wait` s."""
    t_end = time.monotonic() + wait
    while True:
        cal = call(session, robot_id, "status", None, timeout=timeout).get("status", {}).get("calibration", {})
        last = cal.get("last") or {}
        if last.get("run") == run and last.get("outcome") != "measuring":
            return cal
        if time.monotonic() > t_end:
            raise TimeoutError(f"calibrate: run {run} has no outcome after {wait:g} s "
                               f"(standup ctl status shows it once it has)")
        time.sleep(0.5)
