"""Bad command-line input stops `standup` before anything is opened, with a message naming
what was wrong: a config file that is not there, a --port that is no UDP port or belongs to
no udp_multicast bus, a --channel that is no multicast group."""

from __future__ import annotations

import pytest

from standup.daemon.cli import main


def error(capsys, *argv: str) -> str:
    """standup's exit code must be 2; its stderr."""
    try:
        code = main(list(argv))
    except SystemExit as e:               # argparse's own refusals
        code = e.code
    assert code == 2
    return capsys.readouterr().err


@pytest.mark.parametrize("argv", [["daemon"], ["sim"], ["run"], ["run", "--sim-config"], ["demo"],
                                  ["ctl", "status"]])
def test_a_missing_config_file_is_said_plainly(capsys, tmp_path, argv):
    absent = tmp_path / "absent.toml"
    err = error(capsys, *argv, *([] if argv[-1] == "--sim-config" else ["--config"]), str(absent))
    assert err.strip() == f"standup {argv[0]}: config file not found: {absent}", err


@pytest.mark.parametrize("sub", ["daemon", "sim"])
@pytest.mark.parametrize("flags, says", [
    (["--port", "0"], "argument --port: expected a UDP port 1-65535, got '0'"),
    (["--port", "65536"], "argument --port: expected a UDP port 1-65535, got '65536'"),
    (["--port", "many"], "argument --port: expected a UDP port 1-65535, got 'many'"),
    (["--interface", "virtual", "--port", "43120"], "--port: only udp_multicast has a port (the interface is virtual)"),
    (["--interface", "udp_multicast", "--channel", "10.0.0.1", "--port", "43120"],
     "--channel: '10.0.0.1' is not a multicast address"),
])
def test_bus_flags_are_checked_and_named(capsys, sub, flags, says):
    assert says in error(capsys, sub, *flags)
