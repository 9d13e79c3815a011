"""cmd/calibrate over Zenoh from `standup ctl` in another process (daemon/sessions/calibration.py): refused
outside ARMED, then run on the simulated robot through the bus, its outcome waited for and
printed, stored, applied and shown in `status`. Real parts: Zenoh on loopback, the ctl process,
the loopback python-can bus and the simulated robot's nodes."""

from __future__ import annotations

import json
import math
import subprocess

import pytest

from standup.daemon.runtime.config import CalibrationConfig
from standup.daemon.sessions.calibration import calibration_path
from tests.remote.conftest import STANDUP, ctl


@pytest.mark.timeout(1800)
def test_ctl_calibrate_is_refused_when_idle_then_measures_stores_and_shows_it(served, tmp_path):
    # the nominal robot: its encoders and inclinometer are true, so the calibration finds ~0
    s = served(telemetry=False, calibration=CalibrationConfig(file=str(tmp_path / "cal" / "{robot_id}.json"),
                                                              seek_speed_deg_s=60.0, settle_time=0.5))
    code, reply = ctl(s, "calibrate")
    assert code == 1 and "calibrate is not allowed in state IDLE" in reply["error"], reply
    code, reply = ctl(s, "status")
    assert code == 0 and reply["status"]["calibration"]["state"] == "uncalibrated"
    assert ctl(s, "arm")[0] == 0
    p = subprocess.run([*STANDUP, "ctl", "calibrate", "--wait", "600", "--json", "--connect",
                        f"tcp/127.0.0.1:{s.port}", "--robot-id", s.robot_id], capture_output=True, text=True,
                       timeout=900)
    started, done = (json.loads(line) for line in p.stdout.strip().splitlines())
    assert p.returncode == 0 and started["ok"] and started["state"] == "RUNNING", (p.stdout, p.stderr)
    cal = done["calibration"]
    assert done["ok"] and cal["last"]["run"] == started["run"] and cal["last"]["outcome"] == "stored", cal
    assert cal["state"] == "calibrated" and abs(cal["hip_offset_deg"]) < 0.3 and abs(cal["knee_offset_deg"]) < 0.3
    assert abs(cal["pitch_bias_deg"]) < 0.2
    stored = json.loads(calibration_path(s.spine.cfg).read_text())
    assert stored["robot_id"] == s.robot_id and stored["hip_offset_deg"] == cal["hip_offset_deg"]
    assert s.spine.estimator.hip_offset == math.radians(cal["hip_offset_deg"])
    code, reply = ctl(s, "status")
    assert reply["status"]["calibration"] == cal and reply["status"]["state"] == "ARMED"
