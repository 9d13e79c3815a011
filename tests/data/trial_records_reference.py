"""Trial records and final weights of a few trials of `standup train`'s seed (daemon.traincmd
run_seed, in this process), for tests/learning/test_records_reference.py: the learners' and the
environment's compiled paths must give the records the Python ones gave, bit for bit.

    PYTHONPATH=<the package at REV> python tests/data/trial_records_reference.py REV \
        > tests/data/trial_records_reference.json
"""
import hashlib
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
from standup.config import default_path
from standup.daemon.training import train as traincmd

#: (training config, seed, trials): chapter 3's hierarchy on the three-link robot; chapter 4's
#: route learner on randomised robots, long enough for its final option's first CEM steps.
CASES = (("train.toml", 0, 30), ("train-route.toml", 1, 60))


def run(config: str, seed: int, trials: int) -> dict:
    """The seed's trials.jsonl text and a SHA-256 of its final weights' arrays."""
    path = default_path(config)
    cfg, path = traincmd.load_train_config(path, {"trials": trials})
    with tempfile.TemporaryDirectory() as tmp:
        traincmd.run_seed(traincmd.SeedJob(seed, Path(tmp), cfg, path))
        out = Path(tmp) / f"seed_{seed}"
        with np.load(out / "final.npz") as z:
            digest = hashlib.sha256(b"".join(z[k].tobytes() for k in sorted(z.files))).hexdigest()
        return {"config": config, "seed": seed, "trials": trials,
                "records": (out / "trials.jsonl").read_text(), "weights_sha256": digest}


if __name__ == "__main__":
    json.dump({"source": f"daemon.traincmd.run_seed at {sys.argv[1]}", "cases": [run(*c) for c in CASES]},
              sys.stdout, indent=1)
