"""The hierarchical agent of sec. 3.2: an upper level choosing posture sub-goals by Q(lambda)
and one lower-level actor-critic module per sub-goal driving the joints.

Per learning step (10 ms) the caller gives an `Observation` and applies the returned
`ServoCommand` through the servo of eq. 3.18 at 1 ms. Within a trial:

- the upper level's state X = (theta_m, theta1, theta2) is discretised on the grid; its action
  is a neighbouring grid posture, the next sub-goal U (3.7, beta = 0.2 M(T));
- the module for U drives the joints toward U's (theta1, theta2) with the servo plus its
  actor's feedback f(x) + sigma n (3.18), learning from r = exp(-|theta - U|^2 / s^2) - 1 (3.19)
  with theta = (theta_m, theta1, theta2);
- U is achieved when |theta - U| < 10 deg (sec. 3.2.3): the module gets the terminal reward of
  3.20 (the match of the pitch and joint rates to its desired-velocity memory, 0 before the first
  stand-up), the upper level gets R_sub = 0.25 (Y/L + 1) (3.10) and chooses the next sub-goal;
- reaching the final goal (upright, U = 0) gives R_sub = 1; its module then holds the robot
  with its actor and no exploration, and R_main = 1 comes if the task rules say it stood;
- a fall gives the module -1.5 (3.20) and the upper level 0; the time limit 2(T + 1) s
  (sec. 3.3.1) ends the trial with no lower-level update (sec. 3.2.3) and 0 for the upper level;
- a stand-up is the task rules' (upright on the foot alone, held) while the final goal's module
  drives. Held upright while a sub-goal short of it drives, the trial ends "short of the goal",
  learned from as the time limit. Why: the rules read theta_m and the contacts alone, and our
  robot can hold itself crouched on its foot, head off the floor, CoM over the foot (bench/
  static_postures.py), which chapter 4's learner found and was paid for as for standing. The
  thesis's rule is stronger ("reaching the final goal is a necessary ... condition of successful
  stand-up", sec. 3.2.2: the 10-deg ball around upright); ours asks only that the final option
  drive, because a learned stand-up that ends upright with the hip 10-15 deg bent does stand
  (the bundled weights' stand-ups mostly do: E5's trial records).

On a stand-up, each module's desired-velocity memory takes the rates at which it achieved its
sub-goal in that trial: set at the first success, then theta_hat_dot <- eta theta_dot +
(1 - eta) theta_hat_dot (eta = 0.9, sec. 3.2.3).

Where we differ: a trial does not choose as sub-goal a posture it has already used as one
(`revisit_subgoals = False`). With the thesis's rules taken literally, our robot reaches the
lying knee-bend postures in a few hundred ms, and the upper level learned to farm R_sub by
cycling between two of them, the time limit 2 (T + 1) s growing with every cycle: on seed 0,
trials 100-150 lasted 11.5 s on average, 136 of 149 ended at the time limit, none stood. A
sequence of distinct sub-goals is what sec. 3.2 describes ("a discrete sequence of sub-goals");
`revisit_subgoals = True` restores the literal rule. A trial with no sub-goal left fails.

`reach = "ball"` is the thesis's test of a sub-goal, |theta - U| < 10 deg in (theta_m, theta1,
theta2). `reach = "cell"` counts U achieved once the robot's posture is in U's grid cell (U is
the grid point nearest to it: within half a step Delta X in each dimension), the upper level's
own discretisation of X. Why it exists: our robot's stand-up passes the grid's postures at 9-17
deg, not within 10 (bench/RESULTS.md, E1), so with the ball the lower level must learn to
thread a 10-deg ball in three dimensions during a throw, which it does not within 1000 trials.

`frozen = True` runs the agent as it is, to evaluate it: nothing is learned or counted into
what it has learned (no critic, actor, Q, trace, velocity-memory or M(T) update, no INGnet
allocation, no new module kept); it chooses and explores as it would (Boltzmann at the same
beta, the lower level's noise as its schedule says: sigma 0 for the bare controller; the linear
term of chapter 4 unexplored, since its exploration only serves its learning). Its
`trials`, `successes` and random state go on. A run-time mode, not part of the agent's state.

Chapter 4's learner is the same agent with three switches (config/train-ch4.toml):

- `upper = "smdp"`: the upper level is SMDP Q-learning in continuous time (sec. 4.4, 4.6): the
  option (sub-goal) started at t and ended at t_T earns r_X^o = int_t^{t_T} e^{-(s-t)/tau_u}
  r(s) ds (4.20) with r = 3.0 y/h (4.40, y the head's height, h = L), summed every learning
  step, and Q(X, U) moves toward r_X^o + e^{-(t_T-t)/tau_u} max Q(X', U') (4.35, 4.36; with
  lam = 0 exactly, lam > 0 adds Peng's traces as in chapter 3). The thesis gives no tau_u;
  ours is `upper_tau`. A stand-up ends the last option with the value of standing on,
  3.0 tau_u (4.19 with y = h for ever); a fall or jump with the value of lying on,
  3.0 (y_0/h) tau_u with y_0 the head's height at the trial's start (after a fall the robot
  lies again); the time limit, which says nothing of the state's worth, bootstraps from the
  posture where it cut the trial. Why not 0 for a fall: lying, our robot's head is below its
  propped foot (y < 0), so r < 0 there, and with a fall worth 0 the upper level learned to
  end trials by falling: in 1000 trials the sub-goals achieved per trial fell from 1.4 to 0.
- `actor_critic.alpha_l > 0`: the lower level's actor has chapter 4's linear term (4.41,
  learning.actor_critic), learned by the final goal's module (`linear_modules = "final"`) or
  by every module ("all"). Why the final alone by default: the servo toward a sub-goal already
  gets the robot there when the actor explores little, while exploring every module's gains
  throws the robot off its route: with the via-points as sub-goals (below) and "all", 83-87 %
  of trials missed the first via-point in 300, the gains of that module running away from the
  falls it caused; the balance after the rise is what the servo lacks (bench/RESULTS.md, E7r).
- `linear_score`: what the linear term's cross-entropy method ranks an option by. "upper": its
  return as the upper level sees it (4.35 with 4.40, bootstrapped from Q at the next posture),
  options cut by the time limit unscored. "lower": its return under the lower level's own
  reward, the option's (4.42 every step toward the sub-goal, discounted with the critic's tau;
  at its end 4.43: the rate match when achieved, the fall reward when it fell), an option cut by
  the time limit scored too, its last reward rate continued for ever (tau r). Why "lower": an
  option that does not achieve its sub-goal ends at the trial's time limit, so under "upper" a
  module whose servo misses its posture (eq. 3.18's gains miss the grid's first by 23 deg) is
  never scored and never learns to reach it; 4.42 says how near it came.
- `linear_pd_deg` = (k, b) > 0: 4.41's linear term is initialised as the PD servo toward the
  module's sub-goal with these gains (N m/deg, N m s/deg; "we initialize the linear function
  approximator as the PD servo controller", sec. 4.8), as what it adds to eq. 3.18's servo inside
  h. The thesis gives no gains for it; 3.18's (0.26, 0.017) leave the servo underdamped and
  23 deg off the grid's first posture. Ours by measurement: (1.05, 0.052), the servo
  bench/static_postures.py brings the robot slowly to rest with, within 10 deg of five of the
  grid's postures (a sixth at 10.0); with it, the modules of a seven-posture grid route learn to
  pass every posture and stand (bench/RESULTS.md, E6g: 9 of 10 runs, 162 trials).
- `linear_explore = "failing"`: an option explores its linear term with the chance its module's
  unexplored term failed in its last 10 unexplored options (between 0.1 and 0.75), instead of
  every option. Why: the cross-entropy method's mean reaches a sub-goal long before its
  explored draws do, and with every option exploring, the chance that a route's later modules
  are started at all is the product of the earlier draws' chances.
- `final_linear_sigma` = (s0, s_min), s_min <= s0: the final goal's module starts its linear
  term's cross-entropy spread at s0 and keeps it above s_min, the other modules keeping
  actor_critic.linear_sigma and linear_sigma_min; (0, 0), the default, gives the final the
  others' spread. Why: the intermediate options achieve their postures best with a narrow spread
  (an explored option that misses makes chapter 3's upper level keep to the lying postures),
  while the final option must learn the hold from whichever arrival the upper level has settled
  on, and with the narrow spread its spread reaches the floor before it has. Measured on a route
  and in E1 (bench/RESULTS.md, E6gJ: E6gJf and E1h); it helps the first and not yet the second.
- `hold_learning = True`: the final option lasts until the task rules end the trial, not only
  until the 10-deg ball around upright: its module goes on learning through the hold, with
  4.42 toward upright every step, 4.43's velocity match (rates toward 0) when it stood and the
  fall reward when it fell. Why: with the hold unlearned, the last module is taught to reach the
  ball and never to stop there, and frozen chapter-3 controllers that reach (0, 0, 0) topple
  over onto their back. The option's termination condition is the final goal, which is
  standing (sec. 3.2.2), not passing upright.

`route_deg` gives the upper level's sub-goals as a fixed sequence of postures instead of a choice
on the grid: via-points as the sub-goals themselves (sec. 4.9 sets them as initial action values
at the grid's nearest sub-goals; on our robot those sit 11-23 deg from the via-points, bench/
RESULTS.md, E7). One module per posture, each achieved by the same test, the last the final
goal (upright); the upper level learns nothing (its Q table has one action per posture).

`lower = "robust"` is sec. 5.5's lower level: every module an actor-disturber-critic
(learning.robust_lower, sec. 5.3.1) whose disturber pushes the joints while the agent learns
where a disturbance can be applied (`disturb`, set by the offline trainer); the commands then
carry it (`DisturbedServoCommand`). Frozen, or with `disturb` False (the daemon), there is no
disturbance and the modules drive as their actor-critics.

`one_joint` is the robot of sec. 3.3.2 (theta2 servoed to 0): X = (theta_m, theta1),
x = (theta0, theta1, rates), one actor output. `use_r_sub = False` is sec. 3.3.4.
Pure numpy, no I/O; all randomness from the Generator passed in.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, TypeVar

import numpy as np

from standup.learning import rewards
from standup.learning.actor_critic import ActorCritic, ActorCriticParams
from standup.learning.episode import DisturbedServoCommand, Observation, ServoCommand
from standup.learning.ingnet import INGnetParams
from standup.learning.noise import LowPassNoise, NoiseSchedule
from standup.learning.qlambda import Grid, QLambda, QLambdaParams, TrialDepthCounter
from standup.learning.rewards import SubgoalResult, goal_reward, r_main, r_sub, rate_match, stillness, upper_reward
from standup.learning.robust_lower import ActorDisturberCritic, RobustLowerParams
from standup.learning.task import Outcome

if TYPE_CHECKING:
    from standup.learning.plain import PlainParams

D = math.pi / 180.0
#: A trial's outcome when the task rules judged it stood short of the final goal (module doc).
SHORT = "short of the goal"


@dataclass(frozen=True)
class HRLParams:
    """All of the agent's parameters; defaults are the thesis's sec. 3.3.1 values."""

    one_joint: bool = False
    grid_lo_deg: tuple[float, ...] = (0.0, -150.0, 0.0)      # theta_m, theta1, theta2
    grid_hi_deg: tuple[float, ...] = (90.0, 0.0, 25.0)
    grid_step_deg: tuple[float, ...] = (30.0, 50.0, 25.0)
    qlambda: QLambdaParams = QLambdaParams()
    actor_critic: ActorCriticParams = ActorCriticParams()
    noise: NoiseSchedule = NoiseSchedule()
    mu_theta_per_deg: float = 0.035                          # INGnet inverse radii (App. A)
    mu_thetadot_s_per_deg: float = 0.0087
    e_max: float = 0.0
    a_min: float = 0.4
    reach: str = "ball"                                      # "ball" | "cell", see the module doc
    reach_deg: float = 10.0                                  # sub-goal achieved within (sec. 3.2.3)
    s_theta_deg: float = 30.0                                # eq. 3.19
    s_thetadot_deg_s: float = 60.0                           # eq. 3.20
    eta: float = 0.9                                         # desired-velocity memory
    fall_reward: float = -1.5                                # eq. 3.20
    seconds_per_step: float = 2.0                            # trial limit 2 (T + 1) s
    hold_margin: float = 0.5                                 # s past the stand-up hold, see time_limit
    hold_time: float = 2.0                                   # the task rules' upright hold, s
    use_r_sub: bool = True                                   # False: sec. 3.3.4
    revisit_subgoals: bool = False                           # see the module docstring
    total_length: float | None = None                        # L of eq. 3.10, m: the robot's (for_robot)
    upper: str = "qlambda"                                   # "qlambda" (sec. 3.2.2) | "smdp" (4.4)
    upper_tau: float = 1.0                                   # s, the SMDP discount's time constant
    height_reward: float = 3.0                               # eq. 4.40, r = 3.0 y/h, 1/s
    hold_learning: bool = False                              # the final option learns the hold
    route_deg: tuple[tuple[float, ...], ...] = ()            # fixed sub-goal postures (see above)
    linear_modules: str = "final"                            # "final" | "all": who learns 4.41's term
    linear_pd_deg: tuple[float, float] = (0.0, 0.0)          # (N m/deg, N m s/deg): 4.41's PD init (see above)
    linear_explore: str = "every"                            # "every" | "failing": which options explore 4.41's term
    linear_score: str = "upper"                              # "upper" | "lower": what scores an option (see above)
    final_linear_sigma: tuple[float, float] = (0.0, 0.0)     # the final option's 4.41 spread, start and floor (see above)
    lower: str = "plain"                                     # "plain" | "robust" (sec. 5.5, see above)
    robust: RobustLowerParams = RobustLowerParams()          # the disturber's, with lower = "robust"

    def __post_init__(self) -> None:
        n = 2 if self.one_joint else 3
        if not (len(self.grid_lo_deg) == len(self.grid_hi_deg) == len(self.grid_step_deg) == n):
            raise ValueError(f"HRLParams: the grid needs {n} dimensions "
                             f"({'theta_m, theta1' if self.one_joint else 'theta_m, theta1, theta2'})")
        if self.reach not in ("ball", "cell"):
            raise ValueError(f"HRLParams reach: expected 'ball' or 'cell', got {self.reach!r}")
        if self.linear_modules not in ("final", "all"):
            raise ValueError(f"HRLParams linear_modules: expected 'final' or 'all', got {self.linear_modules!r}")
        if len(self.linear_pd_deg) != 2 or min(self.linear_pd_deg) < 0.0:
            raise ValueError(f"HRLParams linear_pd_deg: expected (k >= 0 N m/deg, b >= 0 N m s/deg), got {self.linear_pd_deg!r}")
        if any(self.linear_pd_deg) and (self.actor_critic.linear_inputs != "all" or self.one_joint):
            raise ValueError("HRLParams linear_pd_deg: the PD init needs actor_critic.linear_inputs = 'all' "
                             "and the two-joint robot")
        if self.linear_explore not in ("every", "failing"):
            raise ValueError(f"HRLParams linear_explore: expected 'every' or 'failing', got {self.linear_explore!r}")
        if len(self.final_linear_sigma) != 2 or min(self.final_linear_sigma) < 0.0 or (
                any(self.final_linear_sigma) and not 0.0 < self.final_linear_sigma[0] >= self.final_linear_sigma[1]):
            raise ValueError("HRLParams final_linear_sigma: expected (start > 0, 0 <= floor <= start), or (0, 0) "
                             f"for the other options' spread, got {self.final_linear_sigma!r}")
        if self.linear_score not in ("upper", "lower"):
            raise ValueError(f"HRLParams linear_score: expected 'upper' or 'lower', got {self.linear_score!r}")
        if self.lower not in ("plain", "robust"):
            raise ValueError(f"HRLParams lower: expected 'plain' or 'robust', got {self.lower!r}")
        if self.upper not in ("qlambda", "smdp"):
            raise ValueError(f"HRLParams upper: expected 'qlambda' or 'smdp', got {self.upper!r}")
        if not self.upper_tau > 0.0:
            raise ValueError(f"HRLParams upper_tau: expected > 0 s, got {self.upper_tau}")
        if self.total_length is not None and not self.total_length > 0.0:
            raise ValueError(f"HRLParams total_length: expected > 0 m, got {self.total_length}")
        if self.route_deg:
            if any(len(r) != n for r in self.route_deg):
                raise ValueError(f"HRLParams route_deg: every posture needs {n} angles")
            if any(abs(v) > 1e-9 for v in self.route_deg[-1]):
                raise ValueError("HRLParams route_deg: the last posture must be upright (all zeros)")


@dataclass
class TrialRecord:
    """One trial as the trainer reports it (Fig. 3.5)."""

    trial: int
    outcome: str                 # stood, fell, jumped, time limit
    subgoals: int                # sub-goals chosen
    achieved: int                # sub-goals achieved
    performance: float           # integral of head height over the trial, m s (Fig. 3.5a)
    duration: float              # s
    path: list[tuple[float, ...]] = field(default_factory=list)   # sub-goal postures, deg


class Route:
    """The upper level's sub-goals as a fixed sequence (`HRLParams.route_deg`): cells 0..n-1 are
    its postures in order, cell n the lying start; one action, "the next posture"."""

    def __init__(self, points_deg: tuple[tuple[float, ...], ...]) -> None:
        self.points = np.radians(np.array(points_deg, dtype=np.float64))
        self.n_cells = len(points_deg) + 1
        self.start = len(points_deg)
        self.valid = np.ones((self.n_cells, 1), dtype=bool)

    def point(self, cell: int) -> np.ndarray:
        return self.points[cell]


class Module:
    """One lower-level learner: the actor-critic for one sub-goal, and its velocity memory."""

    def __init__(self, goal: np.ndarray, ac: ActorCritic) -> None:
        self.goal = goal                 # the sub-goal posture X, rad
        self.goal_floats = tuple(goal.tolist())
        self.ac = ac
        self.desired_rates: np.ndarray | None = None
        self.mean_tries: deque[bool] = deque(maxlen=10)   # did the unexplored term achieve the sub-goal

    def explore_chance(self) -> float:
        """`linear_explore` "failing": explore as often as the unexplored term fails, between
        0.1 and 0.75 (a quarter of the options at least judge the mean)."""
        rate = sum(self.mean_tries) / len(self.mean_tries) if len(self.mean_tries) >= 3 else 0.0
        return min(0.75, max(0.1, 1.0 - rate))


class HierarchicalAgent:
    def __init__(self, params: HRLParams, rng: np.random.Generator) -> None:
        if params.total_length is None or params.actor_critic.u_max is None:
            raise ValueError("HierarchicalAgent: HRLParams without the robot's total_length and actor_critic.u_max "
                             "(for_robot fills them from the robot model)")
        self.params = params
        self.rng = rng
        p = params
        self.route = Route(p.route_deg) if p.route_deg else None
        self.grid = Grid.from_degrees(p.grid_lo_deg, p.grid_hi_deg, p.grid_step_deg)
        self.q = QLambda(p.qlambda, self.route.valid if self.route else self.grid.valid)
        self.depth = TrialDepthCounter(p.qlambda.beta_per_trial)
        self.final_cell = len(p.route_deg) - 1 if self.route else self.grid.cell(np.zeros(len(p.grid_lo_deg)))
        self.goals = self.route or self.grid          # where a sub-goal's posture is looked up
        # x = (theta0, theta1, theta2, rates) or, one joint, (theta0, theta1, rates)
        self.x_index = [0, 1, 3, 4] if p.one_joint else [0, 1, 2, 3, 4, 5]
        # the 3-link robot's lower state is the whole x: no copy by fancy indexing
        self._whole_x = not p.one_joint
        n_angles = len(self.x_index) // 2
        mu = (p.mu_theta_per_deg / D,) * n_angles + (p.mu_thetadot_s_per_deg / D,) * n_angles
        self.net_params = INGnetParams(mu=mu, e_max=p.e_max, a_min=p.a_min)
        self.n_joints = 1 if p.one_joint else 2
        self.modules: dict[int, Module] = {}
        self.trials = 0
        self.successes = 0
        self.reach = p.reach_deg * D
        self.frozen = False
        self._active = False
        self._linear = p.actor_critic.alpha_l > 0.0     # chapter 4's linear term learns (4.41)
        self._lower_scored = self._linear and p.linear_score == "lower"
        #: Robust lower level: the disturbance is applied (the offline environment can; the
        #: daemon cannot, and leaves it False). A run-time mode like `frozen`.
        self.disturb = False
        # For telemetry: the lower level's latest TD error (D.21) and value V(x) (3.11).
        self.last_td_error = float("nan")
        self.last_value = float("nan")

    # ---------------------------------------------------------------- helpers
    def posture(self, obs: Observation) -> np.ndarray:
        """The upper level's X (theta_m, theta1[, theta2]) of an observation, rad."""
        x = obs.x
        return np.array((obs.theta_m, x[1])) if self.params.one_joint else np.array((obs.theta_m, x[1], x[2]))

    def lower_state(self, obs: Observation) -> np.ndarray:
        return obs.x if self._whole_x else obs.x[self.x_index]

    def rates(self, obs: Observation) -> np.ndarray:
        """Pitch and joint rates, the theta_dot of eq. 3.20."""
        n = len(self.x_index) // 2
        return self.lower_state(obs)[n:]

    def module(self, cell: int) -> Module:
        m = self.modules.get(cell)
        if m is None:
            p = self.params
            acp = self.module_params(cell)
            ac = (ActorDisturberCritic(acp, p.robust, self.net_params, self.net_params, self.n_joints)
                  if p.lower == "robust" else
                  ActorCritic(acp, self.net_params, self.net_params, self.n_joints))
            m = Module(self.goals.point(cell), ac)
            if any(p.linear_pd_deg):
                self._pd_init(m)
            if not self.frozen:           # frozen: an untrained module for this trial only
                self.modules[cell] = m
        return m

    def module_params(self, cell: int) -> ActorCriticParams:
        """The actor-critic parameters of `cell`'s module: the agent's, and for the final goal's
        its own linear-term spread if `final_linear_sigma` gives one."""
        p = self.params
        if cell != self.final_cell or not any(p.final_linear_sigma):
            return p.actor_critic
        return dataclasses.replace(p.actor_critic, linear_sigma=p.final_linear_sigma[0],
                                   linear_sigma_min=p.final_linear_sigma[1])

    def _pd_init(self, m: Module) -> None:
        """4.41's linear term initialised as the PD servo toward the module's sub-goal with the
        gains `linear_pd_deg` (k, b): what they add to eq. 3.18's servo, which stays inside h,
        so that the two together are that PD at the start (see `linear_pd_deg` above)."""
        p, ac = self.params, m.ac
        k_pd, b_pd = (v / D for v in p.linear_pd_deg)                    # N m/rad, N m s/rad
        k0, b0 = rewards.SERVO_K, rewards.SERVO_B                           # eq. 3.18
        dk, db = (k_pd - k0) / p.actor_critic.u_max, (b_pd - b0) / p.actor_critic.u_max   # type: ignore[operator]
        n = len(self.x_index) // 2                                        # the angles' count
        for j, joint in enumerate((1, 2)):                                # hip, knee
            ac.linear[j, joint] = -dk
            ac.linear[j, n + joint] = -db / p.actor_critic.rate_scale
            ac.linear[j, -1] = dk * m.goal[joint]

    def _reached_at(self, obs: Observation, dist: float) -> bool:
        """Is the current sub-goal achieved (sec. 3.2.3, or its grid cell: see `reach`)?"""
        if self.params.reach == "cell" and self.route is None:
            return self.grid.cell(self.posture(obs)) == self.goal_cell
        return dist < self.reach

    def time_limit(self) -> float:
        """2 (T + 1) s (sec. 3.3.1), T counting the upper level's steps from 0 (self.T counts
        the sub-goals chosen, from 1); once upright, at least long enough to show the hold."""
        limit = self.params.seconds_per_step * self.T
        if self.t_final is not None:
            limit = max(limit, self.t_final + self.params.hold_time + self.params.hold_margin)
        return limit

    def _learn_from_trial(self, reward: float, upper_done: bool, stood: bool,
                          next_cell: int | None = None, discount: float | None = None) -> None:
        """The end of a trial for the upper level (3.3-3.6 or 4.35), M(T), and on a stand-up
        each module's desired-velocity memory (sec. 3.2.3)."""
        if not upper_done and self.route is None:
            self.q.update(self.cell, self.action, reward, next_cell, discount)
        self.depth.record_trial(self.T)
        if stood:
            eta = self.params.eta
            for module, rates in self.achieved:
                if module.desired_rates is None:
                    module.desired_rates = rates
                else:
                    module.desired_rates = eta * rates + (1.0 - eta) * module.desired_rates

    # ---------------------------------------------------------------- the trial
    def start_trial(self, obs: Observation) -> ServoCommand:
        """A new trial from the lying robot; returns the first command."""
        self.trials += 1
        if not self.frozen:
            self.q.start_trial()
        self.T = 0
        self.t_final: float | None = None
        self.path: list[int] = []
        self.achieved: list[tuple[Module, np.ndarray]] = []
        self.performance = 0.0
        self.t_last = obs.t
        self.t_option = obs.t
        self.option_return = 0.0
        self.lower_return = self.lower_rate = 0.0
        self.y_start = obs.head_height
        self._active = True
        self._choose(obs)          # the lying start always has unused neighbours
        return self._act(obs)

    def _choose(self, obs: Observation) -> bool:
        """Upper level: pick the next sub-goal from the current grid state (3.7), or the route's
        next posture; False if there is none left (every neighbour already used in this trial,
        or the route's end)."""
        self.T += 1
        if self.route is not None:
            if len(self.path) == self.final_cell + 1:
                return False
            self.cell = self.path[-1] if self.path else self.route.start
            self.action, self.goal_cell = 0, len(self.path)
            return self._take_subgoal(obs)
        self.cell = self.grid.cell(self.posture(obs))
        beta = self.depth.beta(self.T)
        allowed = None
        if not self.params.revisit_subgoals:
            allowed = ~np.isin(self.grid._next[self.cell], self.path)
            if not (allowed & self.grid.valid[self.cell]).any():
                return False
        self.action = self.q.select(self.cell, beta, self.rng, allowed)
        self.goal_cell = self.grid.next_cell(self.cell, self.action)
        return self._take_subgoal(obs)

    def _take_subgoal(self, obs: Observation) -> bool:
        self.t_option, self.option_return = obs.t, 0.0
        self.lower_return, self.lower_rate = 0.0, 0.0
        self.path.append(self.goal_cell)
        self.current = self.module(self.goal_cell)
        self.current.ac.reset(self.lower_state(obs), self.rng)
        self._explore_option = (self.params.linear_explore == "every" or self.frozen
                                or self.rng.random() < self.current.explore_chance())
        return True

    def _act(self, obs: Observation) -> ServoCommand:
        x = self.lower_state(obs)
        final = self.goal_cell == self.final_cell
        if self.t_final is not None and not self.params.hold_learning:
            # Upright: hold with the final module's actor, no exploration, no learning.
            f = self.current.ac.output(x)
            self._last = None
            return self._command(f)
        sigma_s = self.params.noise.sigma_s(self.trials, final)
        # The linear term's exploration is for learning it: a frozen agent drives with L itself
        # (its action noise follows the schedule, as chapter 3's).
        explore_linear = not self.frozen and (final or self.params.linear_modules == "all") and self._explore_option
        disturbing = self.disturb and not self.frozen and self.params.lower == "robust"
        actor_turn = not disturbing or self.params.robust.turns == "together" or self.trials % 2 == 1
        if not actor_turn:                 # the disturber's turn (learning.robust_lower)
            sigma_s, explore_linear = 0.0, False
        a = self.current.ac.act(x, self.rng, sigma_s, explore_linear)
        self.last_value = a.value
        self._last = (x, a)
        cmd = self._command(a.f + a.sigma * a.noise)
        if disturbing:
            explore = self.params.robust.turns == "together" or not actor_turn
            w = self.current.ac.disturb(x, self.rng, explore).w      # type: ignore[attr-defined]
            return DisturbedServoCommand(cmd.hip_goal, cmd.knee_goal, cmd.hip_feedback, cmd.knee_feedback,
                                         float(w[0]), 0.0 if self.params.one_joint else float(w[1]))
        return cmd

    def _command(self, feedback: np.ndarray) -> ServoCommand:
        g = self.current.goal_floats
        if self.params.one_joint:
            return ServoCommand(g[1], 0.0, feedback.item(0), 0.0)
        return ServoCommand(g[1], g[2], feedback.item(0), feedback.item(1))

    def step(self, obs: Observation) -> ServoCommand | None:
        """The robot after one learning step; the next command, or None when the trial is
        over (then `record` holds its TrialRecord)."""
        if not self._active:
            raise RuntimeError("HierarchicalAgent.step: no trial running (call start_trial)")
        p = self.params
        step = obs.t - self.t_last
        self.performance += obs.head_height * step
        if p.upper == "smdp" or self._linear:
            # r_X^o of eq. 4.20 with r = 3.0 y/h (4.40), one learning step at a time
            self.option_return += (math.exp(-(self.t_last - self.t_option) / p.upper_tau)
                                   * p.height_reward * obs.head_height / p.total_length * step)
        self.t_last = obs.t
        if obs.outcome is not None:
            return self._end(obs, obs.outcome.value)
        if obs.t >= self.time_limit():
            return self._end(obs, "time limit")
        holding = self.t_final is not None
        if holding and not p.hold_learning:
            return self._act(obs)
        x_prev, a = self._last
        x = self.lower_state(obs)
        ox = obs.x
        # |theta - U| from floats (posture's values); the array only when a test needs it
        dist = math.dist((obs.theta_m, ox.item(1)) if p.one_joint else (obs.theta_m, ox.item(1), ox.item(2)),
                         self.current.goal_floats)
        if self._lower_scored:
            # the option's return under 4.42, discounted as the critic's (tau)
            self.lower_rate = self._r_goal(dist)
            self.lower_return += self._lower_discount(obs.t - step) * self.lower_rate * step
        if not holding and self._reached_at(obs, dist):
            posture = self.posture(obs)
            rates = self.rates(obs)
            memory = self.current.desired_rates
            # eq. 3.20, upper part; 0 before the first stand-up (end of sec. 3.2.3)
            r_end = 0.0 if memory is None else rate_match(rates, memory, p.s_thetadot_deg_s * D)
            # the linear term's score takes 4.43 toward standing still before a memory exists
            # (with 0 an option hovering 12 deg off its sub-goal outscores one achieving it in 0.5 s)
            scored_end = r_end if memory is not None else stillness(rates, p.s_thetadot_deg_s * D)
            final = self.goal_cell == self.final_cell
            if not self.frozen and not (final and p.hold_learning):
                self.current.ac.update(x_prev, a, 0.0, x, terminal_value=r_end)
            self.achieved.append((self.current, rates.copy()))
            if not self._explore_option and not final:
                self.current.mean_tries.append(True)
            if final:
                self.t_final = obs.t
                if p.hold_learning and not self.frozen:
                    self.last_td_error = self.current.ac.update(x_prev, a, self._r_goal(dist), x)
                return self._act(obs)
            if self.route is not None:
                if self._linear and not self.frozen:
                    self.current.ac.end_option(self._lower_score(obs.t, scored_end)
                                               if self._lower_scored else self.option_return)
                if not self._choose(obs):
                    return self._end(obs, "no sub-goal left", upper_done=True)
                return self._act(obs)
            next_cell = self.grid.cell(posture)
            if self._linear and not self.frozen:
                self.current.ac.end_option(self._lower_score(obs.t, scored_end) if self._lower_scored else
                                           self.option_return + self._option_discount(obs.t) * self.q.value(next_cell))
            if p.upper == "smdp":
                reward, discount = self.option_return, self._option_discount(obs.t)
            else:
                reward = r_sub(SubgoalResult.SUBGOAL, obs.head_height, p.total_length) if p.use_r_sub else 0.0
                discount = None
            if not self.frozen:
                self.q.update(self.cell, self.action, reward, next_cell, discount)
            if not self._choose(obs):
                return self._end(obs, "no sub-goal left", upper_done=True)
            return self._act(obs)
        if not self.frozen:
            self.last_td_error = self.current.ac.update(x_prev, a, self._r_goal(dist), x)
        return self._act(obs)

    def _r_goal(self, dist: float) -> float:
        """The lower level's reward rate toward its sub-goal, eq. 3.19 (= 4.42), 1/s."""
        return goal_reward(dist, self.params.s_theta_deg * D)

    def _lower_discount(self, t: float) -> float:
        """e^{-(t - t_option)/tau} of the lower level's return (tau of 3.12)."""
        return math.exp(-(t - self.t_option) / self.params.actor_critic.tau)

    def _lower_score(self, t: float, terminal: float | None) -> float:
        """The option's return under the lower level's reward (`linear_score` "lower"): what it
        earned by 4.42 so far, and at t its terminal reward (4.43), or, cut, its last reward rate
        for ever."""
        tail = terminal if terminal is not None else self.params.actor_critic.tau * self.lower_rate
        return self.lower_return + self._lower_discount(t) * tail

    def _option_discount(self, t: float) -> float:
        """e^{-(t_T - t)/tau_u} of eq. 4.35 for the option running since `t_option`."""
        return math.exp(-(t - self.t_option) / self.params.upper_tau)

    def abort_trial(self) -> None:
        """End a trial that was interrupted (controller switched, e-stop, stop) without any
        learning update: like the time limit, an interruption says nothing of the policy."""
        if not self._active:
            return
        if not self.frozen:
            self.depth.record_trial(self.T)
        self.current.ac.end_option(None)
        self.record = TrialRecord(trial=self.trials, outcome="aborted", subgoals=self.T,
                                  achieved=len(self.achieved), performance=self.performance,
                                  duration=self.t_last,
                                  path=[tuple(round(float(v) / D, 1) for v in self.goals.point(c)) for c in self.path])
        self._active = False

    def _end(self, obs: Observation, outcome: str, upper_done: bool = False) -> None:
        p = self.params
        if outcome == Outcome.STOOD.value and self.goal_cell != self.final_cell:
            # upright on the foot, held, while the sub-goal was short of the final goal (a
            # crouch, or bent at the hip): no stand-up, judged as the time limit (module doc)
            outcome = SHORT
        stood = outcome == Outcome.STOOD.value
        if not self._explore_option and not upper_done and not self.frozen:
            self.current.mean_tries.append(stood)    # an option that did not achieve, or the final's stand-up
        fell = outcome in (Outcome.FELL.value, Outcome.JUMPED.value)
        # eq. 4.43 at the final goal: the rates' match to standing still
        still = stillness(self.rates(obs), p.s_thetadot_deg_s * D) if stood else None
        module_learning = self.t_final is None or p.hold_learning
        if module_learning and self._last is not None and not self.frozen:
            x_prev, a = self._last
            if fell:
                self.current.ac.update(x_prev, a, 0.0, self.lower_state(obs), terminal_value=p.fall_reward)
            elif still is not None and p.hold_learning:
                self.current.ac.update(x_prev, a, 0.0, self.lower_state(obs), terminal_value=still)
        next_cell, discount = None, None
        # eq. 4.35 for the last option: standing on is worth 3.0 tau_u (4.19, y = h)
        option_value = self.option_return + self._option_discount(obs.t) * p.upper_tau * (
            p.height_reward if stood else p.height_reward * self.y_start / p.total_length if fell else 0.0)
        if self._linear and not self.frozen:
            if self._lower_scored:
                # 4.43 at a stand-up (the stillness the final option learns through the hold)
                self.current.ac.end_option(self._lower_score(obs.t, p.fall_reward if fell else still))
            else:
                # the linear term learns from options that ended in a state, not from cut ones
                self.current.ac.end_option(option_value if stood or fell else None)
        if p.upper == "smdp":
            discount = self._option_discount(obs.t)
            reward = option_value
            if outcome in ("time limit", SHORT) and self.route is None:
                next_cell = self.grid.cell(self.posture(obs))
        elif self.t_final is not None:
            # The final goal was reached: R_sub = 1, and R_main = 1 if it stood (3.8-3.10).
            reward = (upper_reward(SubgoalResult.FINAL_GOAL, stood, obs.head_height, p.total_length) if p.use_r_sub
                      else r_main(stood))
        else:
            reward = 0.0
        if stood:
            self.successes += 1
        if not self.frozen:
            self._learn_from_trial(reward, upper_done, stood, next_cell, discount)
        self.record = TrialRecord(
            trial=self.trials, outcome=outcome, subgoals=self.T, achieved=len(self.achieved),
            performance=self.performance, duration=obs.t,
            path=[tuple(round(float(v) / D, 1) for v in self.goals.point(c)) for c in self.path])
        self._active = False
        return None


