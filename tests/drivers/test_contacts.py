"""Ground contacts from kinematics read the frame placements task_state leaves behind: the same
answer as a kinematics pass of their own, for any posture."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from standup.drivers.kinematics import POINTS, Kinematics


def own_pass(kin: Kinematics, pitch: float, hip: float, knee: float, h: float = 0.01):
    m, d = kin.model, kin.model.createData()
    pin.forwardKinematics(m, d, np.array([0.0, 0.0, pitch, knee, hip]))
    pin.updateFramePlacements(m, d)
    z = [float(d.oMf[m.getFrameId(n)].translation[2]) for n in POINTS]
    toe, heel, kn, hp, hd = (v <= min(z) + h for v in z)
    return toe or heel, kn, hp, hd


def test_contacts_after_task_state_equal_their_own_kinematics_pass():
    kin = Kinematics()
    rng = np.random.default_rng(3)
    seen = set()
    postures = [(np.radians(90.0), 0.0, 0.0), (0.0, 0.0, 0.0), (np.radians(-90.0), 0.0, 0.0)]
    postures += [tuple(x) for x in rng.uniform([-np.pi, -2.6, -2.6], [np.pi, 2.6, 2.6], size=(300, 3))]
    for pitch, hip, knee in postures:
        kin.task_state(pitch, hip, knee)
        got = kin.contacts()
        assert got == own_pass(kin, pitch, hip, knee)
        seen.add(got)
    assert len(seen) >= 4            # the postures touch the floor in different ways


def test_the_propping_head_is_not_clear_of_the_ground_with_a_biased_pitch():
    """The prop (foot and head on the floor) as kinematics on a pitch 2 deg off sees it: the
    head within the clearance of the lowest point, though perhaps past the contact height."""
    kin = Kinematics()
    hip = np.radians(-120.0)
    # the pitch that puts the head and the toe at one height, by bisection
    lo, hi = np.radians(0.0), np.radians(179.0)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        kin.task_state(mid, hip, 0.0)
        z = {n: float(kin.data.oMf[kin.model.getFrameId(n)].translation[2]) for n in POINTS}
        lo, hi = (mid, hi) if z["head"] > z["toe"] else (lo, mid)
    for bias in np.radians([-2.0, 0.0, 2.0]):
        kin.task_state(mid + bias, hip, 0.0)
        assert kin.clear(0.04)[1] is False
    kin.task_state(0.0, 0.0, 0.0)                    # upright: hip and head far off the floor
    assert kin.clear(0.04) == (True, True) and kin.contacts() == (True, False, False, False)
