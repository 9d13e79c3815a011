"""`standup train` as real processes: seeds as Ray tasks give the trial records local processes
give; a killed worker's seed resumes from its checkpoint and SIGINT stops every seed, on Ray and
locally; progress reads as words, in a log and on a terminal. Ray runs in processes of its own,
never in pytest's (which forks for other tests): one Ray for the module (`ray_address`, started
as `--ray` starts it), which every Ray test's `standup` joins, since starting Ray costs about
15 s a time."""

from __future__ import annotations

import fcntl
import io
import json
import os
import pty
import queue
import re
import shutil
import signal
import struct
import subprocess
import sys
import termios
import threading
from pathlib import Path

import pytest

from standup.config import default_path
from standup.daemon.training import progress
from standup.daemon.training import train as traincmd

STANDUP = [sys.executable, "-m", "standup.daemon.cli"]

#: A process holding a Ray started by daemon.pool as a bare `--ray` starts it (2 CPUs), printing
#: its address, until its stdin closes.
_RAY_HOLDER = """
import sys
import ray
from standup.daemon.training import pool
held = pool._Ray(pool.LOCAL_RAY, 2)
print(ray.get_runtime_context().gcs_address, flush=True)
sys.stdin.read()
held.stop()
"""


@pytest.fixture(scope="module")
def ray_address():
    """The address of this module's one Ray (its processes end with the holder's)."""
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    holder = subprocess.Popen([sys.executable, "-c", _RAY_HOLDER], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True, env=env)
    try:
        address = holder.stdout.readline().strip()
        assert re.fullmatch(r"[\w.-]+:\d+", address), f"no Ray address from the holder: {address!r}"
        yield address
    finally:
        holder.stdin.close()
        try:
            holder.wait(timeout=60)
        except subprocess.TimeoutExpired:
            holder.kill()
            holder.wait()


@pytest.fixture
def train_toml(config_copy) -> Path:
    """train.toml beside a copy of the robot files, checkpointing after every trial."""
    path = config_copy.dir / "train.toml"
    shutil.copy(default_path("train.toml"), path)
    return config_copy("train.toml", r"^checkpoint_every = \d+", "checkpoint_every = 1")


