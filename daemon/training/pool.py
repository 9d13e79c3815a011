"""Independent jobs in parallel, each in a worker of its own: local processes (the default,
nothing to install) or Ray tasks (a Ray started here, or an existing cluster's address). One
loop drives both, so `standup train`, the reproductions and `standup sweep` share how progress
comes back, how a dead worker's job is started again, and how Ctrl-C stops everything.

A job runs as `fn(job, report)`: it calls `report(dict)` as it goes and returns its result.
`fn` must be a module-level function (a Ray worker imports it by name).

Why not multiprocessing.Pool: it once stalled with one worker, waiting forever for the result
of a process that had died. Here each worker is watched: a local process that ends without a
result is started again (up to RETRIES times; the job resumes from its own checkpoint), and so
is a Ray task whose worker process or node dies (Ray's own `max_retries`, the same count).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
from multiprocessing.connection import Connection, wait
from typing import Any, Callable, Hashable

#: Times a job whose worker died is started again before the run gives up on it.
RETRIES = 3
#: ray.init's address for a Ray started in this process (`--ray` without an address).
LOCAL_RAY = "local"

Report = Callable[[dict[str, Any]], None]
Job = Callable[[Any, Report], Any]


class WorkerLost(RuntimeError):
    """A job's worker died RETRIES + 1 times (killed, out of memory, its node gone)."""


def run_jobs(fn: Job, jobs: dict[Hashable, Any], workers: int | None, ray: str | None = None,
             on_report: Callable[[Hashable, dict[str, Any]], None] = lambda key, msg: None,
             poll_s: float = 0.5) -> dict[Hashable, Any]:
    """Run `fn` on every job, at most `workers` at a time (None: one per CPU locally, all at once
    on Ray, whose scheduler then gives each task a CPU of the cluster); `ray`: None for local
    processes, LOCAL_RAY or a cluster's address for Ray tasks. Each report reaches `on_report`
    as (key, dict) in the parent, and so does {"event": "restart", "exitcode": ...} when a
    local worker died and its job starts again. Returns {key: result}. A job that raises stops
    the run with its exception; Ctrl-C or SIGTERM (as KeyboardInterrupt) stops every worker."""
    backend = _Local() if ray is None else _Ray(ray, workers)
    limit = workers or (len(jobs) if ray is not None else (mp.cpu_count() or 1))
    pending = list(jobs)
    running: set[Hashable] = set()
    lost = {key: 0 for key in jobs}
    results: dict[Hashable, Any] = {}
    try:
        while pending or running:
            while pending and len(running) < max(1, limit):
                key = pending.pop(0)
                backend.start(key, fn, jobs[key])
                running.add(key)
            for kind, key, payload in backend.poll(poll_s):
                if kind == "report":
                    on_report(key, payload)
                elif kind == "done":
                    results[key] = payload
                    running.discard(key)
                elif kind == "failed":
                    raise payload
                elif kind == "lost":
                    lost[key] += 1
                    if lost[key] > RETRIES:
                        raise WorkerLost(f"{key}: its worker died {lost[key]} times (last: {payload})")
                    on_report(key, {"event": "restart", "exitcode": payload, "attempt": lost[key] + 1})
                    backend.start(key, fn, jobs[key])
    finally:
        backend.stop()
    return results


def _local_worker(fn: Job, key: Hashable, job: Any, conn: Connection) -> None:
    """One job in its own process: its reports, then ("done", key, result) or ("failed", key,
    error), sent on its own pipe `conn`."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)     # Ctrl-C and SIGTERM are the parent's to handle
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        conn.send(("done", key, fn(job, lambda msg: conn.send(("report", key, msg)))))
    except Exception as e:
        conn.send(("failed", key, e))


class _Local:
    """Forked processes on this machine, each reporting on a pipe of its own. Why not one queue
    for all: a worker killed while it writes to a shared multiprocessing queue can leave the
    queue's lock held, and every other worker then blocks in its next report for ever (seen
    with `standup train` beside other jobs: the seed's restart never reported). A killed
    worker's own pipe ends at the kill, and with it whatever half a message it held."""

    def __init__(self) -> None:
        self.ctx = mp.get_context("fork")
        self.procs: dict[Hashable, Any] = {}
        self.conns: dict[Hashable, Connection] = {}
        self.finished: set[Hashable] = set()

    def start(self, key: Hashable, fn: Job, job: Any) -> None:
        reader, writer = self.ctx.Pipe(duplex=False)
        self.procs[key] = proc = self.ctx.Process(target=_local_worker, args=(fn, key, job, writer),
                                                  name=f"job-{key}")
        proc.start()
        writer.close()           # the worker's end only: its exit is the pipe's end of file
        self.conns[key] = reader

    def poll(self, timeout: float) -> list[tuple[str, Hashable, Any]]:
        # The dead are listed before their pipes are read: whatever a dead process sent is in
        # its pipe by then, so one that is dead with no result after reading to the end has none.
        dead = [key for key, p in self.procs.items() if not p.is_alive()]
        ready = set(wait(list(self.conns.values()), timeout=0.0 if dead else timeout))
        out = []
        for key, conn in list(self.conns.items()):
            if conn not in ready and key not in dead:
                continue
            try:
                while conn.poll():
                    out.append(conn.recv())
            except (EOFError, OSError):        # the end of a dead worker's pipe, or half a message
                pass
            except Exception:                   # a message its kill cut into what does not unpickle
                if key not in dead:
                    raise
        for kind, key, _ in out:
            if kind in ("done", "failed"):
                self.finished.add(key)
        for key in dead:
            proc = self.procs.pop(key)
            proc.join()
            self.conns.pop(key).close()
            if key not in self.finished:
                out.append(("lost", key, proc.exitcode))
        return out

    def stop(self) -> None:
        for proc in self.procs.values():
            proc.terminate()
        for proc in self.procs.values():
            proc.join(timeout=10.0)
        for conn in self.conns.values():
            conn.close()


