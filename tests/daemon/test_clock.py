"""The loop's clock: the learnt spin margin, absolute deadlines, and the real-time settings
that go with them (timer slack, the margin's bounds in config)."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

from standup.config.loader import ConfigError
from standup.daemon.runtime.clock import RealTimeClock, SpinMargin
from standup.daemon.runtime.config import load_daemon_config

US = 1e-6


def test_margin_stays_at_its_floor_when_sleeps_wake_on_time():
    m = SpinMargin(150 * US, 600 * US)
    for x in np.random.default_rng(0).uniform(0, 30 * US, 20_000):
        m.update(x)
    assert m.value == 150 * US
    assert m.q < 35 * US


def test_margin_learns_the_overshoots_99th_percentile():
    # Overshoots: mostly 50-100 us, 3 % of them 300-400 us. The 99th percentile is in the
    # late cluster, so the margin settles there (plus 20 us), below the cap.
    rng = np.random.default_rng(1)
    n = 60_000
    x = np.where(rng.random(n) < 0.03, rng.uniform(300, 400, n), rng.uniform(50, 100, n)) * US
    m = SpinMargin(150 * US, 600 * US)
    seen = [m.update(v) for v in x]
    p99 = np.percentile(x[n // 2:], 99)
    assert abs(m.q - p99) < 30 * US
    assert m.value == pytest.approx(m.q + 20 * US)
    assert np.mean(x[n // 2:] > m.q) == pytest.approx(0.01, abs=0.006)
    # it rises quickly (within 2 s of ticks) and never leaves its bounds
    assert seen[2000] > 250 * US
    assert min(seen) >= 150 * US and max(seen) <= 600 * US


def test_margin_is_capped_and_relaxes_when_the_machine_calms_down():
    m = SpinMargin(150 * US, 600 * US)
    for _ in range(5000):
        m.update(2000 * US)                 # every sleep a period late
    assert m.value == 600 * US
    for _ in range(60_000):
        m.update(10 * US)
    assert m.value == 150 * US


def test_equal_bounds_make_a_fixed_margin_and_bad_bounds_are_refused():
    m = SpinMargin(200 * US, 200 * US)
    assert [m.update(v) for v in (0.0, 1e-3, 5e-3)] == [200 * US] * 3
    with pytest.raises(ValueError, match="low <= high"):
        SpinMargin(300 * US, 200 * US)


def test_realtime_clock_keeps_absolute_deadlines_and_records_its_margin():
    clock = RealTimeClock(0.001, 150 * US, 600 * US)
    clock.start()
    t0 = clock.next - clock.dt
    for _ in range(200):
        clock.wait(0.0)
    # 200 deadlines 1 ms apart from the start, whatever each wake-up cost; a VM stall may
    # skip ticks, which are counted, never lost
    assert clock.next - t0 == pytest.approx(0.001 * (201 + clock.stats.overruns), abs=1e-9)
    assert time.perf_counter() >= clock.next - clock.dt
    s = clock.summary()
    assert s["ticks"] == 200 and 150 <= s["spin_us"] <= 600   # the margin stays in its configured range


def write_loop(tmp_path, **loop) -> str:
    text = "[loop]\n" + "".join(f"{k} = {v}\n" for k, v in loop.items())
    path = tmp_path / "daemon.toml"
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize("loop,needle", [({"spin_us": 500.0, "spin_max_us": 300.0}, "must not be below spin_us"),
                                         ({"spin_max_us": 1200.0}, "must not exceed the period"),
                                         ({"dt": 0.0005}, "set spin_max_us"),
                                         ({"spin_max_us": -1.0}, "spin_max_us")])
def test_bad_spin_bounds_stop_start_up_naming_file_and_key(tmp_path, loop, needle):
    path = write_loop(tmp_path, **loop)
    with pytest.raises(ConfigError) as e:
        load_daemon_config(path)
    msg = str(e.value)
    assert path in msg and "loop" in msg and needle in msg


def test_timer_slack_is_set_on_the_control_thread():
    code = ("from standup.daemon.runtime.config import load_daemon_config\n"
            "from standup.daemon.runtime.service import apply_realtime\n"
            "cfg, _ = load_daemon_config()\n"
            "before = open('/proc/self/timerslack_ns').read().strip()\n"
            "notes = apply_realtime(cfg)\n"
            "print(before, open('/proc/self/timerslack_ns').read().strip(), notes)\n")
    try:
        open("/proc/self/timerslack_ns").close()
    except OSError:
        pytest.skip("no /proc/self/timerslack_ns here (Linux 4.6+)")
    # a liveness bound only, for a host however busy (the import alone takes seconds there)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=280)
    assert out.returncode == 0, out.stderr
    before, after, notes = out.stdout.split(maxsplit=2)
    assert before == "50000" and after == "1" and "timer_slack" not in notes


def test_a_tick_too_long_to_sleep_after_lets_the_margin_come_down():
    # A 400-us tick in a 1-ms period leaves at most 600 us, less than any margin in
    # [700, 900] us, so no tick sleeps; the margin must still relax, or the loop would spin the
    # whole period for good. A late tick (a stalled host) only leaves less, so this holds on
    # any machine.
    clock = RealTimeClock(0.001, 700 * US, 900 * US)
    clock.margin = SpinMargin(700 * US, 900 * US, step=50 * US)
    clock.margin.q, clock.margin.value = 880 * US, 900 * US
    clock.start()
    values = []
    for _ in range(300):
        end = time.perf_counter() + 400 * US
        while time.perf_counter() < end:
            pass
        clock.wait(0.0)
        values.append(clock.margin.value)
    assert all(b <= a for a, b in zip(values, values[1:])), "the margin rose without a sleep"
    # 300 ticks without a sleep take q down by 300 * 50 / 99 = 152 us: 880 -> 728, margin 748.
    assert values[-1] == pytest.approx(748 * US, abs=1 * US)


def test_cap_spin_lowers_the_ceiling_never_below_the_floor():
    clock = RealTimeClock(0.001, 150 * US, 700 * US)
    clock.margin.value = 650 * US
    assert clock.cap_spin(500 * US) == 500 * US and clock.margin.value == 500 * US
    assert clock.cap_spin(100 * US) == 150 * US


def test_lockstep_ignores_the_spin_bounds_and_a_fixed_margin_may_fill_the_period(tmp_path):
    cfg, _ = load_daemon_config(write_loop(tmp_path, timing='"lockstep"', dt=0.0005))
    assert cfg.loop.dt == 0.0005
    cfg, _ = load_daemon_config(write_loop(tmp_path, spin_us=1000.0, spin_max_us=1000.0))
    assert cfg.loop.spin_max_us == 1000.0


def test_under_sched_fifo_the_daemon_spins_at_most_half_the_period(tmp_path):
    code = """
