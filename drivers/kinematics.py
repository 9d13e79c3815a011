"""Task-level kinematics from measured angles, with Pinocchio on the same URDF the simulator
and the viewer use: centre-of-mass angle theta_m (Fig. 3.1), head and hip heights.

The robot is placed with its foot centre (midway between the toe and heel frames) at the
origin, which is where it stands on the ground: heights are then above the foot. Which parts
touch the ground comes from the posture alone (`contacts`): a flat floor under the robot's lowest
point, the parts within `contact_height` of it touching (the real robot has no contact sensors).

`task_state`, which the task rules ask for every 1 ms tick, is compiled (`_posture`, numba): the
same products and sums, in the same order, as Pinocchio's `centerOfMass` (its forward and
backward passes) and `updateFramePlacements` on this planar chain, so bit for bit the same
numbers (tests/drivers/test_contacts.py checks them at random postures): `judged`, the task
rules' three questions of a tick, costs 2.0-2.5 us of CPU against 17-18 us through the bindings
(centerOfMass, updateFramePlacements, five frame reads; measured on a busy core, 2026-12-22).
Why the same order matters: the stand-up's outcome is chaotic in small changes
(docs/DESIGN.md), so a last-bit difference in theta_m would change the trial records after a
few trials. The robot model's plain-float chain (standup.model.chain.PlanarChain, what the
simulator's bookkeeping and L come from) agrees with Pinocchio to 1e-12
(tests/model/test_robot_model.py) but sums in another order: its theta_m and head height differ
from these in the last bits at 43 % and 55 % of 2000 random postures. The per-tick path keeps
Pinocchio's order; the robot's constants (L, u_max) are the model's, not this module's.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
from numba import njit

from standup.config import default_path

#: The frames that can touch the ground, as (foot: toe, heel), knee, hip, head.
POINTS = ("toe", "heel", "knee_point", "hip_point", "head")

_F64 = "float64"


@njit(f"UniTuple({_F64}, 8)({_F64}, {_F64}, {_F64}, {_F64}[:, ::1], {_F64}[:, ::1])", cache=True)
def _posture(pitch: float, hip: float, knee: float, chain: np.ndarray, frames: np.ndarray) -> tuple:
    """(theta_m rad, head and hip heights above the foot centre m, then the POINTS' heights
    above the lowest of them m) of a posture, as Pinocchio computes them (module doc).

    chain (3, 6): per joint (root, knee, hip) its placement's x, z in its parent, the axis sign
    (+1 about +y, -1 about -y), mass kg, lever x, z m (its body's centre of mass). frames (5, 3):
    per POINT its joint (0, 1, 2) and its placement's x, z in that joint's frame. Rotations about
    y act on (x, z) as [[c, s sgn], [-s sgn, c]]; the y terms of Pinocchio's 3 x 3 products are
    zeros, which add nothing to a sum whatever the order."""
    angle = (pitch, knee, hip)
    r00 = np.empty(3)
    r02 = np.empty(3)
    r20 = np.empty(3)
    r22 = np.empty(3)
    px = np.empty(3)
    pz = np.empty(3)
    # joint-local rotations liMi (x-z block) and the forward pass oMi = oMparent * liMi
    l00 = np.empty(3)
    l02 = np.empty(3)
    l20 = np.empty(3)
    l22 = np.empty(3)
    for i in range(3):
        c, s = math.cos(angle[i]), math.sin(angle[i]) * chain[i, 2]
        l00[i], l02[i], l20[i], l22[i] = c, s, -s, c
        if i == 0:
            r00[0], r02[0], r20[0], r22[0] = c, s, -s, c
            px[0], pz[0] = chain[0, 0], chain[0, 1]
        else:
            a00, a02, a20, a22 = r00[i - 1], r02[i - 1], r20[i - 1], r22[i - 1]
            r00[i], r02[i] = a00 * c + a02 * -s, a00 * s + a02 * c
            r20[i], r22[i] = a20 * c + a22 * -s, a20 * s + a22 * c
            tx, tz = chain[i, 0], chain[i, 1]
            px[i], pz[i] = px[i - 1] + (a00 * tx + a02 * tz), pz[i - 1] + (a20 * tx + a22 * tz)
    # the centre of mass: Pinocchio's backward pass, com[parent] += R_i com[i] + m_i t_i (liMi)
    cx = chain[2, 3] * chain[2, 4]
    cz = chain[2, 3] * chain[2, 5]
    mass = chain[2, 3]
    for i in (2, 1):
        m_parent = chain[i - 1, 3]
        bx, bz = m_parent * chain[i - 1, 4], m_parent * chain[i - 1, 5]
        tx, tz = chain[i, 0], chain[i, 1]
        cx, cz = (bx + ((l00[i] * cx + l02[i] * cz) + mass * tx),
                  bz + ((l20[i] * cx + l22[i] * cz) + mass * tz))
        mass = m_parent + mass
    tx, tz = chain[0, 0], chain[0, 1]
    cx, cz = 0.0 + ((l00[0] * cx + l02[0] * cz) + mass * tx), 0.0 + ((l20[0] * cx + l22[0] * cz) + mass * tz)
    mass = 0.0 + mass
    cx, cz = cx / mass, cz / mass
    # the frames: oMf = oMi * placement
    fx = np.empty(5)
    fz = np.empty(5)
    for f in range(5):
        j, x, z = int(frames[f, 0]), frames[f, 1], frames[f, 2]
        fx[f] = px[j] + (r00[j] * x + r02[j] * z)
        fz[f] = pz[j] + (r20[j] * x + r22[j] * z)
    foot_z = 0.5 * (fz[0] + fz[1])
    theta_m = math.atan2(cx - 0.5 * (fx[0] + fx[1]), cz - foot_z)
    low = min(fz[0], fz[1], fz[2], fz[3], fz[4])
    return (theta_m, fz[4] - foot_z, fz[3] - foot_z,
            fz[0] - low, fz[1] - low, fz[2] - low, fz[3] - low, fz[4] - low)


class Kinematics:
    """theta_m and point heights of a posture (pitch theta0, hip theta1, knee theta2 in rad).

    contact_height: m above the lowest contact point within which a part touches the floor."""

    def __init__(self, urdf: str | Path | None = None, contact_height: float = 0.01) -> None:
        root = pin.JointModelComposite()
        root.addJoint(pin.JointModelPX())
        root.addJoint(pin.JointModelPZ())
        root.addJoint(pin.JointModelRY())
        self.model = pin.buildModelFromUrdf(str(urdf or default_path("robot.urdf")), root)
        self.data = self.model.createData()
        self._fid = {n: self.model.getFrameId(n) for n in POINTS}
        self._points = [self._fid[n] for n in POINTS]
        self._ankle = self.model.getFrameId("link3")          # the foot link's own frame
        self.contact_height = contact_height
        self._above: list[float] | None = None
        self._chain, self._frames = self._planar_chain()

    def _planar_chain(self) -> tuple[np.ndarray, np.ndarray]:
        """`_posture`'s arrays from the model, which must be the robot's planar chain: the root
        (x, z, pitch), then two joints about +-y, every placement and lever in the x-z plane."""
        m = self.model
        chain = np.zeros((3, 6))
        for i in (1, 2, 3):
            joint, place, body = m.joints[i], m.jointPlacements[i], m.inertias[i]
            t, lever = place.translation, body.lever
            if i == 1:
                sign = 1.0
            else:
                axis = joint.extract().axis if joint.shortname() == "JointModelRevoluteUnaligned" else None
                sign = float(axis[1]) if axis is not None and abs(axis[1]) == 1.0 else 0.0
            if (m.parents[i] != i - 1 or not sign or t[1] != 0.0 or lever[1] != 0.0
                    or not np.array_equal(place.rotation, np.eye(3))):
                raise ValueError(f"Kinematics: {m.names[i]} is not a planar chain's joint about y")
            chain[i - 1] = (t[0], t[2], sign, body.mass, lever[0], lever[2])
        frames = np.zeros((len(POINTS), 3))
        for k, fid in enumerate(self._points):
            f = m.frames[fid]
            t = f.placement.translation
            if f.parentJoint not in (1, 2, 3) or t[1] != 0.0 or not np.array_equal(f.placement.rotation, np.eye(3)):
                raise ValueError(f"Kinematics: frame {POINTS[k]} is not in its link's x-z plane")
            frames[k] = (f.parentJoint - 1, t[0], t[2])
        return chain, frames

    def theta_m(self, pitch: float, hip: float, knee: float) -> float:
        """Angle (rad) from the vertical of the line from the foot centre to the centre of mass:
        +pi/2 lying with the head towards +x, 0 upright (Fig. 3.1)."""
        return self.task_state(pitch, hip, knee)[0]

    def com_offset(self, pitch: float, hip: float, knee: float) -> tuple[float, float]:
        """The centre of mass (x, z) in m from the foot centre, from one kinematics pass (the
        Rerun writer draws it and takes theta_m = atan2(x, z) from it); the frame placements
        in `data` are this posture's afterwards."""
        q = np.array([0.0, 0.0, pitch, knee, hip])
        com = pin.centerOfMass(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        self._above = None                       # the contact points' heights, read when asked
        oMf = self.data.oMf
        toe, heel = oMf[self._fid["toe"]].translation, oMf[self._fid["heel"]].translation
        self._foot_z = 0.5 * (toe[2] + heel[2])
        return float(com[0] - 0.5 * (toe[0] + heel[0])), float(com[2] - self._foot_z)

    def task_state(self, pitch: float, hip: float, knee: float) -> tuple[float, float, float]:
        """(theta_m in rad, head height in m, hip height in m) from one compiled kinematics pass
        (`_posture`, Pinocchio's numbers); `contacts` and `clear` answer for this posture after."""
        theta_m, head, hip_height, *above = _posture(float(pitch), float(hip), float(knee), self._chain,
                                                     self._frames)
        self._above = above
        return theta_m, head, hip_height

    def judged(self, pitch: float, hip: float, knee: float, height: float) -> tuple[
            tuple[float, float, float], tuple[bool, bool, bool, bool], tuple[bool, bool]]:
        """(`task_state`, `contacts`, `clear(height)`) of a posture in one call: what the task
        rules read every tick."""
        theta_m, head, hip_height, *above = _posture(float(pitch), float(hip), float(knee), self._chain,
                                                     self._frames)
        self._above = above
        h = self.contact_height
        toe, heel, kn, hp, hd = above
        return ((theta_m, head, hip_height), (toe <= h or heel <= h, kn <= h, hp <= h, hd <= h),
                (hp > height, hd > height))

    def contacts(self) -> tuple[bool, bool, bool, bool]:
        """(foot, knee, hip, head) touching a flat floor, for the posture `task_state` (or
        `com_offset`, `places`) placed last: no kinematics pass of its own."""
        toe, heel, knee, hip, head = (v <= self.contact_height for v in self._above_lowest())
        return toe or heel, knee, hip, head

    def clear(self, height: float) -> tuple[bool, bool]:
        """(hip, head) more than `height` (m) above the lowest contact point, for the posture
        `task_state` placed last: off the ground beyond what a sensor's error could make them."""
        above = self._above_lowest()
        return above[3] > height, above[4] > height

    def _above_lowest(self) -> list[float]:
        """The POINTS' heights above the lowest of them (m), in the posture task_state placed
        last; read once per posture however many of contacts and clear ask."""
        if self._above is None:
            oMf = self.data.oMf
            z = [float(oMf[f].translation[2]) for f in self._points]
            low = min(z)
            self._above = [v - low for v in z]
        return self._above

    def places(self, pitch: float, hip: float, knee: float, x: float = 0.0,
               z: float = 0.0) -> dict[str, tuple[float, float]]:
        """World (x, z) in m of the foot's frame origin ("ankle", where the shank starts) and of
        the POINTS, with that origin at (x, z) (the simulator's base position, sim_bus.robot
        GroundTruth.x and .z): what a drawing of the robot needs. The frame placements in `data`
        are this posture's afterwards, as after `task_state`."""
        pin.framesForwardKinematics(self.model, self.data, np.array([x, z, pitch, knee, hip]))
        self._above = None
        oMf = self.data.oMf
        out = {"ankle": (float(oMf[self._ankle].translation[0]), float(oMf[self._ankle].translation[2]))}
        for n in POINTS:
            p = oMf[self._fid[n]].translation
            out[n] = (float(p[0]), float(p[2]))
        return out

    def heights(self, pitch: float, hip: float, knee: float) -> tuple[float, float]:
        """(head, hip) heights in m above the foot centre."""
        _, head, hip_height = self.task_state(pitch, hip, knee)
        return head, hip_height