# ---------------------------------------------------------------------- the robot's constants
RobotParams = TypeVar("RobotParams", "HRLParams", "PlainParams")


def for_robot(params: RobotParams, total_length: float, u_max: float) -> RobotParams:
    """`params` (HRLParams or learning.plain.PlainParams) with the robot's constants: L of eq.
    3.10 and 3.22 (m, foot centre to head) and u_max of eq. 3.16 (N m). They are the robot
    model's (standup.model), which this layer does not read: whoever builds a learner (the
    training config's loader, bench) passes them, and the daemon checks that the weights it
    loads carry them. A value `params` already holds must be the robot's (ValueError naming it
    otherwise)."""
    ac = params.actor_critic
    for name, have, want in (("total_length", params.total_length, total_length), ("actor_critic.u_max", ac.u_max, u_max)):
        if have is not None and have != want:
            raise ValueError(f"{name}: {have} is not the robot's ({want})")
    return dataclasses.replace(params, total_length=total_length, actor_critic=dataclasses.replace(ac, u_max=u_max))


# ---------------------------------------------------------------------- changing a loaded agent
def with_learning_params(agent: HierarchicalAgent, actor_critic: ActorCriticParams | None = None,
                         noise: NoiseSchedule | None = None) -> HierarchicalAgent:
    """Give `agent` (in place, between trials) new lower-level learning parameters and noise
    schedule, keeping everything it has learned; returns it.

    Sec. 3.4 goes on learning on the robot from the simulation's controllers with other
    learning rates (alpha_c = alpha_a = 0.05) and another schedule of eq. 3.21 (sigma1 = 0.3,
    sigma2 = 0.05, m1 = 0, m2 = 150). HRLParams is frozen, so the agent gets a new one
    (dataclasses.replace), and every existing module's ActorCritic and critic take the new
    ActorCriticParams; modules made later take them from the agent. A changed noise time
    constant or learning step rebuilds the modules' noise filters (restarted at each sub-goal
    anyway, ActorCritic.reset)."""
    if agent._active:
        raise RuntimeError("with_learning_params: a trial is running; change parameters between trials")
    changes = {k: v for k, v in (("actor_critic", actor_critic), ("noise", noise)) if v is not None}
    agent.params = dataclasses.replace(agent.params, **changes)
    ac_params = agent.params.actor_critic
    agent._linear = ac_params.alpha_l > 0.0
    agent._lower_scored = agent._linear and agent.params.linear_score == "lower"
    for cell, m in agent.modules.items():
        ac, acp = m.ac, agent.module_params(cell)
        if (ac.params.tau_n, ac.params.dt) != (acp.tau_n, acp.dt):
            ac._noise = LowPassNoise(agent.n_joints, tau_n=acp.tau_n, dt=acp.dt)
        ac.params = acp
        ac.critic.params = acp
    return agent


