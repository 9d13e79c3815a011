"""Ground contacts from kinematics read the heights task_state leaves behind: the same answer as
a kinematics pass of their own, for any posture; task_state's compiled pass gives Pinocchio's
numbers bit for bit."""

from __future__ import annotations

import math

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
        z = {n: xz[1] for n, xz in kin.places(mid, hip, 0.0).items()}
        lo, hi = (mid, hi) if z["head"] > z["toe"] else (lo, mid)
    for bias in np.radians([-2.0, 0.0, 2.0]):
        kin.task_state(mid + bias, hip, 0.0)
        assert kin.clear(0.04)[1] is False
    kin.task_state(0.0, 0.0, 0.0)                    # upright: hip and head far off the floor
    assert kin.clear(0.04) == (True, True) and kin.contacts() == (True, False, False, False)


def test_task_state_is_pinocchios_centre_of_mass_and_frames_bit_for_bit():
    """The compiled pass against Pinocchio's centerOfMass and frame placements (com_offset), at
    random postures and at round ones: the same floats, not merely close (module doc of
    drivers.kinematics: the trial records depend on the last bit)."""
    kin = Kinematics()
    rng = np.random.default_rng(11)
    postures = rng.uniform([-np.pi, -2.7, -2.7], [np.pi, 2.7, 2.7], size=(3000, 3))
    postures[:300] = np.round(postures[:300], 1)
    for pitch, hip, knee in postures:
        got, above = kin.task_state(pitch, hip, knee), list(kin._above_lowest())
        cx, cz = kin.com_offset(pitch, hip, knee)           # Pinocchio's own pass
        oMf = kin.data.oMf
        z = [float(oMf[kin.model.getFrameId(n)].translation[2]) for n in POINTS]
        foot = 0.5 * (z[0] + z[1])
        assert got == (math.atan2(cx, cz), z[4] - foot, z[3] - foot)
        assert above == [v - min(z) for v in z]
