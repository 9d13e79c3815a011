"""The robot's forward kinematics in plain floats: the planar chain link3 -> link2 -> link1.

Coordinates q = [x, z, pitch, knee, hip] (m, rad): link3's joint origin at (x, z), body angles
phi3 = pitch, phi2 = phi3 + s_k knee, phi1 = phi2 + s_h hip (rotations about +y, s_k and s_h the
URDF's joint axis signs), each link stacked along its local +z. A point (lx, lz) of a link whose
origin is (ox, oz) at angle phi is at (ox + cos(phi) lx + sin(phi) lz, oz - sin(phi) lx + cos(phi) lz).
tests/model/test_chain.py checks the chain against Pinocchio's kinematics on the same URDF.
"""

from __future__ import annotations

import math

from standup.model.robot import LINKS, UrdfModel

BODY_INDEX = {name: i for i, name in enumerate(LINKS)}  # 0 link3, 1 link2, 2 link1


class PlanarChain:
    """Joint origins, frame positions, the centre of mass and theta_m (Fig. 3.1) of a posture."""

    def __init__(self, model: UrdfModel) -> None:
        links = {lp.name: lp for lp in model.links}
        self.frames = model.frames
        self.length = tuple(links[n].length for n in LINKS)
        self.com_offset = tuple(links[n].com for n in LINKS)
        self.sign_knee, self.sign_hip = model.joint_axis_sign
        toe, heel = model.frames["toe"], model.frames["heel"]
        if toe[0] != "link3" or heel[0] != "link3":
            raise ValueError(f"{model.path}: toe and heel must be frames of link3")
        self.foot_centre = (0.5 * (toe[1] + heel[1]), 0.5 * (toe[2] + heel[2]))   # in link3, m

    def origins(self, q: list[float] | tuple[float, ...]) -> tuple[float, ...]:
        """Joint origins (m) and absolute angles (rad, about +y) per body, in LINKS order:
        (x3, z3, phi3, x2, z2, phi2, x1, z1, phi1)."""
        x3, z3, phi3 = q[0], q[1], q[2]
        phi2 = phi3 + self.sign_knee * q[3]
        phi1 = phi2 + self.sign_hip * q[4]
        l3, l2, _ = self.length
        x2 = x3 + l3 * math.sin(phi3)
        z2 = z3 + l3 * math.cos(phi3)
        x1 = x2 + l2 * math.sin(phi2)
        z1 = z2 + l2 * math.cos(phi2)
        return x3, z3, phi3, x2, z2, phi2, x1, z1, phi1

    def point(self, o: tuple[float, ...], name: str) -> tuple[float, float]:
        """World (x, z) in m of the URDF frame `name`, for the origins `o` of `origins`."""
        link, lx, lz = self.frames[name]
        body = BODY_INDEX[link]
        ox, oz, phi = o[3 * body: 3 * body + 3]
        c, s = math.cos(phi), math.sin(phi)
        return ox + c * lx + s * lz, oz - s * lx + c * lz

    def com(self, o: tuple[float, ...], masses: tuple[float, ...]) -> tuple[float, float]:
        """Whole-body centre of mass (x, z) in m, for the origins `o` and the links' masses (kg,
        LINKS order)."""
        mx = mz = 0.0
        for body in range(3):
            ox, oz, phi = o[3 * body: 3 * body + 3]
            c = self.com_offset[body]
            mx += masses[body] * (ox + c * math.sin(phi))
            mz += masses[body] * (oz + c * math.cos(phi))
        total = sum(masses)
        return mx / total, mz / total

    def theta_m(self, q: list[float] | tuple[float, ...], masses: tuple[float, ...]) -> float:
        """Angle (rad) from the vertical of the line from the foot centre (midway between toe and
        heel) to the centre of mass: +pi/2 lying, 0 upright (Fig. 3.1)."""
        o = self.origins(q)
        cx, cz = self.com(o, masses)
        x3, z3, phi3 = o[0], o[1], o[2]
        lx, lz = self.foot_centre
        fx = x3 + math.cos(phi3) * lx + math.sin(phi3) * lz
        fz = z3 - math.sin(phi3) * lx + math.cos(phi3) * lz
        return math.atan2(cx - fx, cz - fz)

    @property
    def total_length(self) -> float:
        """L of eq. 3.10 and 3.22, m: the straight robot's head above its foot centre."""
        o = self.origins((0.0, 0.0, 0.0, 0.0, 0.0))
        return self.point(o, "head")[1] - self.foot_centre[1]
