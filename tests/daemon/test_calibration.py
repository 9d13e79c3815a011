"""The robot's calibration through the bus (daemon/sessions/calibration.py): the two perturbed robots of
the transfer test as they are configured (config/sim-real.toml's robot-real.toml,
config/sim-other.toml's robot-other.toml, each with its encoders' zero offsets, inclinometer
bias, latencies and, on the second, one frame in a hundred lost) are homed against their stops
by the daemon; the offsets and the bias it finds, stores and applies are checked against the
simulator's.
Real parts: the loopback python-can bus, the simulated robot's nodes, the spine in lockstep,
the calibration file on disk."""

from __future__ import annotations

import json
import math

import pytest

from standup.config import default_path
from standup.config.loader import ConfigError
from standup.daemon.cli.sim_config import load_sim_config
from standup.daemon.runtime.config import CalibrationConfig, DaemonConfig, LoopConfig
from standup.daemon.runtime.loop import RequestError, Spine
from standup.daemon.runtime.states import State
from standup.daemon.sessions.calibration import Calibrator, calibration_path
from standup.daemon.sessions.trials import SessionRunner
from standup.drivers.bus import BusConfig, open_bus
from standup.drivers.devices import InterfaceConfig, RobotInterface
from standup.sim_bus.nodes import SimNodes
from tests.daemon.conftest import request as on_control_thread
from tests.daemon.conftest import run_ticks

D = math.pi / 180.0
#: deg: what the daemon must recover (issue 14: offsets within 0.3 deg, the bias within 0.2)
OFFSET_TOL, BIAS_TOL = 0.3, 0.2
#: the perturbed robots: the encoders' zero offsets are their robot files' own
PERTURBED = ("sim-other.toml", "sim-real.toml")


def offsets_of(sim_toml: str) -> tuple[float, float]:
    """(hip, knee) deg: the robot's [sensors.encoder] zero_offset_deg, as configured."""
    return load_sim_config(default_path(sim_toml))[0].robot.sensors.encoder.zero_offset_deg


@pytest.mark.parametrize("sim_toml", PERTURBED)
def test_the_perturbed_robots_encoders_are_zeroed_off_by_a_few_degrees_each(sim_toml):
    hip, knee = offsets_of(sim_toml)
    assert 1.0 <= abs(hip) <= 5.0 and 1.0 <= abs(knee) <= 5.0 and hip != knee


@pytest.fixture
def daemon(request, tmp_path):
    """factory(sim_toml, **calibration changes) -> (spine, sim, runner, calibrator)."""
    made = []

    def factory(sim_toml: str, **changes):
        sim_cfg = load_sim_config(default_path(sim_toml))[0]
        bus = BusConfig(interface="loopback", channel=f"calib-{request.node.name}-{len(made)}")
        nodes = SimNodes(sim_cfg.make_robot(), open_bus(bus), sim_cfg.nodes)
        # The daemon's model is the nominal robot (daemon.toml's robot.toml), as a real robot's.
        cfg = DaemonConfig(loop=LoopConfig(timing="lockstep"),
                           calibration=CalibrationConfig(file=str(tmp_path / "cal" / "{robot_id}.json"), **changes))
        cpr = sim_cfg.robot.sensors.encoder.counts_per_rev
        iface = RobotInterface(open_bus(bus), InterfaceConfig(counts_per_rev=cpr, deadline=0.05, straggle=0.0),
                               local=nodes)
        spine = Spine(cfg, iface, cpr)
        runner = SessionRunner(spine)
        spine.on_tick.append(runner.on_tick)
        cal = Calibrator(cfg, default_path("daemon.toml").parent)
        cal.attach(spine, runner)
        made.append((spine, nodes))
        run_ticks(spine, 200, until=lambda s: s.state is State.IDLE)
        on_control_thread(spine, spine.arm)
        run_ticks(spine, 500)                       # the default damping: the lying robot stays at rest
        return spine, nodes, runner, cal

    yield factory
    for spine, nodes in made:
        nodes.port.close()
        spine.iface.close()


