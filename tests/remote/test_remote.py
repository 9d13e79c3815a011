"""The daemon driven over Zenoh on loopback by clients in other processes: commands, refusals,
e-stop latency on the bus, publications and the liveliness token."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import zenoh

from standup.daemon.remote.client import client_config
from standup.daemon.runtime.states import State
from tests.remote.conftest import ctl
from tests.robot_constants import robot

SEQ = "--sequence=-100,20;-140,25;-60,10;0,0"

# A client in another process sending raw payloads, one reply per line (faster than one
# `standup ctl` process per payload).
CLIENT = """
import json, sys, zenoh
from standup.daemon.remote.client import call, client_config
port, robot_id, requests = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
s = zenoh.open(client_config([f"tcp/127.0.0.1:{port}"]))
for name, payload in requests:
    print(json.dumps(call(s, robot_id, name, payload, timeout=5.0)), flush=True)
s.close()
"""


def raw_client(served, requests: list[tuple[str, str | None]]) -> list[dict]:
    p = subprocess.run([sys.executable, "-c", CLIENT, str(served.port), served.robot_id, json.dumps(requests)],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    return [json.loads(line) for line in p.stdout.splitlines()]


def test_status_arm_start_stop_from_another_process(served):
    s = served()
    code, r = ctl(s, "status")
    assert code == 0 and r["ok"] and r["status"]["state"] == "IDLE" and r["status"]["robot_id"] == s.robot_id
    assert r["status"]["controller"]["name"] == "damping"
    code, r = ctl(s, "arm")
    assert code == 0 and r == {"ok": True, "command": "arm", "state": "ARMED"}
    code, r = ctl(s, "start", SEQ)
    assert code == 0 and r["state"] == "RUNNING" and r["session"]["controller"]["name"] == "posture_sequence"
    assert s.spine.sm.state is State.RUNNING and s.spine.controller.name == "posture_sequence"
    k0 = s.spine.k
    s.wait(lambda: s.spine.k > k0 + 200)                 # the trial drives the robot
    code, r = ctl(s, "stop")
    assert code == 0 and r["state"] == "ARMED" and r["result"]["outcome"] == "stopped"
    assert r["result"]["duration"] > 0.2
    assert s.spine.sm.state is State.ARMED and s.spine.controller.name == "damping"   # put back
    code, r = ctl(s, "disarm")
    assert code == 0 and r["state"] == "IDLE"


def test_trial_result_state_rate_and_liveliness(served):
    s = served()
    sess = zenoh.open(client_config([f"tcp/127.0.0.1:{s.port}"]))
    try:
        alive = [str(r.ok.key_expr) for r in sess.liveliness().get(f"standup/{s.robot_id}/alive", timeout=2.0) if r.ok]
        assert alive == [f"standup/{s.robot_id}/alive"]
        trials = sess.declare_subscriber(f"standup/{s.robot_id}/trial")
        states = sess.declare_subscriber(f"standup/{s.robot_id}/state")
        logs = sess.declare_subscriber(f"standup/{s.robot_id}/log")
        time.sleep(0.3)
        while states.try_recv() is not None:
            pass
        t0 = time.monotonic()
        time.sleep(1.0)
        n = 0
        while (m := states.try_recv()) is not None:
            n += 1
            last = json.loads(m.payload.to_string())
        elapsed = time.monotonic() - t0
        # 100 Hz by wall clock; lockstep ticks are slower than 1 kHz here, so a few periods see
        # no new tick and publish nothing
        assert 40 <= n / elapsed <= 110, n / elapsed
        assert last["state"] == "IDLE" and set(last) >= {"tick", "t", "pitch", "hip", "knee", "tau_hip", "enable"}
        assert ctl(s, "arm")[0] == 0
        assert ctl(s, "start", "--sequence=0,0", "--final-time", "0.2")[0] == 0
        s.wait(lambda: s.spine.sm.state is State.ARMED and s.services.runner.trials == 1)
        time.sleep(0.1)
        m = trials.recv()
        result = json.loads(m.payload.to_string())
        assert result["outcome"] == "completed" and result["session"] == "posture_trial"
        lines = []
        while (m := logs.try_recv()) is not None:
            lines.append(json.loads(m.payload.to_string())["message"])
        assert any("IDLE -> ARMED" in line for line in lines), lines
        # the token goes with the daemon: watchers see it withdrawn
        watcher = sess.liveliness().declare_subscriber(f"standup/{s.robot_id}/alive", history=True)
        assert watcher.recv().kind == zenoh.SampleKind.PUT
        s.close()
        t_end = time.monotonic() + 5.0
        kinds = []
        while time.monotonic() < t_end and zenoh.SampleKind.DELETE not in kinds:
            m = watcher.try_recv()
            if m is None:
                time.sleep(0.01)
            else:
                kinds.append(m.kind)
        assert zenoh.SampleKind.DELETE in kinds
    finally:
        sess.close()


def test_replies_and_publications_say_they_are_json(served):
    """A plain Zenoh client (no helper of the project's) reads the encoding of what the daemon
    sends: `application/json`, not the default `zenoh/bytes`."""
    s = served()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{s.port}"]))
    sess = zenoh.open(conf)
    p = f"standup/{s.robot_id}"
    try:
        subs = {name: sess.declare_subscriber(f"{p}/{name}") for name in ("state", "log", "faults")}

        def reply(key: str, payload: str | None = None) -> zenoh.Sample:
            [r] = list(sess.get(key, payload=payload, timeout=5.0))
            assert r.ok is not None, r.err
            return r.ok

        for key, payload in ((f"{p}/status", None), (f"{p}/cmd/arm", None), (f"{p}/cmd/arm", "[1]"),
                             (f"{p}/cmd/nonesuch", None), (f"{p}/cmd/estop", '{"reason": "encoding"}')):
            sample = reply(key, payload)
            assert sample.encoding == zenoh.Encoding.APPLICATION_JSON, (key, str(sample.encoding))
            assert isinstance(json.loads(sample.payload.to_string())["ok"], bool)
        for name, sub in subs.items():       # the e-stop above: a fault and log records follow
            sample = sub.recv()
            assert str(sample.encoding) == "application/json", (name, str(sample.encoding))
            assert isinstance(json.loads(sample.payload.to_string()), dict)
    finally:
        sess.close()


def test_estop_zero_torque_on_the_bus_within_two_ticks(served):
    s = served()
    for attempt in range(3):
        assert ctl(s, "controller", "pd_hold", "--hip-deg=-60", "--knee-deg=20")[0] == 0
        assert ctl(s, "arm")[0] == 0
        k0 = s.spine.k
        s.wait(lambda k0=k0: s.spine.k > k0 + 50)
        code, r = ctl(s, "estop", "--reason", f"test {attempt}")
        assert code == 0 and r["estop"] == "latched"
        k_arrival = r["tick_at_arrival"]
        s.wait(lambda: s.spine.sm.state is State.FAULT)
        s.wait(lambda k_arrival=k_arrival: s.bus.commands and s.bus.commands[-1][0] > k_arrival + 5)
        after = [c for c in s.bus.commands if c[0] >= k_arrival]
        before = [c for c in s.bus.commands if k0 < c[0] < k_arrival]
        assert before and all(en and (th, tk) != (0.0, 0.0) for _, _t, th, tk, en in before)   # the motors were driven
        k_zero = next(k for k, _t, th, tk, en in after if not en and th == 0.0 and tk == 0.0)
        assert k_zero - k_arrival <= 2, (k_arrival, k_zero)
        assert all(not en and th == 0.0 and tk == 0.0 for k, _t, th, tk, en in after if k >= k_zero)
        # the reason reaches FAULT unless the safety layer's own "e-stop" trip got there first
        assert s.spine.sm.fault_reason in (f"test {attempt}", "e-stop")
        assert ctl(s, "reset")[1]["state"] == "IDLE"


def test_bad_payloads_and_wrong_states_are_refused_and_change_nothing(served, tmp_path):
    s = served()
    (tmp_path / "weights").mkdir()
    weights = tmp_path / "weights" / "w.npz"
    weights.write_bytes(b"")
    requests = [
        ("arm", "{not json"),
        ("arm", "[1, 2]"),
        ("arm", '{"force": true}'),
        ("controller", '{"name": "pd_hold", "hip_deg": "minus sixty"}'),
        ("controller", '{"name": "pd_hold", "hip_deg": 400}'),
        ("controller", '{"name": "warp"}'),
        ("controller", '{"name": "damping", "b": 1, "gain": 2}'),
        ("start", '{"sequence_deg": [[-100, 20]]}'),                 # IDLE: start needs ARMED
        ("start", '{"sequence_deg": [[-100]]}'),
        ("stop", None),                                             # nothing running
        ("disarm", None),                                           # IDLE
        ("reset", None),                                            # no fault
        ("params", '{"torque_limit": 30.0}'),                        # above u_max
        ("params", '{"stale_ticks": 2.5}'),
        ("params", '{"soft_limit_deg": 170.0}'),                     # soft above hard
        ("fly", None),
        ("load", json.dumps({"name": "missing.npz"})),
        ("load", json.dumps({"name": weights.name})),
        ("save", json.dumps({"name": "nodir/w.npz"})),
        ("save", json.dumps({"name": "w2.npz"})),
    ]
    replies = raw_client(s, requests)
    assert len(replies) == len(requests)
    for (name, payload), r in zip(requests, replies):
        assert r["ok"] is False and r["error"], (name, payload, r)
    errors = [r["error"] for r in replies]
    assert "not JSON" in errors[0] and "JSON object" in errors[1] and "'force'" in errors[2]
    assert "'hip_deg'" in errors[3] and "number" in errors[3] and "out of range" in errors[4]
    assert "'warp'" in errors[5] and "'gain'" in errors[6]
    assert "not allowed in state IDLE" in errors[7] and "[hip_deg, knee_deg]" in errors[8]
    assert "stop is not allowed in state IDLE" in errors[9] and "disarm is not allowed in state IDLE" in errors[10]
    assert "reset is not allowed in state IDLE" in errors[11]
    assert "torque_limit" in errors[12] and "out of range" in errors[12] and "integer" in errors[13]
    assert "soft_limit_deg must be below" in errors[14] and "unknown command 'fly'" in errors[15]
    assert "no such file" in errors[16] and "not a readable weights file" in errors[17]
    assert "expected a file name" in errors[18] and "no learner loaded" in errors[19]
    assert not (tmp_path / "weights" / "w2.npz").exists()
    # nothing changed
    assert s.spine.sm.state is State.IDLE and s.spine.controller.name == "damping"
    assert s.spine.safety.config.torque_limit == 24.0 and s.spine.safety.config.stale_ticks == 5
    # while RUNNING, switching the controller is refused too (the session owns it)
    assert ctl(s, "arm")[0] == 0 and ctl(s, "start", SEQ)[0] == 0
    code, r = ctl(s, "controller", "zero")
    assert code == 1 and "not allowed in state RUNNING" in r["error"]
    assert s.spine.controller.name == "posture_sequence" and s.spine.sm.state is State.RUNNING
    # a good params command does change the limit, on the control thread, while running
    code, r = ctl(s, "params", "--torque-limit", "12")
    assert code == 0 and r["safety"]["torque_limit"] == 12.0 and s.spine.safety.config.torque_limit == 12.0


def test_estop_acts_on_a_malformed_payload(served):
    s = served()
    [r] = raw_client(s, [("estop", "{oops")])
    assert r["ok"] is True and "payload ignored" in r["warning"]
    s.wait(lambda: s.spine.sm.state is State.FAULT)


def test_load_weights_switch_to_learned_save_and_refuse_bad_files(served, tmp_path):
    import numpy as np

    from standup.config import default_path
    from standup.learning.hierarchy import HierarchicalAgent, HRLParams
    from standup.learning.weights import read_weights, robot_fingerprint, save_weights
    from standup.sim_bus.config import load_robot_config

    s = served()
    toml = default_path("robot.toml")
    fp = robot_fingerprint(load_robot_config(toml).model.path, toml)
    agent = HierarchicalAgent(robot(HRLParams()), np.random.default_rng(0))
    wdir = tmp_path / "weights"
    wdir.mkdir()
    good = save_weights(wdir / "good.npz", agent, fp, {"seed": 7})
    other = save_weights(wdir / "other_robot.npz", agent, "another robot")
    code, r = ctl(s, "controller", "learned")
    assert code == 1 and "no learner loaded" in r["error"]
    replies = raw_client(s, [("load", json.dumps({"name": "good.npz"}))])
    assert replies[0]["ok"] and replies[0]["extra"] == {"seed": 7}
    # a file of another robot is refused and the loaded learner stays
    replies = raw_client(s, [("load", json.dumps({"name": other.name}))])
    assert not replies[0]["ok"] and "another robot model" in replies[0]["error"]
    assert s.services.remote.learner.source == str(good)
    code, r = ctl(s, "controller", "learned")
    assert code == 0 and r["controller"]["name"] == "learned"
    # while it drives the robot, weights are neither replaced nor saved
    replies = raw_client(s, [("save", json.dumps({"name": "busy.npz"}))])
    assert not replies[0]["ok"] and "driving the robot" in replies[0]["error"]
    assert ctl(s, "controller", "damping")[0] == 0
    replies = raw_client(s, [("save", json.dumps({"name": "saved.npz"}))])
    assert replies[0]["ok"], replies
    meta, _ = read_weights(wdir / "saved.npz")
    assert meta["robot_fingerprint"] == fp and meta["extra"] == {"from": str(good)}


def test_save_and_load_stay_in_the_weights_directory_and_replace_only_weights(served, tmp_path):
    import numpy as np

    from standup.config import default_path
    from standup.learning.hierarchy import HierarchicalAgent, HRLParams
    from standup.learning.weights import read_weights, robot_fingerprint, save_weights
    from standup.sim_bus.config import load_robot_config

    s = served()
    wdir = tmp_path / "weights"
    wdir.mkdir()
    toml = default_path("robot.toml")
    fp = robot_fingerprint(load_robot_config(toml).model.path, toml)
    save_weights(wdir / "good.npz", HierarchicalAgent(robot(HRLParams()), np.random.default_rng(0)), fp)
    (wdir / "notes.npz").write_text("not weights")
    outside = tmp_path / "outside.npz"
    outside.write_text("outside")
    (wdir / "link.npz").symlink_to(outside)
    requests = [("load", json.dumps({"name": "good.npz"})),
                ("save", json.dumps({"name": "notes.npz"})),            # an unrelated file: kept
                ("save", json.dumps({"name": "link.npz"})),             # a link out: not followed
                ("load", json.dumps({"name": "link.npz"})),
                ("save", json.dumps({"name": "../outside.npz"})),
                ("save", json.dumps({"name": str(outside)})),
                ("save", json.dumps({"name": "plain"})),                # the extension is fixed
                ("save", json.dumps({"path": str(tmp_path / "x.npz")})),  # the old key
                ("save", json.dumps({"name": "new.npz"})),
                ("save", json.dumps({"name": "new.npz"}))]             # a weights file: replaced
    replies = raw_client(s, requests)
    ok = [r["ok"] for r in replies]
    assert ok == [True, False, False, False, False, False, False, False, True, True], replies
    assert "not a weights file: not replaced" in replies[1]["error"] and "not replaced" in replies[2]["error"]
    assert "no such file" in replies[3]["error"]
    assert all("expected a file name" in r["error"] for r in replies[4:7])
    assert "unknown payload key(s) 'path'" in replies[7]["error"]
    assert (wdir / "notes.npz").read_text() == "not weights" and outside.read_text() == "outside"
    assert read_weights(wdir / "new.npz")[0]["robot_fingerprint"] == fp
    assert sorted(p.name for p in tmp_path.iterdir() if p.suffix == ".npz") == ["outside.npz"]
