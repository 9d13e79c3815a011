"""The trial records and final weights of a few trials of `standup train`'s seed equal those the
package gave before its per-tick kinematics and learners' hot paths were compiled
(tests/data/trial_records_reference.json, made by tests/data/trial_records_reference.py at
that revision): bit for bit, every float of every record."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.data.trial_records_reference import CASES, run

REFERENCE = json.loads((Path(__file__).parent.parent / "data" / "trial_records_reference.json").read_text())


@pytest.mark.parametrize("case", CASES, ids=[f"{c[0]}-seed{c[1]}" for c in CASES])
def test_the_records_are_the_reference_revisions_bit_for_bit(case):
    want = next(c for c in REFERENCE["cases"] if (c["config"], c["seed"], c["trials"]) == case)
    got = run(*case, toml=want["toml"])
    assert got["records"].splitlines() == want["records"].splitlines()
    assert got["weights_sha256"] == want["weights_sha256"]