def calibrate(spine, runner, cal, watch=None):
    """cmd/calibrate's request on the control thread, then ticks until its outcome is known."""
    out = on_control_thread(spine, cal.request)
    assert out["state"] == "RUNNING" and runner.session is not None
    n, _ = run_ticks(spine, 200_000, until=lambda s: runner.session is None)
    assert cal.join(30.0)
    run_ticks(spine, 3)                             # the estimator takes a stored result between two ticks
    return n, out["run"], cal.last


# A run is about 41 simulated s (41,000 lockstep ticks): minutes on a busy machine.
@pytest.mark.timeout(1800)
@pytest.mark.parametrize("sim_toml", PERTURBED)
def test_calibration_recovers_the_offsets_and_the_bias_through_the_bus(daemon, sim_toml):
    hip_off, knee_off = offsets_of(sim_toml)
    spine, nodes, runner, cal = daemon(sim_toml)
    bias = nodes.robot.cfg.sensors.inclinometer.pitch_bias_deg
    before = spine.last.estimate
    truth = nodes.robot.truth()
    # uncalibrated, the estimate is off by the offsets and the bias
    assert abs(before.hip / D - truth.hip / D - hip_off) < 0.1 and abs(before.knee / D - truth.knee / D - knee_off) < 0.1
    commands = []
    spine.on_tick.append(lambda s: commands.append((s.controller, s.command.tau_hip, s.command.tau_knee)))
    n, run, last = calibrate(spine, runner, cal)
    assert last["run"] == run and last["outcome"] == "stored", last
    errors = (last["hip_offset_deg"] - hip_off, last["knee_offset_deg"] - knee_off, last["pitch_bias_deg"] - bias)
    print(f"{sim_toml}: {n / 1000:.1f} s; found hip {last['hip_offset_deg']:+.3f} (true {hip_off:+.2f}), knee "
          f"{last['knee_offset_deg']:+.3f} ({knee_off:+.2f}), pitch bias {last['pitch_bias_deg']:+.3f} ({bias:+.2f}) deg; "
          f"errors {', '.join(f'{e:+.3f}' for e in errors)} deg")
    assert abs(errors[0]) < OFFSET_TOL and abs(errors[1]) < OFFSET_TOL and abs(errors[2]) < BIAS_TOL
    # lying at rest still, the session ended with zero torque, back to ARMED with the damping
    truth = nodes.robot.truth()
    assert truth.theta_m > 70 * D and max(abs(truth.pitch_rate), abs(truth.hip_rate), abs(truth.knee_rate)) < 0.05
    session = [c for c in commands if c[0] == "calibration"]
    assert session[-1][1:] == (0.0, 0.0) and max(max(abs(c[1]), abs(c[2])) for c in session) <= 4.0 + 1e-9
    assert spine.sm.state is State.ARMED and spine.controller.name == "damping"
    # applied: the estimate is the truth now, within the tolerances (and the noise)
    run_ticks(spine, 300)
    e, truth = spine.last.estimate, nodes.robot.truth()
    assert abs(e.hip - truth.hip) / D < OFFSET_TOL and abs(e.knee - truth.knee) / D < OFFSET_TOL
    assert abs(e.pitch - truth.pitch) / D < BIAS_TOL + 0.6          # one sample: the noise's 3 sigma
    s = spine.status()["calibration"]
    assert s["state"] == "calibrated" and s["hip_offset_deg"] == last["hip_offset_deg"]
    # stored, atomically, per robot: a daemon starting now loads it
    path = calibration_path(spine.cfg)
    stored = json.loads(path.read_text())
    assert path.name == "standup.json" and stored["hip_offset_deg"] == last["hip_offset_deg"]
    assert not list(path.parent.glob(".*.tmp"))
    again = Calibrator(spine.cfg, default_path("daemon.toml").parent)
    assert again.current is not None and again.current.pitch_bias_deg == last["pitch_bias_deg"]


