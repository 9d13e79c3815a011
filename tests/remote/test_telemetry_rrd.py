"""Rerun telemetry: the control thread's share is a bounded append; a session's .rrd holds the
expected entities at the expected rates on the time and tick timelines, only fields that exist,
the robot as its URDF moved by per-tick transforms, the trials of a learning session, and a
blueprint. Every check reads a real .rrd back (RrdReader's chunks as Arrow record batches)."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import rerun as rr

from standup.config import default_path
from standup.daemon.controllers.base import PDHold
from standup.daemon.controllers.learned import LearnerStore
from standup.daemon.runtime.config import LearningConfig, TelemetryConfig
from standup.daemon.runtime.states import State
from standup.daemon.sessions.session import LearningSession, prepare_session
from standup.daemon.sessions.trials import SessionRunner
from standup.daemon.telemetry.publish import Telemetry
from standup.daemon.telemetry.recording import ROBOT_FRAME
from standup.drivers.kinematics import Kinematics
from tests.daemon.conftest import QUICK_RESET, request, run_ticks
from tests.remote.conftest import ctl
from tests.robot_constants import robot


def rrd_rows(path) -> dict[str, int]:
    rows: dict[str, int] = {}
    for chunk in rr.chunk.RrdReader(str(path)).stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    return rows


def rrd_times(path, entity: str) -> np.ndarray:
    ts = [np.asarray(c.to_record_batch().column("time").to_numpy(), dtype=np.int64)
          for c in rr.chunk.RrdReader(str(path)).stream() if c.entity_path == entity]
    return np.sort(np.concatenate(ts)) * 1e-9


def rrd_column(path, entity: str, column: str, index: str = "tick") -> tuple[np.ndarray, list]:
    """(index values, the column's values) of every temporal row of `entity`, in index order."""
    idx: list = []
    vals: list = []
    for c in rr.chunk.RrdReader(str(path)).stream():
        if c.entity_path == entity and not c.is_static:
            rb = c.to_record_batch()
            idx += rb.column(index).to_pylist()
            vals += rb.column(column).to_pylist()
    order = np.argsort(np.asarray(idx), kind="stable")
    return np.asarray(idx)[order], [vals[i] for i in order]


def rrd_static(path) -> dict[str, set[str]]:
    """Entity path -> the component columns it has statically (logged once, for all times)."""
    out: dict[str, set[str]] = {}
    for c in rr.chunk.RrdReader(str(path)).stream():
        if c.is_static:
            out.setdefault(c.entity_path, set()).update(
                f.name for f in c.to_record_batch().schema if ":" in f.name)
    return out


def matrix(translation, quaternion) -> np.ndarray:
    """The 4x4 pose of a Transform3D row (translation, xyzw quaternion)."""
    x, y, z, w = quaternion
    m = np.eye(4)
    m[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    m[:3, 3] = translation
    return m


def test_a_full_queue_drops_rows_and_counts_them(hil, tmp_path):
    spine, _ = hil()
    tel = Telemetry(TelemetryConfig(queue=100), "q", tmp_path / "q.rrd")
    tel._spine, tel._stats = spine, spine.clock.stats          # attached without its thread: nobody drains
    snap = spine.tick()
    n = 20_000
    for _ in range(n):
        tel.on_tick(snap)
    assert len(tel.rows) == 100 and tel.stats.queued == 100 and tel.stats.dropped == n - 100
    tel.close()


def test_session_rrd_entities_rates_and_blueprint(served):
    s = served()
    assert ctl(s, "controller", "pd_hold", "--hip-deg=-30", "--knee-deg=10")[0] == 0
    assert ctl(s, "arm")[0] == 0
    k0 = s.spine.k
    s.wait(lambda: s.spine.k > k0 + 1500)
    status = ctl(s, "status")[1]["status"]
    assert status["telemetry"]["path"] == str(s.rrd) and status["telemetry"]["dropped"] == 0
    s.close()
    tel = s.services.telemetry
    rows = rrd_rows(s.rrd)
    n = rows["/state/hip"]
    assert n == tel.stats.recorded and n >= k0 + 1400          # one row per 1 ms tick once the estimate is valid
    for name in ("knee", "pitch", "theta_m", "hip_rate", "tau_hip", "tau_knee", "enable",
                 "cycle_us", "lateness_us", "latency_us"):
        assert rows[f"/state/{name}"] == n, name
    for entity in ("/robot/joints/link3", "/robot/joints/knee", "/robot/joints/hip", "/robot/com"):
        assert rows[entity] == n, entity                       # the robot moved on every recorded tick
    # the goal exists only while pd_hold is active (not under the initial damping controller)
    assert 1400 <= rows["/state/subgoal_hip"] < n and rows["/state/subgoal_knee"] == rows["/state/subgoal_hip"]
    # no learner: no TD error or value entity at all (nothing faked)
    assert "/state/td_error" not in rows and "/state/value" not in rows
    assert rows["/events/state"] >= 3                          # INIT->IDLE, IDLE->ARMED, ->SHUTDOWN
    t = rrd_times(s.rrd, "/state/hip")
    assert np.allclose(np.diff(t), 1e-3)                       # 1 kHz on the "time" timeline
    k, _ = rrd_column(s.rrd, "/state/hip", "Scalars:scalars")
    assert np.all(np.diff(k) == 1) and np.allclose(k * 1e-3, t)     # and tick by tick on "tick"
    tg = rrd_times(s.rrd, "/state/subgoal_hip")
    assert np.allclose(np.diff(tg), 1e-3)
    # the blueprint is stored and `rerun rrd verify` accepts the file
    kinds = [b.kind for b in rr.chunk.RrdReader(str(s.rrd)).blueprints()]
    assert "blueprint" in kinds
    exe = os.path.join(os.path.dirname(sys.executable), "rerun")
    p = subprocess.run([exe, "rrd", "verify", str(s.rrd)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr


def test_the_robot_is_its_urdf_moved_by_per_tick_transforms(hil, tmp_path):
    """The URDF as Rerun's loader reads it, once, with view coordinates; the knee, hip and base
    transforms on every recorded tick follow the estimate, and composed as the viewer composes
    them they put the head where the daemon's kinematics (Pinocchio) puts it."""
    spine, _ = hil()
    tel = Telemetry(TelemetryConfig(every=1), "u", tmp_path / "u.rrd")
    tel.attach(spine)
    run_ticks(spine, 200, until=lambda s: s.state is State.IDLE)
    request(spine, spine.arm)
    request(spine, lambda: spine.switch(PDHold(math.radians(-40.0), math.radians(20.0))))
    run_ticks(spine, 500)
    tel.close()
    path = tmp_path / "u.rrd"
    static = rrd_static(path)
    assert "ViewCoordinates:xyz" in static["/robot"]
    # the loader's entities, logged once: the robot in its root link's frame, each link's visuals
    assert static["/robot/standup"] == {"CoordinateFrame:frame"}
    for link in ("link3", "link2", "link1"):
        assert "Boxes3D:half_sizes" in static[f"/robot/standup/visual_geometries/{link}/visual_0"], link
    assert not any(e.startswith("/robot/standup") for e in rrd_rows(path).keys() - static.keys())
    k, pitch = rrd_column(path, "/state/pitch", "Scalars:scalars")
    _, hip = rrd_column(path, "/state/hip", "Scalars:scalars")
    _, knee = rrd_column(path, "/state/knee", "Scalars:scalars")
    pitch, hip, knee = (np.array([v[0] for v in x]) for x in (pitch, hip, knee))
    assert len(k) >= 500 and np.ptp(hip) > math.radians(20) and np.ptp(knee) > math.radians(10)
    poses = {}
    for name, parent, child in (("link3", ROBOT_FRAME, "link3"), ("knee", "link3", "link2"), ("hip", "link2", "link1")):
        entity = f"/robot/joints/{name}"
        kj, q = rrd_column(path, entity, "Transform3D:quaternion")
        _, tr = rrd_column(path, entity, "Transform3D:translation")
        assert np.array_equal(kj, k), name                     # on the same ticks as the state
        assert rrd_column(path, entity, "Transform3D:parent_frame")[1][0] == [parent]
        assert rrd_column(path, entity, "Transform3D:child_frame")[1][0] == [child]
        poses[name] = [matrix(t[0], r[0]) for t, r in zip(tr, q)]
    kin = Kinematics()
    head = kin.model.frames[kin.model.getFrameId("head")].placement.translation      # in link1
    for i in range(0, len(k), 25):
        # the joints' rotations are their angles about -y (the URDF's axes), the base's the pitch about +y
        for name, angle in (("knee", -knee[i]), ("hip", -hip[i]), ("link3", pitch[i])):
            r = poses[name][i][:3, :3]
            assert r[0, 2] == pytest.approx(math.sin(angle), abs=1e-6), (name, i)
        cx, cz = kin.com_offset(pitch[i], hip[i], knee[i])
        m = poses["link3"][i] @ poses["knee"][i] @ poses["hip"][i]
        got = m[:3, :3] @ head + m[:3, 3]
        want = kin.data.oMf[kin.model.getFrameId("head")].translation
        toe, heel = (kin.data.oMf[kin.model.getFrameId(n)].translation for n in ("toe", "heel"))
        want = want - 0.5 * (toe + heel)                         # foot centre at the origin
        assert got == pytest.approx(want, abs=1e-6), i
    _, com = rrd_column(path, "/robot/com", "Points3D:positions")
    _, theta_m = rrd_column(path, "/state/theta_m", "Scalars:scalars")
    i = len(k) - 1
    cx, cz = kin.com_offset(pitch[i], hip[i], knee[i])
    assert com[i][0] == pytest.approx([cx, 0.0, cz], abs=1e-6)
    assert theta_m[i][0] == pytest.approx(kin.theta_m(pitch[i], hip[i], knee[i]), abs=1e-9)


def test_a_learning_sessions_trials_are_entities_of_the_daemons_recording(hil, tmp_path):
    """Each trial's result, published to the session's listeners, becomes trials/... rows of the
    daemon's own recording at the tick the trial ended: index, outcome, the sub-goal sequence."""
    spine, _ = hil()
    tel = Telemetry(TelemetryConfig(every=10), "s", tmp_path / "s.rrd")
    tel.attach(spine)
    run_ticks(spine, 200, until=lambda s: s.state is State.IDLE)
    store = LearnerStore(default_path("robot.toml"))
    store.load(default_path("demo-weights.npz"), spine.controller)
    cfg = LearningConfig(sessions_dir=str(tmp_path / "sessions"), learn=False, sigma1=0.0, sigma2=0.0,
                         m1=0, m2=1, stop_after_successes=0, **QUICK_RESET)
    session = LearningSession(prepare_session(store, cfg), store, cfg, trials=2)
    runner = SessionRunner(spine)
    spine.on_tick.append(runner.on_tick)
    runner.listeners.append(tel.trial)                 # as daemon.remote.server.Services wires it
    request(spine, spine.arm)
    request(spine, lambda: (session.begin(spine.controller, spine.k, spine.last.readings.t), runner.start(session)))
    run_ticks(spine, 200_000, until=lambda s: runner.session is None)
    assert runner.session is None and session.writer.join(10.0)
    tel.close()
    rows = [json.loads(line) for line in (session.directory / "trials.jsonl").read_text().splitlines()]
    assert [r["trial"] for r in rows] == [1, 2]
    path = tmp_path / "s.rrd"
    assert len(rr.chunk.RrdReader(str(path)).recordings()) == 1      # the daemon's run and its trials: one recording
    k, index = rrd_column(path, "/trials/index", "Scalars:scalars")
    assert list(k) == [r["tick_end"] for r in rows] and [v[0] for v in index] == [1, 2]
    kt, text = rrd_column(path, "/trials/outcome", "TextLog:text")
    assert list(kt) == list(k)
    for r, line in zip(rows, text):
        assert line[0].startswith(f"trial {r['trial']}: {r['outcome']}, {r['achieved']} of {r['subgoals']} sub-goals")
    _, seq = rrd_column(path, "/trials/subgoals", "TextLog:text")
    for r, line in zip(rows, seq):
        assert line[0] == " > ".join("(" + ", ".join(f"{v:g}" for v in p) + ")" for p in r["path"])
    assert np.allclose(rrd_times(path, "/trials/index"), k * 1e-3)      # and at t = k dt on "time"
    _, chosen = rrd_column(path, "/trials/chosen", "Scalars:scalars")
    assert [v[0] for v in chosen] == [r["subgoals"] for r in rows]


def test_every_nth_tick(hil, tmp_path):
    spine, _ = hil()
    tel = Telemetry(TelemetryConfig(every=10), "n", tmp_path / "n.rrd")
    tel.attach(spine)
    run_ticks(spine, 20)
    request(spine, lambda: spine.switch(PDHold(0.0, 0.0)))
    run_ticks(spine, 1000)
    tel.close()
    rows = rrd_rows(tmp_path / "n.rrd")
    assert rows["/state/hip"] == tel.stats.recorded and 95 <= rows["/state/hip"] <= 102
    assert np.allclose(np.diff(rrd_times(tmp_path / "n.rrd", "/state/hip")), 10e-3)
    k, _ = rrd_column(tmp_path / "n.rrd", "/robot/joints/knee", "Transform3D:quaternion")
    assert np.all(np.diff(k) == 10) and np.all(k % 10 == 0)
    assert math.isclose(tel.stats.queued, 102, abs_tol=1)      # only every 10th tick leaves the control thread


def test_learned_controller_streams_td_error_and_value(hil, tmp_path):
    from standup.daemon.controllers.learned import LearnedController
    from standup.learning.hierarchy import HierarchicalAgent, HRLParams

    spine, _ = hil()
    tel = Telemetry(TelemetryConfig(every=1), "l", tmp_path / "l.rrd")
    tel.attach(spine)
    run_ticks(spine, 20)
    agent = HierarchicalAgent(robot(HRLParams()), np.random.default_rng(0))
    request(spine, lambda: spine.switch(LearnedController(agent)))
    request(spine, spine.arm)
    run_ticks(spine, 600)
    tel.close()
    rows = rrd_rows(tmp_path / "l.rrd")
    assert rows["/state/td_error"] >= 590 and rows["/state/value"] == rows["/state/td_error"]
    assert rows["/state/subgoal_hip"] == rows["/state/td_error"]
    assert math.isfinite(agent.last_td_error) and agent.last_value <= 0.5     # rewards are <= 0 so far


def test_a_writer_that_dies_loses_rows_never_the_loop(served):
    s = served()
    tel = s.services.telemetry
    s.wait(lambda: tel.stats.batches >= 3)
    os.kill(tel.writer.proc.pid, signal.SIGKILL)
    tel.writer.proc.wait(10)
    k0 = s.spine.k
    s.wait(lambda: tel.stats.lost > 0 and s.spine.k > k0 + 500)
    status = ctl(s, "status")[1]["status"]
    assert status["state"] == "IDLE" and status["telemetry"]["lost"] > 0
    assert "writer gone" in status["telemetry"]["writer_error"]
    s.close()                                   # returns: nothing waits for the dead writer
    assert tel.stats.recorded + tel.stats.lost <= tel.stats.queued and tel.stats.dropped == 0


def test_a_stuck_writer_is_killed_at_close_and_the_daemon_stops(served):
    # A writer that takes no more rows (stopped here): the pipe fills, the telemetry thread
    # blocks on it, the queue fills and drops rows; close() still returns, killing the writer.
    s = served()
    tel = s.services.telemetry
    s.wait(lambda: tel.stats.batches >= 2)
    pid = tel.writer.proc.pid
    os.kill(pid, signal.SIGSTOP)
    try:
        k0 = s.spine.k
        s.wait(lambda: s.spine.k > k0 + 2000)          # ~300 KB of rows: more than a pipe holds
        assert ctl(s, "status")[1]["status"]["state"] == "IDLE"
        t0 = time.monotonic()
        s.close()
        assert time.monotonic() - t0 < 20              # 5 s by design; a hang would be forever
        assert tel.writer.proc.returncode == -signal.SIGKILL and "killed" in tel.writer.error
    finally:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def test_the_writer_ends_the_recording_on_a_truncated_message(tmp_path):
    # The daemon killed in the middle of a write: half a message, then the end of input. The rows
    # before it are in a complete file, and the writer exits normally.
    import pickle

    from standup.daemon.telemetry.publish import SCALARS
    from standup.daemon.telemetry.writer import ROW, Sinks
    path = tmp_path / "t.rrd"
    proc = subprocess.Popen([sys.executable, "-m", "standup.daemon.telemetry.writer"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    sinks = Sinks(str(path), "", 0, "standup-t", str(default_path("robot.urdf")))
    pickle.dump(("open", sinks, SCALARS), proc.stdin)
    proc.stdin.flush()
    assert pickle.load(proc.stdout)[0] == "ready"
    rows = [(k * 1e-3, k, 0.1, -0.2, 0.3) + (0.0,) * (len(ROW) - 5) for k in range(50)]
    pickle.dump(("rows", rows, {"td_error": ([0.0, 0.001], [0, 1], [0.5, 0.25])}), proc.stdin)
    # a posture trial's result, then a session's end between trials (no trial number)
    pickle.dump(("trial", 0.01, 10, {"session": "posture_trial", "trial": 1, "outcome": "completed", "tick": 10,
                                     "duration": 0.5, "subgoal_index": 2, "subgoals": 2}), proc.stdin)
    pickle.dump(("trial", 0.02, 20, {"session": "learning", "outcome": "stopped", "reason": "stop requested",
                                     "trials": 4}), proc.stdin)
    pickle.dump(("bogus",), proc.stdin)                # an unknown message: skipped, not fatal
    pickle.dump(("rows", [r[:5] for r in rows], {}), proc.stdin)      # rows of the wrong length: skipped
    pickle.dump(("rows", rows[:10], {}), proc.stdin)
    whole = pickle.dumps(("rows", rows, {}))
    proc.stdin.write(whole[: len(whole) // 2])
    proc.stdin.close()
    assert proc.wait(30) == 0
    counts = rrd_rows(path)
    assert counts["/state/hip"] == 60 and counts["/robot/joints/knee"] == 60 and counts["/state/td_error"] == 2
    assert counts["/trials/index"] == 1 and counts["/events/session"] == 1 and "/trials/subgoals" not in counts
    [line] = rrd_column(path, "/trials/outcome", "TextLog:text")[1]
    assert line == ["trial 1: completed, 2 of 2 sub-goals, 0.50 s"]
    exe = os.path.join(os.path.dirname(sys.executable), "rerun")
    p = subprocess.run([exe, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
