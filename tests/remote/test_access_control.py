"""Zenoh access control on loopback (Zenoh 1.10): user/password authentication names the
subject; only "operator" may query cmd/**, every authenticated client may read status and
state, and a client without valid credentials cannot connect at all."""

from __future__ import annotations

from standup.config import default_path
from standup.daemon.runtime.states import State
from tests.remote.conftest import ctl


def acl_config(tmp_path):
    """The shipped ACL example with a users file of an operator and a viewer in tmp_path."""
    users = tmp_path / "users.txt"
    users.write_text("operator:op-secret\nviewer:view-secret\n")
    users.chmod(0o600)
    conf = tmp_path / "zenoh-acl.json5"
    conf.write_text(default_path("zenoh-acl.json5").read_text().replace("/etc/standup/zenoh-users.txt", str(users)))
    return conf


def test_access_control_refuses_a_disallowed_client(served, tmp_path):
    conf = acl_config(tmp_path)
    for name, secret in (("operator", "op-secret"), ("viewer", "view-secret"), ("intruder", "guess")):
        (tmp_path / f"{name}.pw").write_text(secret + "\n")
    s = served(zenoh_config=conf)

    def as_(user, *args, timeout=1.5):
        return ctl(s, *args, user=user, password_file=tmp_path / f"{user}.pw", timeout=timeout)

    # the viewer reads status, but its commands are dropped: no reply, nothing changed
    code, r = as_("viewer", "status")
    assert code == 0 and r["status"]["state"] == "IDLE"
    for cmd in ("arm", "estop"):
        code, r = as_("viewer", cmd)
        assert code == 3 and r.get("no_reply") is True, r
    assert s.spine.sm.state is State.IDLE and not s.spine.safety.estop_latched
    # wrong password: not even status
    code, r = as_("intruder", "status")
    assert code == 3 and r.get("no_reply") is True
    # the operator may command
    code, r = as_("operator", "arm", timeout=5.0)
    assert code == 0 and r["state"] == "ARMED"
    assert s.spine.sm.state is State.ARMED


def test_a_viewer_cannot_forge_faults_status_or_liveliness(served, tmp_path):
    import json
    import time

    import zenoh

    from standup.daemon.remote.client import client_config

    conf = acl_config(tmp_path)
    s = served(zenoh_config=conf)
    ep = [f"tcp/127.0.0.1:{s.port}"]
    op = zenoh.open(client_config(ep, user="operator", password="op-secret"))
    viewer = zenoh.open(client_config(ep, user="viewer", password="view-secret"))
    base = f"standup/{s.robot_id}"
    seen: list[str] = []
    try:
        sub = op.declare_subscriber(f"{base}/faults", lambda sample: seen.append(sample.payload.to_string()))
        forged = json.dumps({"tick": 1, "reason": "FORGED-BY-VIEWER"})
        queryable = viewer.declare_queryable(
            f"{base}/status", lambda q: q.reply(q.key_expr, json.dumps({"state": "FORGED-BY-VIEWER"})))
        token = viewer.liveliness().declare_token(f"{base}/alive")
        time.sleep(0.5)                                 # declarations travel
        for _ in range(5):
            viewer.put(f"{base}/faults", forged)
            time.sleep(0.05)
        replies = [json.loads(r.ok.payload.to_string()) for r in op.get(f"{base}/status", timeout=2.0) if r.ok]
        alive = [str(r.ok.key_expr) for r in op.liveliness().get(f"{base}/alive", timeout=2.0) if r.ok]
        # the viewer may still read
        viewer_status = [r for r in viewer.get(f"{base}/status", timeout=2.0) if r.ok]
        viewer_schema = [r for r in viewer.get(f"{base}/schema", timeout=2.0) if r.ok]
        time.sleep(0.3)
        assert not any("FORGED" in m for m in seen), seen
        assert len(replies) == 1 and replies[0]["ok"] is True and replies[0]["status"]["state"] == "IDLE", replies
        assert alive == [f"{base}/alive"]               # the daemon's token alone
        assert len(viewer_status) == 1 and len(viewer_schema) == 1
        token.undeclare()
        queryable.undeclare()
        sub.undeclare()
    finally:
        viewer.close()
        op.close()