def test_calibrate_is_refused_unless_armed_and_lying_at_rest(daemon, tmp_path):
    spine, nodes, runner, cal = daemon("sim-real.toml")
    on_control_thread(spine, spine.disarm)
    with pytest.raises(RequestError, match="needs ARMED"):
        on_control_thread(spine, cal.request)
    on_control_thread(spine, spine.arm)
    nodes.robot.set_state([0.0, 5e-4, 0.0, 0.0, 0.0])         # standing straight
    run_ticks(spine, 300)
    with pytest.raises(RequestError, match="lying on its front at rest"):
        on_control_thread(spine, cal.request)
    # nothing changed: no session, no file, the estimator uncalibrated
    assert runner.session is None and spine.sm.state is State.ARMED and cal.last is None
    assert not calibration_path(spine.cfg).exists() and spine.estimator.hip_offset == 0.0
    assert spine.status()["calibration"]["state"] == "uncalibrated"


@pytest.mark.timeout(1800)
def test_an_implausible_measurement_is_refused_naming_what_and_changes_nothing(daemon):
    # the robot's hip offset (sim-real: +3 deg) is beyond a bound below it: measured, refused,
    # nothing stored
    hip = offsets_of("sim-real.toml")[0]
    spine, nodes, runner, cal = daemon("sim-real.toml", max_offset_deg=abs(hip) - 1.0)
    _, run, last = calibrate(spine, runner, cal)
    assert last["run"] == run and last["outcome"] == "refused", last
    assert last["reason"].startswith(f"hip_offset_deg: {hip:.0f}.") and "max_offset_deg" in last["reason"]
    assert not calibration_path(spine.cfg).exists()
    assert (spine.estimator.hip_offset, spine.estimator.knee_offset, spine.estimator.pitch_bias) == (0.0, 0.0, 0.0)
    assert spine.sm.state is State.ARMED and spine.status()["calibration"]["state"] == "uncalibrated"


GOOD = {"format": "standup-calibration", "version": 1, "robot_id": "standup", "time": "20260101T000000Z",
        "hip_offset_deg": 3.0, "knee_offset_deg": -2.5, "pitch_bias_deg": 1.5, "measured": {}}


@pytest.mark.parametrize("change, key, message", [
    ({"hip_offset_deg": 17.0}, "hip_offset_deg", "17.00 deg is implausible (beyond +-15 deg"),
    ({"pitch_bias_deg": -6.0}, "pitch_bias_deg", "-6.00 deg is implausible (beyond +-5 deg"),
    ({"robot_id": "other"}, "robot_id", "the calibration of robot 'other'"),
    ({"knee_offset_deg": "2"}, "knee_offset_deg", "expected a number"),
    ({"extra": 1}, "extra", "unknown key"),
    ({"format": "weights"}, "format", "is not one of standup-calibration"),
])
def test_a_bad_calibration_file_stops_start_up_naming_file_and_key(tmp_path, change, key, message):
    cfg = DaemonConfig(calibration=CalibrationConfig(file=str(tmp_path / "{robot_id}.json")))
    path = tmp_path / "standup.json"
    path.write_text(json.dumps(GOOD | change))
    with pytest.raises(ConfigError) as e:
        Calibrator(cfg, default_path("daemon.toml").parent)
    assert e.value.file == str(path) and e.value.key == key and message in e.value.message, str(e.value)
    path.write_text('{"format": ')
    with pytest.raises(ConfigError, match="not valid JSON") as e:
        Calibrator(cfg, default_path("daemon.toml").parent)
    assert e.value.file == str(path)
    path.write_text(json.dumps(GOOD))                       # a good one loads
    assert Calibrator(cfg, default_path("daemon.toml").parent).current.knee_offset_deg == -2.5


def test_standup_daemon_does_not_start_on_an_implausible_calibration_file(capsys, tmp_path):
    from standup.daemon.cli import main
    cal = tmp_path / "cal.json"
    cal.write_text(json.dumps(GOOD | {"knee_offset_deg": -20.0}))
    toml = tmp_path / "daemon.toml"
    toml.write_text(f'robot = "{default_path("robot.toml")}"\n[zenoh]\nenabled = false\n[telemetry]\nenabled = false\n'
                    f'[calibration]\nfile = "{cal}"\n')
    assert main(["daemon", "--config", str(toml)]) == 2
    err = capsys.readouterr().err
    assert f"{cal}: knee_offset_deg: -20.00 deg is implausible" in err, err
