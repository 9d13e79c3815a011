"""The task rules on hand-made tick sequences."""

from __future__ import annotations

import math

from standup.learning.task import Outcome, TaskRules, TrialJudge, Unwrapped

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


RISE = [(D(30), True, False, False, False)] * 30     # up on the foot, past the debounce


def test_prop_on_the_head_is_not_a_fall_but_falling_back_is():
    j = TrialJudge()
    # lying: foot, hip, head down; then the prop: head stays down while theta_m sweeps to 30 deg
    assert feed(j, [(D(98), True, False, True, True)] * 100) is None
    assert feed(j, [(D(98 - i * 0.1), True, False, False, True) for i in range(680)]) is None
    assert not j.risen                       # the head is still on the floor
    # head lifts: risen once that has held 20 ms; then the head hits the ground again: a fall,
    # once it has stayed down 20 ms
    assert feed(j, [(D(25), True, False, False, False)] * 19) is None and not j.risen
    assert feed(j, [(D(25), True, False, False, False)] * 31) is None and j.risen
    assert feed(j, [(D(60), True, False, False, True)] * 20) is None
    assert feed(j, [(D(60), True, False, False, True)]) is Outcome.FELL


def test_hip_touchdown_after_rising_is_a_fall():
    j = TrialJudge()
    feed(j, RISE)
    assert j.risen
    assert feed(j, [(D(50), True, False, True, False)] * 21) is Outcome.FELL


def test_success_needs_upright_foot_only_for_the_hold_time():
    rules = TaskRules(hold_time=0.5)
    j = TrialJudge(rules)
    feed(j, RISE)
    assert feed(j, [(D(5), True, False, False, False)] * 500) is None     # 0.499 s upright
    assert feed(j, [(D(5), True, False, False, False)]) is Outcome.STOOD  # 0.500 s
    # the hold restarts if the knee touches or theta_m leaves the band
    j = TrialJudge(rules)
    feed(j, RISE)
    feed(j, [(D(5), True, False, False, False)] * 400)
    feed(j, [(D(15), True, False, False, False)])
    assert feed(j, [(D(5), True, False, False, False)] * 499) is None


def test_leaving_the_ground_is_a_jump():
    j = TrialJudge(TaskRules(max_airborne=0.05))
    feed(j, [(D(80), True, False, False, True)] * 30)
    assert feed(j, [(D(80), False, True, False, True)] * 100) is None       # lying on knee and head
    # in the air from the 20th ms (the debounce) on: 49 ms later, not yet a jump
    assert feed(j, [(D(70), False, False, False, False)] * 69) is None
    assert feed(j, [(D(70), False, False, False, False)] * 3) is Outcome.JUMPED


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
    t = 2.0
    for _ in range(30):
        assert j.update(t, D(20), True, False, False, False, clear=(True, True)) is None
        t += DT
    assert j.risen
    for _ in range(30):
        assert j.update(t, D(25), True, False, False, False, clear=(True, False)) is None
        t += DT
    out = [j.update(t + i * DT, D(30), True, False, False, True, clear=(True, False)) for i in range(21)]
    assert out[-2] is None and out[-1] is Outcome.FELL


def test_clear_of_the_ground_is_remembered_until_the_next_touch():
    j = TrialJudge()
    for i in range(30):
        j.update(i * DT, D(30), True, False, False, False, clear=(True, True))
    assert j.risen
    for i in range(30, 130):         # the hip dips into the band and out, never touching
        assert j.update(i * DT, D(20), True, False, False, False, clear=(i % 2 == 0, True)) is None
    out = [j.update((130 + i) * DT, D(40), True, False, True, False, clear=(False, True)) for i in range(21)]
    assert out[-1] is Outcome.FELL


