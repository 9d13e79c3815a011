"""Shared fixtures: the bundled robot config, and writing modified copies of it; which
addresses listen on a TCP port."""

from __future__ import annotations

import re
import shutil
import socket
from pathlib import Path

import pytest

from standup.config import default_path
from standup.sim_bus import planar  # noqa: F401  (compiles the physics step once, before any

# test starts a process that would otherwise compile it
# within its start-up timeout)
from standup.sim_bus.config import load_robot_config


@pytest.fixture(scope="session")
def robot_config():
    return load_robot_config()


@pytest.fixture
def config_copy(tmp_path: Path):
    """Copy the bundled robot.toml and robot.urdf into tmp_path; returns an editor
    `edit(file, pattern, replacement) -> Path` applying one regex substitution."""
    for name in ("robot.toml", "robot.urdf"):
        shutil.copy(default_path(name), tmp_path / name)

    def edit(name: str, pattern: str, replacement: str) -> Path:
        path = tmp_path / name
        text = path.read_text()
        new, n = re.subn(pattern, replacement, text, count=1, flags=re.M)
        assert n == 1, f"pattern {pattern!r} not found in {name}"
        path.write_text(new)
        return path

    edit.dir = tmp_path  # type: ignore[attr-defined]
    return edit


def tcp_listeners(port: int) -> set[str]:
    """The local IPv4 addresses with a TCP listener on `port` (from /proc/net/tcp)."""
    found = set()
    for row in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        local, state = row.split()[1], row.split()[3]
        addr, p = local.split(":")
        if state == "0A" and int(p, 16) == port:           # 0A: LISTEN
            found.add(socket.inet_ntoa(bytes.fromhex(addr)[::-1]))
    return found
