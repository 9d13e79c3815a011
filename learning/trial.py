"""One trial path: a learner's trial tick by tick, the same offline (sim_bus.learning_env) and in
the daemon (daemon/controllers/learned.py).

Per tick (1 ms) the caller gives the state estimate (what the real robot has) and:

1. `observe`: the task rules judge the tick from kinematics on the estimate (theta_m and which
   parts touch a flat floor: the real robot has no contact sensors); when the learner is due,
   `period` ticks after its last command (10 ms, sec. 3.4) or at once when the rules decided
   the trial, the `Observation` it is due; the caller gives it to the learner and `hold`s the
   command that comes back;
2. `torques`: eq. 3.18's servo toward the held command's sub-goal plus its learned term, with
   this tick's estimate.

The trial starts with `begin` (the first observation, the learner's first command held). A
command computed from a tick's estimate drives from that same tick, offline and in the daemon,
so the two see the same sequence of estimates, commands and judgements.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from standup.learning.episode import Command, Observation, ServoCommand, knee_lock_torque
from standup.learning.rewards import servo_joint_torque
from standup.learning.task import TaskRules, TrialJudge

#: The state estimate of a tick: drivers.estimator.StateEstimate (its pitch, hip, knee and their
#: rates, rad and rad/s), whichever path made it.
Estimate = Any


class TaskKinematics(Protocol):
    """The robot's kinematics on measured angles (drivers.kinematics.Kinematics)."""

    def task_state(self, pitch: float, hip: float, knee: float) -> tuple[float, float, float]:
        """(theta_m rad, head height m, hip height m) of a posture."""

    def contacts(self) -> tuple[bool, bool, bool, bool]:
        """(foot, knee, hip, head) touching a flat floor, in the posture task_state placed last."""

    def clear(self, height: float) -> tuple[bool, bool]:
        """(hip, head) more than `height` (m) off the floor, in that posture."""

    def judged(self, pitch: float, hip: float, knee: float, height: float) -> tuple[
            tuple[float, float, float], tuple[bool, bool, bool, bool], tuple[bool, bool]]:
        """(task_state, contacts, clear(height)) of a posture in one call."""


class TrialStepper:
    """The task rules, the learner's cadence and eq. 3.18's servo for one trial at a time.

    Args:
        kin: the robot's kinematics. period: ticks between the learner's steps.
        rules: the task rules. k, b, u_max: eq. 3.18's servo gains (N m/rad, N m s/rad) and
        torque limit (N m). one_joint: sec. 3.3.2's robot, the knee held at 0 by a stiff servo.
    """

    def __init__(self, kin: TaskKinematics, period: int, rules: TaskRules, k: float, b: float, u_max: float,
                 one_joint: bool = False) -> None:
        if period < 1:
            raise ValueError(f"TrialStepper period: expected >= 1 tick, got {period}")
        self.kin = kin
        self.period = period
        self.judge = TrialJudge(rules)
        self.k, self.b, self.u_max = k, b, u_max
        self.one_joint = one_joint
        self.cmd: Command | None = None
        self.outcome = None
        self._t0 = 0.0
        self._since = 0           # ticks since the held command was given

    def begin(self, est: Estimate, t: float) -> Observation:
        """A new trial from this tick (s): its first observation."""
        self._t0 = t
        self.judge.reset()
        self.outcome = None
        self.cmd = None
        self._since = 0
        return self._observation(est, t, self.kin.task_state(est.pitch, est.hip, est.knee))

    def hold(self, cmd: Command) -> None:
        """The command to drive with from this tick on (a `TorqueCommand`'s torques are the
        caller's to apply: only the cadence and the rules are this stepper's then)."""
        self.cmd = cmd
        self._since = 0

    def observe(self, est: Estimate, t: float) -> Observation | None:
        """Judge this tick; the observation the learner is due now, or None. After the rules
        decided the trial, nothing more is due."""
        if self.outcome is not None:
            return None
        self._since += 1
        task, touching, clear = self.kin.judged(est.pitch, est.hip, est.knee, self.judge.rules.lift_height)
        self.outcome = self.judge.update(t - self._t0, task[0], *touching, clear=clear)
        if self.outcome is None and self._since < self.period:
            return None
        return self._observation(est, t, task)

    def torques(self, est: Estimate) -> tuple[float, float]:
        """(hip, knee) torques of eq. 3.18 with the held command, N m."""
        c = self.cmd
        if not isinstance(c, ServoCommand):
            raise RuntimeError(f"TrialStepper.torques: no servo command held (got {c!r})")
        tau_h = servo_joint_torque(c.hip_goal, est.hip, est.hip_rate, c.hip_feedback, self.k, self.b, self.u_max)
        if self.one_joint:
            return tau_h, knee_lock_torque(est.knee, est.knee_rate)
        return tau_h, servo_joint_torque(c.knee_goal, est.knee, est.knee_rate, c.knee_feedback, self.k, self.b,
                                         self.u_max)

    def _observation(self, est: Estimate, t: float, task: tuple[float, float, float]) -> Observation:
        x = np.array((est.pitch, est.hip, est.knee, est.pitch_rate, est.hip_rate, est.knee_rate))
        return Observation(t - self._t0, x, task[0], task[1], self.outcome)
