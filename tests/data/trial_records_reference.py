"""Trial records and final weights of a few trials of `standup train`'s seed (daemon.traincmd
run_seed, in this process), for tests/learning/test_records_reference.py: the learners' and the
environment's compiled paths must give the records the Python ones gave, bit for bit.

    PYTHONPATH=<the package at REV> python tests/data/trial_records_reference.py REV \
        > tests/data/trial_records_reference.json
"""
import hashlib
import json
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from standup.config import default_path
from standup.daemon.training import train as traincmd

#: (training config, seed, trials): chapter 3's hierarchy on the three-link robot; chapter 4's
#: route learner on randomised robots, long enough for its final option's first CEM steps.
CASES = (("train.toml", 0, 30), ("train-route.toml", 1, 60))


def run(config: str, seed: int, trials: int, toml: str | None = None) -> dict:
    """The seed's trials.jsonl text and a SHA-256 of its final weights' arrays. `toml`: the
    training config's text to use instead of the bundled file's (the reference's own, so that a
    later change of the bundled config does not change what is compared), beside a copy of the
    bundled robot files."""
    with tempfile.TemporaryDirectory() as tmp:
        configs = Path(tmp) / "config"
        shutil.copytree(default_path(config).parent, configs, ignore=shutil.ignore_patterns("__pycache__"))
        if toml is not None:
            (configs / config).write_text(toml)
        cfg, path = traincmd.load_train_config(configs / config, {"trials": trials})
        traincmd.run_seed(traincmd.SeedJob(seed, Path(tmp), cfg, path))
        out = Path(tmp) / f"seed_{seed}"
        with np.load(out / "final.npz") as z:
            digest = hashlib.sha256(b"".join(z[k].tobytes() for k in sorted(z.files))).hexdigest()
        return {"config": config, "seed": seed, "trials": trials, "toml": (configs / config).read_text(),
                "records": (out / "trials.jsonl").read_text(), "weights_sha256": digest}


if __name__ == "__main__":
    json.dump({"source": f"daemon.traincmd.run_seed at {sys.argv[1]}", "cases": [run(*c) for c in CASES]},
              sys.stdout, indent=1)