class Lines:
    """A process's stdout, line by line, read on a thread; `wait(pattern)` the first match."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.q: queue.Queue[str | None] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, args=(proc.stdout,), daemon=True).start()

    def _read(self, stream) -> None:
        for line in stream:
            self.q.put(line)
        self.q.put(None)

    def wait(self, pattern: str, timeout: float = 120.0) -> re.Match:
        while True:
            line = self.q.get(timeout=timeout)
            assert line is not None, f"ended without {pattern!r}: {''.join(self.seen)}"
            self.seen.append(line)
            if m := re.search(pattern, line):
                return m


def _kill_run(proc: subprocess.Popen, lines: "Lines | None") -> None:
    """Whatever is left of a `standup train` run: its process group and every seed worker it
    named (1000-trial seeds would otherwise run on for minutes after a failed test)."""
    named = [int(x) for x in re.findall(r"\(pid (\d+)\)", "".join(lines.seen))] if lines else []
    for pid in named:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait(timeout=30)


def _gone(pid: int) -> bool:
    """Whether process `pid` has ended (a zombie has), waiting for it a bounded while."""
    for _ in range(200):
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (FileNotFoundError, ProcessLookupError):
            return True
        if state in ("Z", "X"):
            return True
        threading.Event().wait(0.1)
    return False


def test_seeds_on_ray_write_the_records_local_processes_write(tmp_path, ray_address):
    """The issue's check: `standup train --ray --seeds 2 --trials 5` (on the module's Ray, which
    RAY_ADDRESS names), against plain processes; every file lands under --out (a shared path)."""
    # both runs at once: the Ray run's start-up overlaps the local run's trials
    runs = [subprocess.Popen([*STANDUP, "train", *ray, "--seeds", "2", "--trials", "5", "--out", out], cwd=tmp_path,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
            for ray, out, env in ((["--ray"], "ray", dict(os.environ, RAY_ADDRESS=ray_address)),
                                  ([], "local", None))]
    (ray_out, ray_err), (local_out, local_err) = (p.communicate(timeout=300) for p in runs)
    assert runs[0].returncode == 0, ray_err
    assert runs[1].returncode == 0, local_err
    for seed in (0, 1):
        ours, theirs = (tmp_path / d / f"seed_{seed}" for d in ("ray", "local"))
        assert (ours / "trials.jsonl").read_text() == (theirs / "trials.jsonl").read_text()
        assert len((ours / "trials.jsonl").read_text().splitlines()) == 5
        assert {p.name for p in ours.iterdir()} >= {"checkpoint.npz", "final.npz", "trials.jsonl"}
    for out in (ray_out, local_out):
        assert "None" not in out and "seed 0: finished: 5 trials" in out
        assert re.search(r"seed 1: 5 trials, (no stand-up yet|\d+ stand-up)", out)


@pytest.mark.parametrize("ray", [False, True], ids=["local", "ray"])
def test_a_killed_worker_resumes_its_seed_and_sigint_stops_them_all(tmp_path, train_toml, ray, request):
    out = tmp_path / "run"
    # a session of its own, so that a failing test can take every process of the run with it
    proc = subprocess.Popen([*STANDUP, "train", "--config", str(train_toml), "--seeds", "2", "--trials", "1000",
                             "--out", str(out), *(["--ray", request.getfixturevalue("ray_address")] if ray else [])],
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True,
                            # a shell's background job inherits SIGINT ignored: this one must hear it
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    lines = None
    try:
        lines = Lines(proc)
        pid = int(lines.wait(r"seed 0: new run, 1000 trials on \S+ \(pid (\d+)\)").group(1))
        for _ in range(1200):                # its first checkpoint (after trial 1), a bounded wait
            if (out / "seed_0" / "checkpoint.npz").exists():
                break
            threading.Event().wait(0.1)
        os.kill(pid, signal.SIGKILL)
        m = lines.wait(r"seed 0: resuming from its checkpoint at trial (\d+) .* \(pid (\d+)\)")
        assert int(m.group(1)) >= 1 and int(m.group(2)) != pid
        if not ray:      # the pool's own restart says so; Ray's retry is Ray's (the resume says it)
            assert any("seed 0: its worker died (exit code -9)" in line for line in lines.seen)
        pids = [int(m.group(2))] + [int(x) for x in re.findall(r"seed 1: .*\(pid (\d+)\)", "".join(lines.seen))]
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
        assert all(_gone(p) for p in pids)          # before the clean-up below kills anything
    finally:
        _kill_run(proc, lines)
    assert proc.returncode == 130, err
    assert "stopped: every seed stopped" in err
    rows = [json.loads(line) for line in (out / "seed_0" / "trials.jsonl").read_text().splitlines()]
    assert [r["trial"] for r in rows] == list(range(1, len(rows) + 1))


def test_a_worker_that_does_not_see_out_refuses_to_start(tmp_path):
    cfg, path = traincmd.load_train_config(None)
    job = traincmd.SeedJob(0, tmp_path / "elsewhere", cfg, path)
    with pytest.raises(ValueError, match="not visible on .*every node of the cluster shares"):
        traincmd.seed_task(job, lambda msg: None)
    assert not (tmp_path / "elsewhere").exists()


def _plain(trials: int) -> tuple[traincmd.TrainConfig, Path]:
    cfg, path = traincmd.load_train_config(None, {"agent_kind": "plain", "plain.time_limit": 0.3,
                                                  "checkpoint_every": 1, "trials": trials})
    return cfg, path


def test_progress_in_a_log_is_plain_lines_with_figures_and_says_where_it_resumes(tmp_path):
    log = io.StringIO()
    cfg, path = _plain(2)
    first = traincmd.train_seeds(cfg, path, tmp_path / "r", [3], workers=1, stream=log)
    assert "seed 3: new run, 2 trials" in log.getvalue()
    assert re.search(r"seed 3: finished: 2 trials, (no stand-up yet|\d+ stand-up)", log.getvalue())
    text = "\n".join(traincmd.describe(first, cfg.target))
    assert "None" not in text and "no run of 1 has reached 10 stand-ups yet" in text
    log = io.StringIO()
    traincmd.train_seeds(_plain(3)[0], path, tmp_path / "r", [3], workers=1, stream=log)
    assert re.search(r"seed 3: resuming from its checkpoint at trial 2 \(.*\), .*seed_3/checkpoint.npz",
                     log.getvalue())
    # the run's line, as a log gets it every 30 s
    p = progress.Progress({0: "seed 0", 1: "seed 1"}, {0: 100, 1: 100}, 10, io.StringIO())
    assert p.line().endswith("0/200 trials, no stand-ups, 0/2 runs finished, ETA after the first trials")
    p(0, {"event": "start", "from": "checkpoint", "checkpoint": "c.npz", "trials": 40, "successes": 0})
    p(1, {"event": "start", "from": "new", "trials": 0, "successes": 0})
    p(0, {"event": "trial", "trials": 50, "successes": 11, "hit": 48})
    assert re.search(r"50/200 trials, 11 stand-ups, 0/2 runs finished, ETA \d+ (s|min|h)$", p.line())
    assert progress.standups(11, 10, 48) == "11 stand-ups, the 10th at trial 48"
    assert progress.standups(0, 10, None) == "no stand-up yet"


def test_progress_on_a_terminal_is_a_live_line_per_seed_and_one_for_the_run():
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 140, 0, 0))   # a terminal's size
    term = os.fdopen(slave, "w")
    p = progress.Progress({0: "seed 0", 1: "seed 1"}, {0: 100, 1: 100}, 10, term)
    assert p.tty
    p(0, {"event": "start", "from": "new", "trials": 0, "successes": 0})
    p(0, {"event": "trial", "trials": 7, "successes": 1, "hit": None})
    p.close()
    term.close()
    screen = b""
    while True:
        try:
            chunk = os.read(master, 65536)
        except OSError:
            break
        if not chunk:
            break
        screen += chunk
    os.close(master)
    text = screen.decode(errors="replace")
    assert "seed 0: new run, 100 trials" in text
    assert re.search(r"seed 0 .*7/100 trials, 1 stand-up", text), repr(text)
    assert re.search(r"all .*7/200 trials, 1 stand-up, 0/2 runs finished, ETA", text)


def _chatty_job(job: tuple[str, Path], report) -> str:
    """Reports as fast as it can, each report larger than a pipe's buffer (so that its writer is
    mid-write most of the time), until `job`'s marker file exists; the second run of a killed
    worker finds it (the test writes it before the kill) and returns at once."""
    name, marker = job
    report({"pid": os.getpid()})
    n, pad = 0, "x" * 200_000
    while not marker.exists() or name == "other":
        report({"n": n, "pad": pad})
        n += 1
        if name == "other" and n >= 2_000:
            break
    return f"{name} done after {n}"


@pytest.mark.timeout(300)
@pytest.mark.parametrize("kills", range(3))
def test_a_worker_killed_mid_report_does_not_wedge_the_others(tmp_path, kills):
    """Two local workers reporting without pause; one is killed (SIGKILL, as the kernel's
    out-of-memory killer or a user would) while it reports. The other goes on reporting and
    finishes, and the killed one's job runs again: a queue shared by the workers could be left
    locked by the kill, and the run then waited for ever."""
    from standup.daemon.training.pool import run_jobs

    marker = tmp_path / "killed"
    pids: dict[str, int] = {}
    counts = {"chatty": 0, "other": 0}

    def on_report(key, msg):
        if "pid" in msg:
            pids.setdefault(key, msg["pid"])
        elif "n" in msg:
            counts[key] += 1
            if key == "chatty" and counts[key] == 200 and not marker.exists():
                marker.write_text("")
                os.kill(pids["chatty"], signal.SIGKILL)

    results = run_jobs(_chatty_job, {"chatty": ("chatty", marker), "other": ("other", marker)}, workers=2,
                       on_report=on_report, poll_s=0.05)
    assert marker.exists()
    assert results["other"] == "other done after 2000" and results["chatty"].startswith("chatty done")
