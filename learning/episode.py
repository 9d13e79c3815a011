"""What passes between a learner and whatever runs the robot, once per learning step.

The offline simulator (sim_bus.learning_env), the daemon on the simulated robot behind the bus
and the daemon on the real robot all give the learner the same `Observation` every 10 ms and
take the same `ServoCommand` back; the 1 ms servo of eq. 3.18 runs on their side with the
freshest state estimate. The plain actor-critic of sec. 3.3.3 (learning.plain) has no servo and
sends a `TorqueCommand` instead.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from standup.learning.task import Outcome

# The one-joint robot of sec. 3.3.2: "theta2 fixed to 0 by servo control", stiffly, whatever
# the command says for the knee.
KNEE_LOCK_K = 300.0   # N m/rad
KNEE_LOCK_B = 6.0     # N m s/rad


def knee_lock_torque(knee: float, knee_rate: float) -> float:
    """The one-joint robot's knee held at 0 (sec. 3.3.2), N m."""
    return -KNEE_LOCK_K * knee - KNEE_LOCK_B * knee_rate


@dataclass(slots=True)
class Observation:
    """t: s since the trial started. x: the lower level's state (theta0, theta1, theta2,
    rates) in rad and rad/s (sec. 3.2.3). theta_m: centre-of-mass angle, rad (Fig. 3.1).
    head_height: m above the foot. outcome: set once the task rules decide the trial.
    An environment gives each observation its own `x`, never written afterwards: agents keep
    it as the previous state of the next learning update without copying it."""

    t: float
    x: np.ndarray
    theta_m: float
    head_height: float
    outcome: Outcome | None = None


@dataclass(slots=True)
class ServoCommand:
    """Eq. 3.18's inputs held for one learning step: the sub-goal joint angles theta_hat (rad)
    and the learned term f(x) + sigma n (dimensionless, inside h) per joint (hip, knee)."""

    hip_goal: float
    knee_goal: float
    hip_feedback: float = 0.0
    knee_feedback: float = 0.0


@dataclass(slots=True)
class DisturbedServoCommand(ServoCommand):
    """A `ServoCommand` with the robust lower level's disturbance (sec. 5.5,
    learning.robust_lower): torques (N m) the simulated robot adds at its joints besides the
    motors' while the command is held. Only the offline environment applies them."""

    hip_disturbance: float = 0.0
    knee_disturbance: float = 0.0


@dataclass(slots=True)
class TorqueCommand:
    """Joint torques (N m) held for one learning step, with no servo (sec. 3.3.3).

    hip_range: (lo, hi) in rad, the hip's allowed range ("We limited the range of joint angle
    to -150 <= theta1 <= 0", sec. 3.3.3), enforced by the robot side at its servo rate; None
    leaves only the mechanical stops."""

    hip: float
    knee: float = 0.0
    hip_range: tuple[float, float] | None = None


Command = ServoCommand | TorqueCommand


class Agent(Protocol):
    """A learner the trainer can run trials with (learning.hierarchy.HierarchicalAgent,
    learning.plain.PlainAgent): the first command of a trial, then one per observation until
    None, after which `record` describes the trial."""

    trials: int
    successes: int

    def start_trial(self, obs: Observation) -> Command:
        """A new trial from the lying robot; the first command."""

    def step(self, obs: Observation) -> Command | None:
        """The next command, or None when the trial is over."""


class Environment(Protocol):
    """A robot the trainer can run trials on."""

    learning_dt: float

    def reset(self) -> Observation:
        """Start a trial: the robot lying at rest."""

    def advance(self, command: Command) -> Observation:
        """Run the servo with `command` (or apply the torques) for one learning step and
        observe."""