def test_a_chattering_contact_is_neither_a_rise_nor_a_fall():
    """Generated chatter: the propping head leaves the floor for 1-15 ms at a time, hundreds of
    times; risen after the prop, the hip does the same. Only a touchdown that lasts is a fall."""
    rng = __import__("random").Random(7)
    for trial in range(20):
        j = TrialJudge()
        t = 0.0
        for _ in range(int(rng.uniform(50, 300))):          # propped on the head: it chatters
            down, up = rng.randint(1, 15), rng.randint(1, 15)
            for head in [True] * down + [False] * up:
                assert j.update(t, D(12), True, False, False, head) is None
                t += DT
        assert not j.risen, trial
        for _ in range(30):                                  # a real lift-off: risen
            j.update(t, D(12), True, False, False, False)
            t += DT
        assert j.risen
        for _ in range(int(rng.uniform(50, 300))):           # the hip chatters on the floor
            up, down = rng.randint(1, 15), rng.randint(1, 15)
            for hip in [False] * up + [True] * down:
                assert j.update(t, D(12), True, False, hip, False) is None
                t += DT
        out = [j.update(t + i * DT, D(60), True, False, False, True) for i in range(21)]
        assert out[-2] is None and out[-1] is Outcome.FELL, trial


def test_mujoco_chatter_of_the_propping_head_is_not_read_as_a_fall():
    """The issue's case on the MuJoCo robot's own contacts: servoed toward a deep bow (hip -120
    deg) it rises propped on its head, whose contact chatters while it stays within 5 mm of the
    floor. Judged without a debounce that is a rise and a fall; with the default, neither."""
    import pytest

    pytest.importorskip("mujoco")
    from standup.sim_bus.robot import SERVO_B, SERVO_K, SimRobot

    robot = SimRobot(engine="mujoco")
    strict, judged = TrialJudge(TaskRules(debounce=0.0)), TrialJudge()
    gh, gk = D(-120.0), D(5.0)
    switches, last, highest, fell_at = 0, None, 0.0, None
    for _ in range(1500):
        q, v = robot.physics.q, robot.physics.v
        robot.step(SERVO_K * (gh - q[4]) - SERVO_B * v[4], SERVO_K * (gk - q[3]) - SERVO_B * v[3])
        t = robot.truth()
        switches += last is not None and t.contacts["head"] != last
        last = t.contacts["head"]
        if strict.update(t.t, t.theta_m, *t.touching()) is not None and fell_at is None:
            fell_at = t.t
        if fell_at is None:
            highest = max(highest, t.head_height)
        assert judged.update(t.t, t.theta_m, *t.touching()) is None
    assert switches > 20
    assert strict.outcome is Outcome.FELL and highest < 0.005     # a "fall" of a propping head


def wrapped(theta: float) -> float:
    """theta_m as the arctangent gives it, in (-pi, pi]."""
    return math.atan2(math.sin(theta), math.cos(theta))


def test_unwrapped_is_the_reading_itself_until_it_crosses_180_deg():
    u = Unwrapped()
    readings = [D(98.0 - 0.37 * i) for i in range(700)]            # 98 down to -160 deg, no wrap
    assert all(u.update(a) == a for a in readings) and u.turns == 0  # bit for bit
    u = Unwrapped()
    out = [u.update(wrapped(D(a))) for a in (170.0, 179.0, 181.0, 200.0, 350.0, 370.0, 350.0, 170.0)]
    assert [round(math.degrees(v), 6) for v in out] == [170.0, 179.0, 181.0, 200.0, 350.0, 370.0, 350.0, 170.0]


class SignedJudge(TrialJudge):
    """The rule before: risen read on the signed theta_m as the arctangent gives it."""

    def _risen_angle(self, theta_m: float) -> bool:
        return theta_m < self.rules.risen_theta_m


def test_kicked_over_backwards_is_not_risen_then_fallen():
    """The robot kicks itself over backwards: theta_m grows from the lying 98 deg past 180
    (the arctangent reads -180 to -160 there) with hip and head in the air, and it lands on
    its back. Not risen, so the landing is no fall; the signed reading took it as both."""
    lying = [(D(98), True, False, True, True)] * 100
    over = [(wrapped(D(98 + 0.2 * i)), True, False, False, False) for i in range(511)]   # to 200 deg
    landing = [(wrapped(D(200)), True, False, True, True)] * 100
    j, before = TrialJudge(), SignedJudge()
    assert feed(j, lying + over) is None and not j.risen
    assert feed(j, landing) is None and not j.risen and j.outcome is None
    assert feed(before, lying + over) is None and before.risen
    assert feed(before, landing) is Outcome.FELL
    # a whole turn on, up on the foot again (|theta_m| small) is risen, and a touchdown a fall
    turn = [(wrapped(D(200 + 0.2 * i)), True, False, False, False) for i in range(801)]  # to 360 deg
    assert feed(j, turn) is None and j.risen
    assert feed(j, [(wrapped(D(300)), True, False, False, True)] * 21) is Outcome.FELL