# ---------------------------------------------------------------------- state for weight files
def agent_state(agent: HierarchicalAgent) -> tuple[dict, dict[str, np.ndarray]]:
    """Everything needed to resume learning or run the controller, as (JSON-able metadata,
    arrays). Between trials only: a trial's own traces are not kept."""
    if agent._active:
        raise RuntimeError("agent_state: a trial is running; save between trials")
    meta = {
        "trials": agent.trials, "successes": agent.successes,
        "rng": agent.rng.bit_generator.state,
        "modules": sorted(agent.modules),
    }
    arrays: dict[str, np.ndarray] = {
        "q": agent.q.q.copy(), "q_traces": agent.q.e.copy(),
        "depth": agent.depth._trials_by_length.copy(),
    }
    for cell, m in agent.modules.items():
        nets = [("critic", m.ac.critic.net), ("actor", m.ac.actor)]
        if isinstance(m.ac, ActorDisturberCritic):
            nets.append(("disturber", m.ac.disturber))
        for net_name, net in nets:
            arrays[f"m{cell}_{net_name}_centres"] = net.centres
            arrays[f"m{cell}_{net_name}_scales"] = net.scales
            arrays[f"m{cell}_{net_name}_weights"] = net.weights.copy()
        if m.ac.linear.any() or agent.params.actor_critic.alpha_l > 0.0:   # chapter 3's files unchanged
            arrays[f"m{cell}_linear"] = m.ac.linear.copy()
            arrays[f"m{cell}_linear_spread"] = m.ac.linear_spread.copy()
        arrays[f"m{cell}_desired_rates"] = (np.full(len(agent.x_index) // 2, np.nan)
                                            if m.desired_rates is None else m.desired_rates.copy())
        if agent.params.linear_explore != "every":        # other files unchanged
            arrays[f"m{cell}_mean_tries"] = np.array(m.mean_tries, dtype=np.float64)
    return meta, arrays


def restore_agent(params: HRLParams, meta: dict, arrays: dict[str, np.ndarray]) -> HierarchicalAgent:
    """Rebuild an agent from `agent_state`'s output (checked by the caller's file format)."""
    from standup.learning.ingnet import INGnet

    rng = np.random.default_rng()
    rng.bit_generator.state = meta["rng"]
    agent = HierarchicalAgent(params, rng)
    if arrays["q"].shape != agent.q.q.shape:
        raise ValueError(f"Q table shape {arrays['q'].shape} does not match the grid {agent.q.q.shape}")
    agent.q.q[:] = arrays["q"]
    agent.q.e[:] = arrays["q_traces"]
    agent.depth._trials_by_length = arrays["depth"].astype(np.int64).copy()
    agent.trials, agent.successes = int(meta["trials"]), int(meta["successes"])
    for cell in meta["modules"]:
        m = agent.module(int(cell))
        robust = isinstance(m.ac, ActorDisturberCritic)
        for net_name in ("critic", "actor", "disturber") if robust else ("critic", "actor"):
            c, s, w = (arrays[f"m{cell}_{net_name}_{k}"] for k in ("centres", "scales", "weights"))
            net = INGnet.from_arrays(agent.net_params, c, s, w) if len(c) else INGnet(agent.net_params, w.shape[1])
            if net_name == "critic":
                m.ac.critic.net = net
            elif net_name == "actor":
                m.ac.actor = net
            else:
                m.ac.disturber = net                              # type: ignore[attr-defined]
        linear = arrays.get(f"m{cell}_linear")      # absent in files of chapter 3's actor
        if linear is not None:
            if linear.shape != m.ac.linear.shape:
                raise ValueError(f"module {cell}: linear term of shape {linear.shape}, expected {m.ac.linear.shape}")
            m.ac.linear[:] = linear
            spread = arrays.get(f"m{cell}_linear_spread")
            if spread is not None:
                if spread.shape != linear.shape or not np.all(spread >= 0.0):
                    raise ValueError(f"module {cell}: linear term's spread of shape {spread.shape}, "
                                     f"expected {linear.shape} and >= 0")
                m.ac.linear_spread[:] = spread
        rates = arrays[f"m{cell}_desired_rates"]
        m.desired_rates = None if np.isnan(rates).any() else rates.copy()
        tries = arrays.get(f"m{cell}_mean_tries")
        if tries is not None:
            if tries.ndim != 1 or not np.isin(tries, (0.0, 1.0)).all():
                raise ValueError(f"module {cell}: mean_tries must be a list of 0 and 1, got {tries!r}")
            m.mean_tries.extend(bool(v) for v in tries[-m.mean_tries.maxlen:])   # type: ignore[misc]
    return agent
