"""The test-rig channel: the Python API on the simulated nodes, and the same over Zenoh."""

from __future__ import annotations

import socket

import pytest
import zenoh

from standup.drivers.protocol import DEG, DriverFault
from standup.sim_bus.rig import RigConfig, RigServer, rig_request, zenoh_config


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run(ri, n, tau=(0.0, 0.0)):
    out = []
    for _ in range(n):
        out.append(ri.tick())
        ri.send_command(*tau, True)
    return out


def test_python_api_pause_resume_reset_truth(link) -> None:
    ri, nodes = link()
    start = nodes.truth()
    run(ri, 100, (-3.0, 2.0))
    moved = nodes.truth()
    assert abs(moved.hip - start.hip) > 1 * DEG and moved.tau == (-3.0, 2.0)
    nodes.pause()
    run(ri, 50, (-3.0, 2.0))
    assert nodes.truth().t == moved.t and nodes.truth().hip == moved.hip   # frozen
    assert all(r.complete for r in run(ri, 5))                             # still answering SYNC
    nodes.resume()
    run(ri, 10)
    assert nodes.truth().t > moved.t
    nodes.reset()
    assert nodes.truth().hip == start.hip and nodes.truth().t == start.t
    assert nodes.applied_torque == (0.0, 0.0)
    with pytest.raises(ValueError):
        nodes.set_params(no_such_thing=1.0)


def test_zenoh_rig_keys(link) -> None:
    ri, nodes = link()
    port = free_port()
    server = RigServer(nodes, RigConfig(robot_id="r1", listen=(f"tcp/127.0.0.1:{port}",)))
    client = zenoh.open(zenoh_config("peer", connect=[f"tcp/127.0.0.1:{port}"]))
    try:
        run(ri, 50, (-3.0, 2.0))
        truth = rig_request(client, "r1", "truth")
        assert truth["ok"] and truth["truth"]["tau"] == [-3.0, 2.0]
        assert rig_request(client, "r1", "pause") == {"ok": True} and nodes.paused
        assert rig_request(client, "r1", "resume") == {"ok": True} and not nodes.paused
        assert rig_request(client, "r1", "reset") == {"ok": True}
        assert rig_request(client, "r1", "truth")["truth"]["t"] == 0.0
        assert rig_request(client, "r1", "set_params", {"viscous": {"hip": 0.5}}) == {"ok": True}
        bad = rig_request(client, "r1", "set_params", {"no_such_thing": 1})
        assert bad["ok"] is False and "no_such_thing" in bad["error"]
        assert rig_request(client, "r1", "inject",
                           {"device": "motor_driver", "kind": "driver_fault", "count": 20})["ok"]
        readings = run(ri, 15, (1.0, 1.0))
        assert readings[-1].driver.faults & DriverFault.HARDWARE
        stats = rig_request(client, "r1", "stats")["stats"]
        assert stats["faults"]["motor_driver"]["driver_fault"] == 15
        assert rig_request(client, "r1", "inject", {"device": "nose", "kind": "drop"})["ok"] is False
        [reply] = list(client.get("standup-rig/r1/stats", timeout=5.0))
        assert reply.ok.encoding == zenoh.Encoding.APPLICATION_JSON     # not the default zenoh/bytes
    finally:
        client.close()
        server.close()
