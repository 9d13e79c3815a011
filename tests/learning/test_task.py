"""The task rules on hand-made tick sequences."""

from __future__ import annotations

import math

from standup.learning.task import Outcome, TaskRules, TrialJudge

D = math.radians
DT = 0.001


def feed(judge: TrialJudge, ticks: list[tuple[float, bool, bool, bool, bool]]):
    """Feed ticks 1 ms apart, continuing the judge's clock from the previous call."""
    out = None
    for theta_m, foot, knee, hip, head in ticks:
        k = getattr(judge, "_test_tick", 0)
        judge._test_tick = k + 1  # type: ignore[attr-defined]
        out = judge.update(k * DT, theta_m, foot, knee, hip, head)
    return out


def test_prop_on_the_head_is_not_a_fall_but_falling_back_is():
    j = TrialJudge()
    # lying: foot, hip, head down; then the prop: head stays down while theta_m sweeps to 30 deg
    assert feed(j, [(D(98), True, False, True, True)] * 100) is None
    assert feed(j, [(D(98 - i * 0.1), True, False, False, True) for i in range(680)]) is None
    assert not j.risen                       # the head is still on the floor
    # head lifts: risen; then the head hits the ground again: a fall
    assert feed(j, [(D(25), True, False, False, False)] * 50) is None
    assert j.risen
    assert feed(j, [(D(60), True, False, False, True)]) is Outcome.FELL


def test_hip_touchdown_after_rising_is_a_fall():
    j = TrialJudge()
    feed(j, [(D(30), True, False, False, False)] * 10)
    assert feed(j, [(D(50), True, False, True, False)]) is Outcome.FELL


def test_success_needs_upright_foot_only_for_the_hold_time():
    rules = TaskRules(hold_time=0.5)
    j = TrialJudge(rules)
    feed(j, [(D(30), True, False, False, False)] * 10)
    assert feed(j, [(D(5), True, False, False, False)] * 500) is None     # 0.499 s upright
    assert feed(j, [(D(5), True, False, False, False)]) is Outcome.STOOD  # 0.500 s
    # the hold restarts if the knee touches or theta_m leaves the band
    j = TrialJudge(rules)
    feed(j, [(D(5), True, False, False, False)] * 400)
    feed(j, [(D(15), True, False, False, False)])
    assert feed(j, [(D(5), True, False, False, False)] * 499) is None


def test_leaving_the_ground_is_a_jump():
    j = TrialJudge(TaskRules(max_airborne=0.05))
    feed(j, [(D(80), True, False, False, True)] * 10)
    assert feed(j, [(D(80), False, True, False, True)] * 100) is None       # lying on knee and head
    assert feed(j, [(D(70), False, False, False, False)] * 50) is None      # 49 ms in the air
    assert feed(j, [(D(70), False, False, False, False)] * 2) is Outcome.JUMPED


def test_a_part_on_the_contact_edge_neither_rises_nor_falls():
    """Kinematics on a biased, noisy pitch: the propping head flickers between touching and not,
    never clear of the ground. That is neither a rise nor, after one, a fall."""
    j = TrialJudge()
    rng = __import__("random").Random(4)
    for i in range(2000):
        head = rng.random() < 0.5
        assert j.update(i * DT, D(98 - i * 0.04), True, False, False, head, clear=(True, False)) is None
    assert not j.risen
    # the head clear: risen; it comes back to the floor through the band: one fall
    assert j.update(2.0, D(20), True, False, False, False, clear=(True, True)) is None and j.risen
    assert j.update(2.001, D(25), True, False, False, False, clear=(True, False)) is None
    assert j.update(2.002, D(30), True, False, False, True, clear=(True, False)) is Outcome.FELL


def test_clear_of_the_ground_is_remembered_until_the_next_touch():
    j = TrialJudge()
    j.update(0.0, D(30), True, False, False, False, clear=(True, True))
    assert j.risen
    for i in range(1, 100):          # the hip dips into the band and out, never touching
        assert j.update(i * DT, D(20), True, False, False, False, clear=(i % 2 == 0, True)) is None
    assert j.update(0.1, D(40), True, False, True, False, clear=(False, True)) is Outcome.FELL
