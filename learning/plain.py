"""The plain (non-hierarchical) continuous actor-critic of sec. 3.3.3 on the one-joint robot.

One actor-critic (sec. 3.2.3, Appendix D) over the whole task: x = (theta0, theta1, theta0',
theta1') in rad and rad/s, and the hip torque

    u = u_max h(f(x) + sigma n(t))                                          (3.16)

applied directly. The text calls this "a plain continuous actor-critic architecture [10]" and
gives no servo term (the servo of eq. 3.18 belongs to the lower level's sub-goals, which the
plain architecture does not have), so there is none. The knee is servoed to 0 by the robot
(sec. 3.3.2, Fig. 3.8).

Reward (eq. 3.22), per second during a trial, with y the head height, L the robot's length:

    r = 0.3 y/L + 0.3 cos(theta_m)
        + 0.4 exp(-((theta0^2 + theta1^2) / s_theta^2 + (theta0'^2 + theta1'^2) / s_thetadot^2))
        - 1,

s_theta = 60 deg, s_thetadot = 240 deg/s. The thesis prints 0.3 sin(theta_m): its theta_m is
the centre of mass's angle from the horizontal; ours is from the vertical (Fig. 3.1 as we read
it, 90 deg lying), hence cos; both are 1 upright and 0 lying. A fall (or a jump, which the task
rules also end as a failure) is a terminal state of value -1: "(fall down) -1" of eq. 3.22
taken the way eq. 3.20's -1.5 is (an impulse, see learning.actor_critic), below every value
the running reward (>= -1 per second, tau = 0.5 s) can give. A stand-up held for the task
rules' hold time ends the trial without a final update, like the time limit (sec. 3.2.3).

Parameters (sec. 3.3.3): those of sec. 3.3.2 for TD(lambda) (the 3.3.1 values with
sigma_1 = 0.3) except m1 = 1000, m2 = 1500 trials and V1 = 0; up to 2000 trials. The noise
schedule's sigma_s is eq. 3.21 without its final-sub-goal case. "We limited the range of joint
angle to -150 <= theta1 <= 0": `hip_range_deg`, enforced by the robot side (the offline
simulator adds a stop to the motor torque, sim_bus.learning_env). The trial time limit is not
stated; we use 10 s (`time_limit`), about the hierarchy's 2 (T + 1) s for the 4-5 sub-goals of
a stand-up.

Pure numpy, no I/O; all randomness from the Generator passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from standup.learning.actor_critic import Action, ActorCritic, ActorCriticParams
from standup.learning.episode import Observation, TorqueCommand
from standup.learning.hierarchy import TrialRecord
from standup.learning.ingnet import INGnet, INGnetParams
from standup.learning.noise import NoiseSchedule
from standup.learning.rewards import reward_3_22
from standup.learning.task import Outcome

D = math.pi / 180.0


@dataclass(frozen=True)
class PlainParams:
    """The plain agent's parameters; defaults are the thesis's sec. 3.3.3 values.

    In a TOML config, a [plain.actor_critic] or [plain.noise] table is built from those
    classes' own defaults (sec. 3.3.1: V1 = 0.5, m1 = 300, m2 = 600, sigma_1 = 0.5), not from the
    values here: such a table must restate v1, m1, m2 and sigma1."""

    actor_critic: ActorCriticParams = ActorCriticParams(v1=0.0)
    noise: NoiseSchedule = NoiseSchedule(m1=1000, m2=1500, sigma1=0.3)
    mu_theta_per_deg: float = 0.035                  # INGnet inverse radii (App. A)
    mu_thetadot_s_per_deg: float = 0.0087
    e_max: float = 0.0
    a_min: float = 0.4
    s_theta_deg: float = 60.0                        # eq. 3.22 widths
    s_thetadot_deg_s: float = 240.0
    fall_reward: float = -1.0                        # eq. 3.22, a terminal value
    total_length: float | None = None                # L, m (foot centre to head): the robot's (for_robot)
    time_limit: float = 10.0                         # s, not stated by the thesis
    hip_range_deg: tuple[float, float] = (-150.0, 0.0)

    def __post_init__(self) -> None:
        lo, hi = self.hip_range_deg
        if not lo < hi:
            raise ValueError(f"PlainParams.hip_range_deg: expected lo < hi, got {self.hip_range_deg}")
        if not (self.time_limit > 0.0 and (self.total_length is None or self.total_length > 0.0)):
            raise ValueError("PlainParams: expected time_limit > 0 and total_length > 0")


class PlainAgent:
    """The plain actor-critic with the trial interface of learning.hierarchy.HierarchicalAgent:
    `start_trial(obs)`, then `step(obs)` every learning step until it returns None, then
    `record`; `trials` and `successes` count as there."""

    #: x = (theta0, theta1, theta0', theta1') out of the Observation's six-entry x.
    X_INDEX = (0, 1, 3, 4)

    def __init__(self, params: PlainParams, rng: np.random.Generator) -> None:
        if params.total_length is None or params.actor_critic.u_max is None:
            raise ValueError("PlainAgent: PlainParams without the robot's total_length and actor_critic.u_max "
                             "(learning.hierarchy.for_robot fills them from the robot model)")
        self.params = params
        self.rng = rng
        p = params
        self.net_params = INGnetParams(mu=(p.mu_theta_per_deg / D,) * 2 + (p.mu_thetadot_s_per_deg / D,) * 2,
                                       e_max=p.e_max, a_min=p.a_min)
        self.ac = ActorCritic(p.actor_critic, self.net_params, self.net_params, n_outputs=1)
        self.trials = 0
        self.successes = 0
        self.hip_range = (p.hip_range_deg[0] * D, p.hip_range_deg[1] * D)
        self._active = False
        self._last: tuple[np.ndarray, Action] | None = None

    def state(self, obs: Observation) -> np.ndarray:
        return obs.x[list(self.X_INDEX)]

    def reward(self, obs: Observation) -> float:
        """Eq. 3.22 on the observation (the estimated state the daemon would see)."""
        p = self.params
        th0, th1, dth0, dth1 = self.state(obs)
        return reward_3_22(obs.head_height, obs.theta_m, th0, th1, dth0, dth1, p.total_length,
                           p.s_theta_deg * D, p.s_thetadot_deg_s * D)

    def start_trial(self, obs: Observation) -> TorqueCommand:
        self.trials += 1
        self.performance = 0.0
        self.t_last = obs.t
        self._active = True
        x = self.state(obs)
        self.ac.reset(x, self.rng)
        return self._act(x)

    def _act(self, x: np.ndarray) -> TorqueCommand:
        sigma_s = self.params.noise.sigma_s(self.trials, final_subgoal=False)
        a = self.ac.act(x, self.rng, sigma_s)
        self._last = (x, a)
        return TorqueCommand(hip=float(a.u[0]), knee=0.0, hip_range=self.hip_range)

    def step(self, obs: Observation) -> TorqueCommand | None:
        """The robot after one learning step; the next command, or None when the trial is over
        (then `record` holds its TrialRecord)."""
        if not self._active or self._last is None:
            raise RuntimeError("PlainAgent.step: no trial running (call start_trial)")
        self.performance += obs.head_height * (obs.t - self.t_last)
        self.t_last = obs.t
        x_prev, a = self._last
        x = self.state(obs)
        if obs.outcome in (Outcome.FELL, Outcome.JUMPED):
            self.ac.update(x_prev, a, 0.0, x, terminal_value=self.params.fall_reward)
            return self._end(obs, obs.outcome.value)
        if obs.outcome is Outcome.STOOD:
            self.successes += 1
            return self._end(obs, obs.outcome.value)
        self.ac.update(x_prev, a, self.reward(obs), x)
        if obs.t >= self.params.time_limit - 1e-9:          # t sums 10 ms steps
            return self._end(obs, "time limit")
        return self._act(x)

    def abort_trial(self) -> None:
        """End an interrupted trial without a learning update."""
        if self._active:
            self.record = TrialRecord(trial=self.trials, outcome="aborted", subgoals=0, achieved=0,
                                      performance=self.performance, duration=self.t_last)
            self._active = False

    def _end(self, obs: Observation, outcome: str) -> None:
        self.record = TrialRecord(trial=self.trials, outcome=outcome, subgoals=0, achieved=0,
                                  performance=self.performance, duration=obs.t)
        self._active = False
        self._last = None
        return None


# ---------------------------------------------------------------------- state for weight files
def plain_state(agent: PlainAgent) -> tuple[dict, dict[str, np.ndarray]]:
    """Everything needed to resume learning or run the controller, as (JSON-able metadata,
    arrays). Between trials only."""
    if agent._active:
        raise RuntimeError("plain_state: a trial is running; save between trials")
    meta = {"trials": agent.trials, "successes": agent.successes, "rng": agent.rng.bit_generator.state}
    arrays: dict[str, np.ndarray] = {}
    for name, net in (("critic", agent.ac.critic.net), ("actor", agent.ac.actor)):
        arrays[f"{name}_centres"] = net.centres
        arrays[f"{name}_scales"] = net.scales
        arrays[f"{name}_weights"] = net.weights.copy()
    return meta, arrays


def restore_plain(params: PlainParams, meta: dict, arrays: dict[str, np.ndarray]) -> PlainAgent:
    """Rebuild an agent from `plain_state`'s output."""
    rng = np.random.default_rng()
    rng.bit_generator.state = meta["rng"]
    agent = PlainAgent(params, rng)
    agent.trials, agent.successes = int(meta["trials"]), int(meta["successes"])
    nets = {}
    for name in ("critic", "actor"):
        c, s, w = (arrays[f"{name}_{k}"] for k in ("centres", "scales", "weights"))
        nets[name] = INGnet.from_arrays(agent.net_params, c, s, w) if len(c) else INGnet(agent.net_params, 1)
    agent.ac.critic.net, agent.ac.actor = nets["critic"], nets["actor"]
    return agent
