"""The learned controller: the hierarchical agent driving the robot from the daemon's loop.

Each tick the trial goes through learning.trial's `TrialStepper`, the same one the offline
environment (sim_bus.learning_env) runs: the task rules judge the tick from kinematics on the
state estimate; every `learning_period` ticks (10 ms, sec. 3.4), or at once when the rules
decided the trial, the agent gets an `Observation` and gives the next `ServoCommand`, learning on
the way exactly as it does offline (learning.trainer); eq. 3.18's servo toward its sub-goal plus
its learned term runs with the freshest estimate (for an agent of the one-joint robot of sec.
3.3.2, to the hip; the knee is held straight by a stiff servo).

When the trial ends the controller holds the last posture with the PD servo and says `done`;
what happens next (bring the robot back to the start, a new trial) is the session's business.
"""

from __future__ import annotations

import math
from pathlib import Path

from standup.daemon.controllers.base import SERVO_B, SERVO_K, Controller
from standup.drivers.estimator import StateEstimate
from standup.drivers.kinematics import Kinematics
from standup.learning.episode import ServoCommand
from standup.learning.hierarchy import HierarchicalAgent, TrialRecord
from standup.learning.task import TaskRules
from standup.learning.trial import TrialStepper
from standup.model.robot import RobotModel, load_robot_model


class LearnedController(Controller):
    name = "learned"

    def __init__(self, agent: HierarchicalAgent, robot: RobotModel | None = None, learning_period: int = 10,
                 rules: TaskRules = TaskRules(), k: float = SERVO_K, b: float = SERVO_B) -> None:
        """robot: the robot driven (its URDF for the kinematics, u_max of eq. 3.18); default the
        bundled one."""
        self.agent = agent
        robot = robot or load_robot_model()
        self.kin = Kinematics(robot.urdf.path)
        self.trial = TrialStepper(self.kin, learning_period, rules, k, b, robot.torque_limit, agent.params.one_joint)
        self.record: TrialRecord | None = None
        self._started = False

    @property
    def cmd(self) -> ServoCommand | None:
        """The command the servo follows (None before a trial)."""
        return self.trial.cmd if self._started else None

    @cmd.setter
    def cmd(self, value: None) -> None:
        # Only "forget the trial" is allowed from outside: the next tick starts a new one.
        if value is not None:
            raise ValueError("LearnedController.cmd: only None (start a new trial at the next tick)")
        self._started = False
        self.record = None

    # ------------------------------------------------------------------ trial
    def start(self, est: StateEstimate, t: float) -> None:
        """A new trial from where the robot is (the session has put it lying at rest)."""
        self.record = None
        self._started = True
        self.trial.hold(self.agent.start_trial(self.trial.begin(est, t)))

    @property
    def done(self) -> bool:
        return self.record is not None

    # ------------------------------------------------------------------ every tick
    def compute(self, est: StateEstimate, t: float) -> tuple[float, float]:
        if not self._started:
            self.start(est, t)
        elif self.record is None:
            obs = self.trial.observe(est, t)
            if obs is not None:
                nxt = self.agent.step(obs)
                if nxt is None:
                    self.record = self.agent.record
                    # Hold where the trial ended, without the learned term, until the session acts.
                    nxt = ServoCommand(est.hip, est.knee)
                self.trial.hold(nxt)
        return self.trial.torques(est)

    def telemetry(self) -> dict[str, float]:
        c = self.cmd
        if c is None:
            return {}
        return {"subgoal_hip": c.hip_goal, "subgoal_knee": c.knee_goal,
                "feedback_hip": c.hip_feedback, "feedback_knee": c.knee_feedback,
                "td_error": self.agent.last_td_error, "value": self.agent.last_value}

    def describe(self) -> dict[str, object]:
        a = self.agent
        out: dict[str, object] = {"name": self.name, "trials": a.trials, "successes": a.successes,
                                  "modules": len(a.modules)}
        if self.cmd is not None:
            out["subgoal_deg"] = (math.degrees(self.cmd.hip_goal), math.degrees(self.cmd.knee_goal))
        if self.record is not None:
            out["last_trial"] = {"outcome": self.record.outcome, "subgoals": self.record.subgoals}
        return out


class LearnerStore:
    """The daemon's learner: weights loaded from a file (checked completely before anything is
    replaced) and saved atomically. Loading and saving run off the control thread; both are
    refused while the learned controller is the one driving the robot."""

    def __init__(self, robot_toml: str | Path) -> None:
        from standup.learning.weights import robot_fingerprint

        self.robot = load_robot_model(robot_toml)
        self.urdf = self.robot.urdf.path
        self.fingerprint = robot_fingerprint(self.urdf, robot_toml)
        self.controller: LearnedController | None = None
        self.source: str | None = None
        self.header: dict | None = None          # the loaded file's header (fingerprints, checksum)
        self.session: str | None = None          # a learning session using the learner (daemon/sessions/session.py)

    def in_use(self, active: Controller) -> bool:
        """The learner drives the robot, or a learning session holds it (also while it resets
        the robot between trials with another controller)."""
        return self.session is not None or (self.controller is not None and active is self.controller)

    def open(self, path: str | Path) -> tuple[LearnedController, dict]:
        """A learned controller on the weights in `path` and the file's header, checked
        completely (WeightsError) and not installed: `load` installs it, a resumed learning
        session installs it when it starts."""
        from standup.learning.weights import WeightsError, load_weights

        agent, meta = load_weights(path, self.fingerprint)
        p, r = agent.params, self.robot
        if (p.total_length, p.actor_critic.u_max) != (r.total_length, r.torque_limit):
            # the learner's L and u_max are the robot model's (learning.hierarchy.for_robot)
            raise WeightsError(f"{path}: learned with L = {p.total_length} m and u_max = {p.actor_critic.u_max} N m, "
                               f"this robot's are {r.total_length} m and {r.torque_limit} N m")
        return LearnedController(agent, r), meta

    def install(self, controller: LearnedController, path: str | Path, header: dict) -> None:
        self.controller, self.source, self.header = controller, str(path), header

    def load(self, path: str | Path, active: Controller) -> dict[str, object]:
        if self.in_use(active):
            raise ValueError("load: the learned controller is driving the robot; switch controller first")
        controller, meta = self.open(path)                          # WeightsError: nothing replaced
        self.install(controller, path, meta)
        agent = controller.agent
        return {"loaded": str(path), "trials": agent.trials, "successes": agent.successes,
                "modules": len(agent.modules), "extra": meta.get("extra", {})}

    def save(self, path: str | Path, active: Controller) -> dict[str, object]:
        from standup.learning.weights import save_weights

        if self.controller is None:
            raise ValueError("save: no learner loaded")
        if self.in_use(active):
            raise ValueError("save: the learned controller is driving the robot; switch controller first")
        self.controller.agent.abort_trial()      # a trial cut short by a switch learns nothing
        self.controller.cmd = None
        save_weights(path, self.controller.agent, self.fingerprint, {"from": self.source})
        return {"saved": str(path), "trials": self.controller.agent.trials}
