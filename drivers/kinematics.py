"""Task-level kinematics from measured angles, with Pinocchio on the same URDF the simulator
and the viewer use: centre-of-mass angle theta_m (Fig. 3.1), head and hip heights.

The robot is placed with its foot centre (midway between the toe and heel frames) at the
origin, which is where it stands on the ground: heights are then above the foot. Which parts
touch the ground comes from the posture alone (`contacts`): a flat floor under the robot's lowest
point, the parts within `contact_height` of it touching (the real robot has no contact sensors).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin

from standup.config import default_path

#: The frames that can touch the ground, as (foot: toe, heel), knee, hip, head.
POINTS = ("toe", "heel", "knee_point", "hip_point", "head")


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
        self.total_length = self._length()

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
        """(theta_m in rad, head height in m, hip height in m) from one kinematics pass; the
        frame placements in `data` are this posture's afterwards."""
        cx, cz = self.com_offset(pitch, hip, knee)
        oMf, fz = self.data.oMf, self._foot_z
        return (math.atan2(cx, cz), float(oMf[self._fid["head"]].translation[2] - fz),
                float(oMf[self._fid["hip_point"]].translation[2] - fz))

    def contacts(self) -> tuple[bool, bool, bool, bool]:
        """(foot, knee, hip, head) touching a flat floor, for the posture `task_state` placed
        last (its frame placements): no kinematics pass of its own."""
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

    def _length(self) -> float:
        """Total length L of the straight robot, foot centre to head (eq. 3.10, 3.22), m."""
        head, _ = self.heights(0.0, 0.0, 0.0)
        return head