import dataclasses, logging, threading
from standup.daemon.runtime import service as dmain
from standup.drivers.bus import BusConfig, open_bus
from standup.sim_bus.nodes import SimNodes
from standup.sim_bus.robot import SimRobot
logging.basicConfig(level=logging.INFO)
bus = BusConfig(interface="loopback", channel="fifo")
prep = dmain.prepare(None, bus=bus, timing="realtime")
prep.cfg = dataclasses.replace(prep.cfg, realtime=dataclasses.replace(prep.cfg.realtime, sched_fifo_priority=10))
nodes = SimNodes(SimRobot(), open_bus(bus))
stop = threading.Event()
box = {}
def ready(spine):
    box["spine"] = spine
    threading.Timer(0.5, stop.set).start()
code = dmain.run_daemon(prep, stop=stop, spine_ready=ready, local=nodes)
m = box["spine"].clock.margin
print("RESULT", code, m.low * 1e6, m.high * 1e6)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=280, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    if "SCHED_FIFO 10:" in out.stderr:
        pytest.skip("SCHED_FIFO is not permitted here")
    code_, low, high = out.stdout.split("RESULT")[1].split()
    assert code_ == "0" and float(low) == 150.0 and float(high) == 500.0
    assert "spin margin capped at 500 us" in out.stderr
