"""Wall time of `standup train` with 10 seeds on Ray against local processes, on this machine,
in the same minutes: the runs alternate (local, Ray, Ray, local by default), each into a fresh
folder, so a load that drifts over the minutes weighs on both alike.

    python bench/bench_ray.py [--seeds 10] [--trials 30] [--order lrrl] [--out bench/results/ray_vs_local.json]

Each run is the command a user types (`standup train --seeds N --trials T`, and with `--ray`: a
Ray started in the command, its start-up counted), timed from start to exit. The trial records
of the two kinds of run are compared too: they must be equal (seeds are seeds wherever they run).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

STANDUP = [sys.executable, "-m", "standup.daemon.cli"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="standup train: Ray against local processes, wall time")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--trials", type=int, default=30)
    ap.add_argument("--order", default="lrrl", help="l: local processes, r: Ray; the runs in this order")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "ray_vs_local.json"))
    a = ap.parse_args(argv)
    runs, records = [], {}
    with tempfile.TemporaryDirectory(prefix="bench-ray-") as tmp:
        for i, kind in enumerate(a.order):
            out = Path(tmp) / f"{i}{kind}"
            cmd = [*STANDUP, "train", "--seeds", str(a.seeds), "--trials", str(a.trials), "--out", str(out),
                   *(["--ray"] if kind == "r" else [])]
            load = os.getloadavg()[0]
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                           env={k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"})
            wall = time.perf_counter() - t0
            runs.append({"backend": "ray" if kind == "r" else "local", "wall_s": round(wall, 1),
                         "load_average_at_start": round(load, 2), "finished_at": dt.datetime.now().isoformat(timespec="seconds")})
            print(runs[-1], flush=True)
            records[kind] = [(out / f"seed_{s}" / "trials.jsonl").read_text() for s in range(a.seeds)]
            shutil.rmtree(out)
    mean = {b: round(sum(r["wall_s"] for r in runs if r["backend"] == b) / max(1, sum(r["backend"] == b for r in runs)), 1)
            for b in ("local", "ray")}
    res = {"experiment": "ray_vs_local", "seeds": a.seeds, "trials_per_seed": a.trials, "cpus": os.cpu_count(),
           "runs": runs, "mean_wall_s": mean, "ray_over_local": round(mean["ray"] / mean["local"], 2),
           "same_records": len(set(map(tuple, records.values()))) == 1, "date": dt.date.today().isoformat(),
           "command": "python bench/bench_ray.py " + " ".join(argv if argv is not None else sys.argv[1:])}
    Path(a.out).write_text(json.dumps(res, indent=1) + "\n")
    print(json.dumps({k: res[k] for k in ("mean_wall_s", "ray_over_local", "same_records")}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
