"""Controllers behind one interface, switchable while the loop runs (ros2_control style).

A controller turns the state estimate into joint torques (hip, knee) in N m; NaN means "not
commanded" for that joint and is sent as zero with the enable bit as the state machine says.
Saturation, joint limits and watchdogs are the safety layer's job, not the controller's.
The learned controller (eq. 3.18 with the actor's feedback) joins these when weights are
loaded.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

from standup.drivers.estimator import StateEstimate
from standup.learning.rewards import SERVO_B, SERVO_K


class Controller(ABC):
    name = "controller"

    def start(self, est: StateEstimate, t: float) -> None:  # noqa: B027 (an optional hook: most need none)
        """Called on the control thread when the controller is switched in."""

    @abstractmethod
    def compute(self, est: StateEstimate, t: float) -> tuple[float, float]:
        """Torques (hip, knee) in N m for this tick."""

    @property
    def done(self) -> bool:
        """A finite controller (a posture sequence) says when it has finished."""
        return False

    def describe(self) -> dict[str, object]:
        return {"name": self.name}


class ZeroTorque(Controller):
    name = "zero"

    def compute(self, est: StateEstimate, t: float) -> tuple[float, float]:
        return 0.0, 0.0


@dataclass
class Damping(Controller):
    """tau = -b * joint rate: the joints move freely but slowly (a safe default when armed)."""

    b: float = 0.5                  # N m s/rad
    name = "damping"

    def compute(self, est: StateEstimate, t: float) -> tuple[float, float]:
        return -self.b * est.hip_rate, -self.b * est.knee_rate


@dataclass
class PDHold(Controller):
    """Hold a posture with the servo part of eq. 3.18: tau_j = k (goal_j - theta_j) - b thetadot_j."""

    hip_goal: float = 0.0           # rad
    knee_goal: float = 0.0          # rad
    k: float = SERVO_K              # N m/rad
    b: float = SERVO_B              # N m s/rad
    name = "pd_hold"

    def compute(self, est: StateEstimate, t: float) -> tuple[float, float]:
        return (self.k * (self.hip_goal - est.hip) - self.b * est.hip_rate,
                self.k * (self.knee_goal - est.knee) - self.b * est.knee_rate)

    def describe(self) -> dict[str, object]:
        return {"name": self.name, "hip_goal_deg": math.degrees(self.hip_goal),
                "knee_goal_deg": math.degrees(self.knee_goal)}


# A stand-up-like posture sequence (hip, knee) in deg: props on the head, crouches, then heads
# for upright. The default of `standup ctl start` and of the loop and physics benchmarks.
DEFAULT_SEQUENCE_DEG = ((-100.0, 20.0), (-140.0, 25.0), (-60.0, 10.0), (0.0, 0.0))


class PostureSequence(Controller):
    """Sub-goals (hip, knee) in rad, each held by the PD servo until the joints are within
    `reach` of it or `time_limit` seconds pass (sec. 3.2.3); the last one is held on."""

    name = "posture_sequence"

    def __init__(self, goals: list[tuple[float, float]], reach: float = math.radians(10.0),
                 time_limit: float = 1.5, k: float = SERVO_K, b: float = SERVO_B) -> None:
        if not goals:
            raise ValueError("a posture sequence needs at least one sub-goal")
        self.goals = list(goals)
        self.reach = reach
        self.time_limit = time_limit
        self.pd = PDHold(*self.goals[0], k=k, b=b)
        self.index = 0
        self.t_goal = 0.0

    def start(self, est: StateEstimate, t: float) -> None:
        self.index = 0
        self.t_goal = t
        self.pd.hip_goal, self.pd.knee_goal = self.goals[0]

    def compute(self, est: StateEstimate, t: float) -> tuple[float, float]:
        last = self.index == len(self.goals) - 1
        if not last:
            gh, gk = self.goals[self.index]
            if math.hypot(est.hip - gh, est.knee - gk) < self.reach or t - self.t_goal >= self.time_limit:
                self.index += 1
                self.t_goal = t
                self.pd.hip_goal, self.pd.knee_goal = self.goals[self.index]
        return self.pd.compute(est, t)

    @property
    def done(self) -> bool:
        return self.index == len(self.goals) - 1

    def describe(self) -> dict[str, object]:
        return {"name": self.name, "index": self.index, "goals_deg": [
            (math.degrees(h), math.degrees(k)) for h, k in self.goals]}
