"""README.md as a newcomer follows it: every shell block they run, run as written, in README order.

Each fenced block of README.md, other than ```text (the diagram), carries a marker in the HTML
comment before it, saying how it runs:

    <!-- readme-test: skip (why) -->          not run here; the README says why
    <!-- readme-test: run -->                 runs to its end and exits 0 (```python: by .venv/bin/python)
    <!-- readme-test: background until "TEXT" -->
                                              runs until stopped (the demo, a viewer): started, its
                                              output awaited until TEXT, then the signal a terminal's
                                              Ctrl-C sends, SIGINT (`then SIGTERM`: that one)
    <!-- readme-test: transcript -->          `$ command` lines, each followed by what it prints

Options: `exits N` (its exit status, 0 unless said; a transcript's last command, the others exit
0), `expect "TEXT"` (the whole output holds TEXT), `listens ADDR:PORT` (a background block's TCP
listener there once its line has come, and none on the port's other IPv4 addresses).

Not rerun: the test command's block (`<!-- test-command -->`, which .ci/run takes) is this suite
itself, and the install that begins the main job's block (`python3 -m venv .venv && .venv/bin/pip
install -e . && ...`, INSTALL) is what that command has just done: the blocks run with the
suite's own venv as `.venv`, from the command after the install.

Where: a scratch directory holding the checkout's top-level files and folders as symlinks, and
`.venv` as a symlink to the running venv. The commands read the checkout as written (config/,
bench/, .venv/bin/...), and what they write (runs/, my/) lands in the scratch directory, not in
the checkout. The blocks use fixed ports and a fixed multicast group as written (the daemon's
Zenoh 7447, the viewer's 9090 and 9876): a lock file serialises this test between checkouts on
one machine, and a daemon already serving 127.0.0.1:7447 fails it before anything runs (the
README's `ctl` would ask that one).

Waits on a block's output are bounds on liveness only (a block that never prints its line fails
after them); no duration is asserted.
"""

from __future__ import annotations

import fcntl
import os
import queue
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from tests.conftest import tcp_listeners

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
MARK = re.compile(r"<!--\s*readme-test:\s*(\w+)(.*?)-->")
TEST_COMMAND = "<!-- test-command"
#: a block's leading install into .venv, which the test command has done (module docstring)
INSTALL = re.compile(r"^python3 -m venv \.venv && \.venv/bin/pip install -e \S+ && ")
#: No wall-clock bound on a block: a slow host only makes it slower. A block that hangs is
#: stopped by the test's own pytest timeout, and Started's exit kills its process group.


@dataclass
class Block:
    line: int                      # README line of the opening fence
    lang: str
    text: str
    mode: str | None               # run, background, transcript, skip; None: unmarked
    options: str = ""
    expects: list[str] = field(default_factory=list)

    def option(self, pattern: str) -> str | None:
        m = re.search(pattern, self.options)
        return m.group(1) if m else None

    def __str__(self) -> str:
        return f"README.md:{self.line} ({self.mode})"


def readme_blocks(text: str) -> list[Block]:
    """The fenced blocks of `text` in order, each with the marker of the HTML comment before it
    (blank lines between allowed); the test command's block is `skip`."""
    blocks: list[Block] = []
    lines = text.splitlines()
    i, marker = 0, None
    while i < len(lines):
        line = lines[i]
        if line.startswith("```"):
            start, lang = i, line[3:].strip()
            body = []
            i += 1
            while not lines[i].startswith("```"):
                body.append(lines[i])
                i += 1
            mode, options = marker if marker else (None, "")
            blocks.append(Block(start + 1, lang, "\n".join(body) + "\n", mode, options,
                                re.findall(r'expect "([^"]*)"', options)))
            marker = None
        elif (m := MARK.search(line)) is not None:
            marker = (m.group(1), m.group(2))
        elif line.startswith(TEST_COMMAND):
            marker = ("skip", "(the test command: this suite)")
        elif line.strip():
            marker = None
        i += 1
    return blocks


def shell_blocks() -> list[Block]:
    return [b for b in readme_blocks(README.read_text()) if b.lang != "text"]


def test_every_shell_block_says_how_it_runs():
    blocks = shell_blocks()
    unmarked = [f"README.md:{b.line}" for b in blocks if b.mode is None]
    assert not unmarked, f"blocks without a <!-- readme-test: ... --> marker: {unmarked}"
    unknown = [str(b) for b in blocks if b.mode not in ("run", "background", "transcript", "skip")]
    assert not unknown, f"unknown modes: {unknown}"
    assert [b for b in blocks if b.mode == "skip" and b.option(r"\((.+)\)") is None] == [], \
        "a skipped block says why, in parentheses"
    # the newcomer's path is among what runs: the demo, the viewer, the two processes and ctl,
    # a tiny training run, a reproduction's options, a bad config
    ran = "\n".join(b.text for b in blocks if b.mode != "skip")
    for command in ("standup demo", "standup view", "standup sim --interface udp_multicast", "standup ctl arm",
                    "standup train", "bench/reproduce.py --help", "bad config"):
        assert command in ran, command


# ---------------------------------------------------------------------- running them
def scratch_checkout(tmp: Path) -> Path:
    """The checkout as symlinks in `tmp`, with the running venv as .venv."""
    for entry in ROOT.iterdir():
        if entry.name not in (".git", ".venv", "runs", "my"):
            (tmp / entry.name).symlink_to(entry)
    (tmp / ".venv").symlink_to(sys.prefix)
    assert (tmp / ".venv" / "bin" / "standup").exists(), \
        f"the suite's Python ({sys.prefix}) has no bin/standup: run it from the README's .venv"
    return tmp


