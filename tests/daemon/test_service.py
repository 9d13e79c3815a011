"""config/standup.service: the keys systemd acts on, checked by parsing the unit, and the unit
verified by systemd itself where `systemd-analyze` exists."""

from __future__ import annotations

import configparser
import shlex
import shutil
import subprocess
from pathlib import Path

import pytest

from standup.daemon.cli import build_parser
from standup.daemon.runtime.config import load_daemon_config

UNIT = Path(__file__).resolve().parents[2] / "config" / "standup.service"


def parse_unit(path: Path) -> configparser.ConfigParser:
    # systemd units: no interpolation ($MAINPID, %i), case-sensitive keys, '#' and ';' comments
    cp = configparser.ConfigParser(strict=False, interpolation=None, comment_prefixes=("#", ";"),
                                   inline_comment_prefixes=None, empty_lines_in_values=False)
    cp.optionxform = str
    cp.read_string(path.read_text())
    return cp


def seconds(value: str) -> float:
    """A systemd time span in the forms this unit uses: "2", "2s", "500ms", "1min"."""
    for suffix, scale in (("ms", 1e-3), ("min", 60.0), ("s", 1.0)):
        if value.endswith(suffix):
            return float(value[: -len(suffix)]) * scale
    return float(value)


def test_unit_declares_notify_watchdog_restart_and_realtime_limits():
    unit = parse_unit(UNIT)
    assert set(unit.sections()) == {"Unit", "Service", "Install"}
    s = unit["Service"]
    assert s["Type"] == "notify" and s["NotifyAccess"] == "main"
    assert seconds(s["WatchdogSec"]) == 2.0
    assert s["Restart"] == "on-failure" and seconds(s["RestartSec"]) > 0
    assert s["KillSignal"] == "SIGTERM" and 0 < seconds(s["TimeoutStopSec"]) <= 30
    assert s["ExecReload"].split() == ["/bin/kill", "-HUP", "$MAINPID"]
    assert s["LimitRTPRIO"] == "99" and s["LimitMEMLOCK"] == "infinity"
    assert unit["Install"]["WantedBy"] == "multi-user.target"


def test_exec_start_runs_standup_daemon_with_a_config_the_cli_accepts():
    argv = shlex.split(parse_unit(UNIT)["Service"]["ExecStart"])
    assert argv[:2] == ["/usr/bin/env", "standup"]
    assert argv[2:4] == ["daemon", "--config"] and argv[4].endswith("daemon.toml")
    args = build_parser().parse_args(argv[2:])
    assert args.command == "daemon" and args.config == "/etc/standup/daemon.toml"


def test_watchdog_is_slower_than_the_daemons_stall_limit():
    # The daemon pings every WatchdogSec / 2 and stops once the loop has not ticked for
    # [systemd] max_stall: that must be noticed well before systemd's deadline.
    cfg, _ = load_daemon_config()
    assert cfg.systemd.max_stall < seconds(parse_unit(UNIT)["Service"]["WatchdogSec"]) / 2


def test_systemd_analyze_verify_accepts_the_unit(tmp_path):
    exe = shutil.which("systemd-analyze")
    if exe is None:
        pytest.skip("systemd-analyze is not installed here")
    unit = tmp_path / "standup.service"          # verify wants the unit's own name
    unit.write_text(UNIT.read_text())
    r = subprocess.run([exe, "verify", str(unit)], capture_output=True, text=True, timeout=60)
    out = r.stdout + r.stderr
    assert r.returncode == 0, out
    # verify only warns (exit 0) about unknown keys and sections: those are mistakes too
    assert "Unknown" not in out and "ignoring" not in out, out
