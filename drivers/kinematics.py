"""Task-level kinematics from measured angles, with Pinocchio on the same URDF the simulator
and the viewer use: centre-of-mass angle theta_m (Fig. 3.1), head and hip heights.

The robot is placed with its foot centre (midway between the toe and heel frames) at the
origin, which is where it stands on the ground: heights are then above the foot.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin

from standup.config import default_path


class Kinematics:
    """theta_m and point heights of a posture (pitch theta0, hip theta1, knee theta2 in rad)."""

    def __init__(self, urdf: str | Path | None = None) -> None:
        root = pin.JointModelComposite()
        root.addJoint(pin.JointModelPX())
        root.addJoint(pin.JointModelPZ())
        root.addJoint(pin.JointModelRY())
        self.model = pin.buildModelFromUrdf(str(urdf or default_path("robot.urdf")), root)
        self.data = self.model.createData()
        self._fid = {n: self.model.getFrameId(n) for n in ("toe", "heel", "hip_point", "head")}
        self.total_length = self._length()

    def _place(self, pitch: float, hip: float, knee: float) -> np.ndarray:
        q = np.array([0.0, 0.0, pitch, knee, hip])
        pin.forwardKinematics(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        toe = self.data.oMf[self._fid["toe"]].translation
        heel = self.data.oMf[self._fid["heel"]].translation
        return 0.5 * (toe + heel)

    def theta_m(self, pitch: float, hip: float, knee: float) -> float:
        """Angle (rad) from the vertical of the line from the foot centre to the centre of mass:
        +pi/2 lying with the head towards +x, 0 upright (Fig. 3.1)."""
        foot = self._place(pitch, hip, knee)
        com = pin.centerOfMass(self.model, self.data, np.array([0.0, 0.0, pitch, knee, hip]))
        return math.atan2(com[0] - foot[0], com[2] - foot[2])

    def task_state(self, pitch: float, hip: float, knee: float) -> tuple[float, float, float]:
        """(theta_m in rad, head height in m, hip height in m) from one kinematics pass."""
        q = np.array([0.0, 0.0, pitch, knee, hip])
        com = pin.centerOfMass(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        oMf = self.data.oMf
        toe, heel = oMf[self._fid["toe"]].translation, oMf[self._fid["heel"]].translation
        fx, fz = 0.5 * (toe[0] + heel[0]), 0.5 * (toe[2] + heel[2])
        return (math.atan2(com[0] - fx, com[2] - fz), float(oMf[self._fid["head"]].translation[2] - fz),
                float(oMf[self._fid["hip_point"]].translation[2] - fz))

    def heights(self, pitch: float, hip: float, knee: float) -> tuple[float, float]:
        """(head, hip) heights in m above the foot centre."""
        foot = self._place(pitch, hip, knee)
        return (float(self.data.oMf[self._fid["head"]].translation[2] - foot[2]),
                float(self.data.oMf[self._fid["hip_point"]].translation[2] - foot[2]))

    def _length(self) -> float:
        """Total length L of the straight robot, foot centre to head (eq. 3.10, 3.22), m."""
        head, _ = self.heights(0.0, 0.0, 0.0)
        return head