def block_env() -> dict[str, str]:
    """The environment of a shell with no display (the viewer serves the web), whose Python
    writes each line as it is printed, as on a terminal."""
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["PYTHONUNBUFFERED"] = "1"
    return env


class Started:
    """A block's shell in a session (process group) of its own, as a terminal's job: its
    output (stderr in it) read line by line as it comes. As a context, whatever of the group
    is left at the end (a failed check) is killed."""

    def __init__(self, argv: list[str], cwd: Path) -> None:
        self.proc = subprocess.Popen(argv, cwd=cwd, env=block_env(), stdin=subprocess.DEVNULL,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     start_new_session=True)
        self.lines: list[str] = []
        self.ended = False               # the output has ended
        self._q: queue.Queue = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def __enter__(self) -> Started:
        return self

    def __exit__(self, *exc) -> None:
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.proc.wait()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self._q.put(line)
        self._q.put(None)

    def until(self, text: str, bound: float | None = None) -> bool:
        """Read the output until a line holds `text` (True) or the output ends (False); with a
        bound (s), also False when no line came for that long."""
        while not self.ended:
            try:
                line = self._q.get(timeout=bound)
            except queue.Empty:
                return False
            if line is None:
                self.ended = True
                return False
            self.lines.append(line)
            if text in line:
                return True
        return False

    def finish(self) -> tuple[int, str]:
        """Wait for the exit and the rest of the output; then nothing of the group may be left
        running (the daemon's telemetry writer, jobs the block started): what is, is stopped
        and the test fails."""
        code = self.proc.wait()
        # the output's end (every writer of the pipe gone), then the group's: a slow host's
        # exiting processes get a minute; one still running after that was left behind
        self.until("\0", 60.0)
        left = self._group_left()
        out = "".join(self.lines)
        assert not left, f"left running after the block ended: {left}\n{out}"
        return code, out

    def _group_left(self) -> list[str]:
        for _ in range(300):              # a stopped job's last process may take a moment to go
            left = []
            for d in Path("/proc").iterdir():
                if d.name.isdigit():
                    try:
                        stat = (d / "stat").read_text()
                    except OSError:
                        continue
                    fields = stat.rsplit(")", 1)[1].split()
                    if int(fields[2]) == self.proc.pid and fields[0] != "Z":
                        left.append(f"{d.name} {stat.split('(', 1)[1].rsplit(')', 1)[0]}")
            if not left:
                return []
            threading.Event().wait(0.2)
        return left


def run_block(b: Block, cwd: Path) -> str:
    if b.lang == "python":
        argv = [str(cwd / ".venv" / "bin" / "python"), "-c", b.text]
    else:
        argv = ["bash", "-c", INSTALL.sub("", b.text)]
    with Started(argv, cwd) as job:
        if b.mode == "background":
            until = b.option(r'until "([^"]*)"')
            assert until, f"{b}: a background block says what to wait for (until \"...\")"
            seen = job.until(until)
            assert seen, f"{b}: {until!r} never came:\n{''.join(job.lines)}"
            for host, port in re.findall(r"listens ([\d.]+):(\d+)", b.options):
                assert tcp_listeners(int(port)) == {host}, f"{b}: listeners on port {port}: {tcp_listeners(int(port))}"
            os.killpg(job.proc.pid, signal.SIGTERM if "then SIGTERM" in b.options else signal.SIGINT)
            code, out = job.finish()
        else:
            code, out = job.finish()
    want = int(b.option(r"exits (\d+)") or 0)
    assert code == want, f"{b} exited {code}, not {want}:\n{b.text}\n{out}"
    for text in b.expects:
        assert text in out, f"{b}: {text!r} not in its output:\n{out}"
    return out


def run_transcript(b: Block, cwd: Path) -> None:
    steps: list[tuple[str, list[str]]] = []
    for line in b.text.splitlines():
        if line.startswith("$ "):
            steps.append((line[2:], []))
        else:
            steps[-1][1].append(line)
    last_exits = int(b.option(r"exits (\d+)") or 0)
    for i, (command, shown) in enumerate(steps):
        with Started(["bash", "-c", command], cwd) as job:
            code, out = job.finish()
        want = last_exits if i == len(steps) - 1 else 0
        assert code == want, f"{b}: `{command}` exited {code}, not {want}:\n{out}"
        assert out.splitlines() == shown, f"{b}: `{command}` printed\n{out}\nnot\n" + "\n".join(shown)


@pytest.fixture
def one_at_a_time():
    """The README's fixed ports and multicast group are this machine's: one run at a time."""
    with open(Path(tempfile.gettempdir()) / "standup-readme-test.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        yield


@pytest.mark.timeout(1800)
def test_readme_blocks_run_as_written(tmp_path, one_at_a_time):
    cwd = scratch_checkout(tmp_path)
    with socket.socket() as s:
        busy = s.connect_ex(("127.0.0.1", 7447)) == 0
    assert not busy, "something already serves 127.0.0.1:7447 (a daemon?): the README's `standup ctl` would ask it"
    ran = []
    for b in shell_blocks():
        if b.mode == "skip":
            continue
        if b.mode == "transcript":
            run_transcript(b, cwd)
        else:
            run_block(b, cwd)
        ran.append(b.line)
    assert len(ran) >= 5, ran
    # what the demo wrote is what the viewer served: the scratch directory, not the checkout
    assert list((cwd / "runs" / "demo").glob("standup-*.rrd"))