def test_ordinary_trials_are_judged_exactly_as_before():
    """Real trials of the simulated robot, each judged on its true contacts (the Gymnasium env's
    way) and on kinematics with the clearance (the learners' and the daemon's), by the judge and
    by the signed rule before, every tick: the PD servo's own stand-up, random fold-and-rise
    sequences (bench/engines.py's draw: falls back, falls forward past theta_m -90 deg, time
    limits) and a hop on full hip torque. None crosses 180 deg, and the two rules agree on every
    tick. A kick over backwards on full knee torque crosses it, and only there do they part."""
    import numpy as np

    from standup.drivers.kinematics import Kinematics
    from standup.learning.rewards import servo_joint_torque
    from standup.sim_bus.robot import SERVO_B, SERVO_K, SimRobot

    robot = SimRobot()
    kin = Kinematics(robot.cfg.model.path)  # type: ignore[union-attr]
    lift = TaskRules().lift_height

    def goals(seq):
        """PD torques toward [(hip, knee, seconds), ...] in turn (physics order q: knee 3, hip 4)."""
        ticks = [(h, k) for h, k, sec in seq for _ in range(int(round(sec / robot.dt)))]
        return lambda i, q, v: (SERVO_K * (ticks[i][0] - q[4]) - SERVO_B * v[4],
                                SERVO_K * (ticks[i][1] - q[3]) - SERVO_B * v[3])

    folded: list[int] = []

    def stand(i, q, v):
        """eq. 3.18's servo to hip -143 / knee 5 deg until within 7 deg, then straight (bench/e1_paths.py)."""
        if not folded and abs(q[4] - D(-143)) < D(7) and abs(q[3] - D(5)) < D(7):
            folded.append(i)
        h, k = (0.0, 0.0) if folded else (D(-143), D(5))
        return (servo_joint_torque(h, q[4], v[4], 0.0, SERVO_K, SERVO_B, 24.0),
                servo_joint_torque(k, q[3], v[3], 0.0, SERVO_K, SERVO_B, 24.0))

    rng = np.random.default_rng(0)
    trials = [stand]
    for _ in range(8):
        fold = (D(rng.uniform(-150, -90)), D(rng.uniform(0, 30)), rng.uniform(0.2, 0.8))
        rise = (D(rng.uniform(-60, 0)), D(rng.uniform(0, 30)), rng.uniform(0.1, 0.6))
        trials.append(goals([fold, rise, (0.0, 0.0, 3.0 - fold[2] - rise[2])]))
    trials += [lambda i, q, v: (24.0, 0.0), lambda i, q, v: (0.0, 24.0)]
    seen = []
    for torques in trials:
        robot.reset()
        judges = [TrialJudge(), SignedJudge(), TrialJudge(), SignedJudge()]
        turns = 0
        for i in range(2999):
            robot.step(*torques(i, robot.physics.q, robot.physics.v))
            t = robot.truth()
            theta_m = kin.task_state(t.pitch, t.hip, t.knee)[0]
            touching, clear = kin.contacts(), kin.clear(lift)
            out = [judges[0].update(t.t, t.theta_m, *t.touching()), judges[1].update(t.t, t.theta_m, *t.touching()),
                   judges[2].update(t.t, theta_m, *touching, clear=clear),
                   judges[3].update(t.t, theta_m, *touching, clear=clear)]
            turns |= judges[0]._theta_m.turns or judges[2]._theta_m.turns
            if not turns:
                assert out[0] is out[1] and out[2] is out[3]
                assert judges[0].risen == judges[1].risen and judges[2].risen == judges[3].risen
            if all(o is not None for o in out):
                break
        seen.append([o.value if o else "time limit" for o in out] if turns else out[0].value if out[0] else "time limit")
    assert seen[0] == "stood" and seen[-2] == "jumped"
    assert {"fell", "time limit"} <= set(seen[1:-2]) and all(isinstance(s, str) for s in seen[:-1])
    # kicked over: lying on its back at the limit; by the signed rule on true contacts, a fall
    assert seen[-1][0] == seen[-1][2] == "time limit" and seen[-1][1] == "fell"