def _ray_task(fn: Job, key: Hashable, job: Any, q: Any) -> Any:
    """One job as a Ray task; its reports go to the queue actor `q` without waiting for it: a
    task blocked in ray.get (as Queue.put is) lends its CPU to the next task, and with a report
    every trial the seeds would outnumber the CPUs. Calls from one task reach the actor in
    order, so one call waited for at the end has every report queued before the result."""
    result = fn(job, lambda msg: q.actor.put_nowait.remote(("report", key, msg)))
    import ray
    ray.get(q.actor.qsize.remote())
    return result


class _Ray:
    """Ray tasks, one CPU each, on a Ray started here (LOCAL_RAY) or on the cluster at
    `address`; their reports come back through a Ray queue (an actor on the driver's node)."""

    def __init__(self, address: str, workers: int | None) -> None:
        try:
            import ray
            from ray.util.queue import Queue
        except ImportError:     # a ValueError: the command line asked for what is not installed
            raise ValueError("--ray needs Ray: pip install 'standup[ray]' (on every machine of "
                             "the cluster)") from None
        self.ray = ray
        self.started = not ray.is_initialized()
        if address == LOCAL_RAY and os.environ.get("RAY_ADDRESS"):
            # Ray's own convention (ray.init()): RAY_ADDRESS names the cluster a bare --ray joins
            address = os.environ["RAY_ADDRESS"]
        if self.started:
            # ray.init installs its own SIGTERM handler: ours (stop the run as Ctrl-C does) stays.
            term = signal.getsignal(signal.SIGTERM)
            local = address == LOCAL_RAY
            # a Ray started for one training run reports nothing to Ray's usage statistics
            os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
            ray.init(address=address, include_dashboard=False, configure_logging=False,
                     **({"num_cpus": workers, "object_store_memory": 100 * 2**20} if local else {}))
            signal.signal(signal.SIGTERM, term)
        # num_cpus=0: the queue must not take a CPU a seed would use (it only passes messages).
        self.q = Queue(actor_options={"num_cpus": 0})
        # max_retries: a task whose worker process or node dies runs again; the job then resumes
        # from its checkpoint. Not retry_exceptions: a job that raises is wrong, not unlucky.
        self.task = ray.remote(num_cpus=1, max_retries=RETRIES)(_ray_task)
        self.refs: dict[Any, Hashable] = {}

    def start(self, key: Hashable, fn: Job, job: Any) -> None:
        self.refs[self.task.remote(fn, key, job, self.q)] = key

    def poll(self, timeout: float) -> list[tuple[str, Hashable, Any]]:
        from ray.util.queue import Empty

        out = []
        try:
            out.append(self.q.get(timeout=timeout))
            out.extend(self.q.get_nowait_batch(self.q.qsize()))
        except Empty:
            pass
        if self.refs:
            ready, _ = self.ray.wait(list(self.refs), num_returns=len(self.refs), timeout=0)
            for ref in ready:
                key = self.refs.pop(ref)
                # the task's last reports are in the queue before its result is ready
                out.extend(self.q.get_nowait_batch(self.q.qsize()))
                try:
                    out.append(("done", key, self.ray.get(ref)))
                except self.ray.exceptions.RayTaskError as e:
                    out.append(("failed", key, e.as_instanceof_cause()))
                except self.ray.exceptions.RayError as e:   # its worker died RETRIES + 1 times
                    out.append(("failed", key, WorkerLost(f"{key}: {e}")))
        return out

    def stop(self) -> None:
        try:
            for ref in self.refs:
                self.ray.cancel(ref, force=True)
            self.q.shutdown(force=True)
        except self.ray.exceptions.RayError:
            pass         # a Ctrl-C on a terminal reaches a local Ray's own processes too: gone already
        finally:
            if self.started:
                self.ray.shutdown()
