"""Robust RL on the nonlinear pendulum swing-up (sec. 5.4.2): policies by value gradient
(eq. 5.32, 5.33) from a critic learned on line, with and without the disturber.

The model is input-affine (eq. 5.29, 5.41): theta'' = f(x) + g u + g w, with the control u and
the disturbance w both torques at the joint (N m), g = 1 / (m l^2) of the model's pendulum
(the one learned on, m = 1 kg, l = 1 m). Eq. 5.41 writes g1 = (0, 1)' and g2 = (0, 1/(m l^2))';
at m = l = 1 they are the same. The augmented reward is

    q = cos(theta) - 1 - R u^2 + gamma^2 w^2,   R = 0.04                   (eq. 5.42)

and the greedy pair for the critic's V (5.32, 5.33) is u = g V_omega / (2 R) and
w = -g V_omega / (2 gamma^2), V_omega = dV/d theta'. The thesis does not say how they are bounded;
the torque of sec. 5.4's swing-up is (Doya 2000: 5 N m, learning/pendulum.py), so both go
through a smooth saturation with the same slope at zero:

    u = T_max tanh(g V_omega / (2 R T_max)),   w = -W_max tanh(g V_omega / (2 gamma^2 W_max)).

W_max (ours: 2.5 N m, half of T_max) is not in the thesis either: an unbounded disturber, or
one as strong as the control, cancels it everywhere at gamma = 0.22 (its slope there is 0.83
of the control's) and nothing can be learned. gamma = inf is standard model-based RL
(Doya 2000): no disturber. Exploration: low-pass filtered noise added inside u's saturation,
sigma = sigma_s min[1, max[0, V1 - V]] (eq. 3.21's rule). The critic is this package's
TD(lambda) critic (Appendix D, D.20-D.24) on an INGnet over (wrapped theta, theta').

The thesis also learned the input gain g (its reference [10]); we give the learner the
training pendulum's g, which is what a learned gain converges to there. On a heavier pendulum
a gain learned on line would converge to that pendulum's 1 / (m l^2): `swings_up(...,
true_gain=True)` tries the frozen critic with that gain, the one thing such learning changes in
5.32.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .actor_critic import ActorCriticParams, TDCritic
from .ingnet import INGnetParams
from .noise import LowPassNoise, exploration_sigma
from .pendulum import Pendulum, PendulumParams, SwingUpTrial, TrialTally


@dataclass(frozen=True)
class RobustSwingUpParams:
    """gamma: robustness criterion (inf: standard RL). R: control cost of 5.42 (per N^2 m^2 s).
    w_max: disturbance torque bound, N m. g: the model's input gain 1/(m l^2), 1/(kg m^2).
    sigma_s: exploration size (eq. 3.21's rule, with the critic parameters' V1)."""

    gamma: float = 0.22
    R: float = 0.04
    w_max: float = 2.5
    g: float = 1.0
    sigma_s: float = 0.5

    def __post_init__(self) -> None:
        if not (self.gamma > 0.0 and self.R > 0.0 and self.w_max >= 0.0 and self.g > 0.0 and self.sigma_s >= 0.0):
            raise ValueError("RobustSwingUpParams: expected gamma, R, g > 0 and w_max, sigma_s >= 0, got "
                             f"gamma={self.gamma}, R={self.R}, w_max={self.w_max}, g={self.g}, sigma_s={self.sigma_s}")


class RobustValueGradient:
    """The learner: a TD(lambda) critic and the value-gradient control and disturbance."""

    def __init__(self, params: RobustSwingUpParams, critic: ActorCriticParams, net: INGnetParams) -> None:
        self.params = params
        self.critic = TDCritic(critic, net)
        self.noise = LowPassNoise(1, critic.tau_n, critic.dt)
        self.t_max = critic.u_max

    def reset(self, x0: ArrayLike, rng: np.random.Generator | None = None) -> None:
        """Start a trial at x0: the critic's traces, and the exploration noise from a fresh draw."""
        self.critic.reset(x0)
        if rng is not None:
            self.noise.reset(rng)

    def act(self, x: ArrayLike, rng: np.random.Generator | None = None,
            disturb: bool = True) -> tuple[float, float]:
        """(u, w) in N m at state x; rng None: no exploration noise; disturb False: w = 0."""
        p = self.params
        v_omega = float(self.critic.net.gradient(x)[0, 1])
        drive = p.g * v_omega / (2.0 * p.R * self.t_max)
        if rng is not None and p.sigma_s > 0.0:
            sigma = exploration_sigma(p.sigma_s, self.critic.params.v1, self.critic.value(x))
            drive += sigma * float(self.noise.step(rng)[0])
        u = self.t_max * math.tanh(drive)
        w = 0.0
        if disturb and math.isfinite(p.gamma) and p.w_max > 0.0:
            w = -p.w_max * math.tanh(p.g * v_omega / (2.0 * p.gamma ** 2 * p.w_max))
        return u, w

    def reward(self, theta: float, u: float, w: float) -> float:
        """q of eq. 5.42, per second (w's reward only where there is a disturber)."""
        p = self.params
        q = math.cos(theta) - 1.0 - p.R * u * u
        if math.isfinite(p.gamma):
            q += p.gamma ** 2 * w * w
        return q


def run_robust_trial(agent: RobustValueGradient, env: Pendulum, rng: np.random.Generator, learn: bool = True,
                     disturb: bool = True, random_start: bool = False) -> SwingUpTrial:
    """One trial: act (with noise while learning), step the pendulum with u + w, learn from q
    (5.42). Starts hanging, or with `random_start` at rest at an angle uniform over the circle
    (Doya 2000's trials, which let the critic see the whole circle early). Over-rotation is
    terminal with the value of hanging for ever, -2 tau (q = -2 a second). `learn=False`: no
    noise, no learning (`disturb` as given)."""
    x = env.reset(rng)
    if random_start:
        env.theta = math.pi + float(rng.uniform(-math.pi, math.pi))
        x = env.state
    agent.reset(x, rng if learn else None)
    terminal = -2.0 * agent.critic.params.tau
    tally = TrialTally(env.params.dt)
    while not env.done:
        u, w = agent.act(x, rng if learn else None, disturb=disturb)
        x_next = env.step(u, disturbance=w)
        if learn:
            agent.critic.update(x, agent.reward(env.theta, u, w), x_next,
                                terminal_value=terminal if env.over_rotated else None)
        x = x_next
        tally.add(env, env.reward())
    return tally.result(env)


def swings_up(agent: RobustValueGradient, m: float, mu: float, base: PendulumParams, hold: float = 5.0,
              true_gain: bool = False) -> bool:
    """The frozen controller (no noise, no disturber) on a pendulum of mass m (kg) and
    friction mu (N m s/rad), from hanging: upright (|theta| < 45 deg) for the trial's last
    `hold` s, without over-rotating. `true_gain`: 5.32 with this pendulum's g = 1 / (m l^2)
    instead of the one learned on (the critic unchanged)."""
    env = Pendulum(dataclasses.replace(base, m=m, mu=mu, start_spread=0.0))
    if true_gain:
        agent = copy.copy(agent)                  # the same critic; only the gain differs
        agent.params = dataclasses.replace(agent.params, g=1.0 / (m * base.l ** 2))
    trial = run_robust_trial(agent, env, np.random.default_rng(0), learn=False, disturb=False)
    return not trial.over_rotated and trial.final_hold >= hold - 1e-9


def mass_scan(agent: RobustValueGradient, base: PendulumParams, masses: np.ndarray,
              mu: float = 0.01, true_gain: bool = False) -> dict[str, object]:
    """`swings_up` for every mass in `masses` (ascending, kg): each outcome, the heaviest
    reached with every lighter one too (`max_m_contiguous`, 0 if the first fails) and the
    heaviest that succeeds at all (`max_m_any`)."""
    ok = [swings_up(agent, float(m), mu, base, true_gain=true_gain) for m in masses]
    contiguous = 0.0
    for m, good in zip(masses, ok):
        if not good:
            break
        contiguous = float(m)
    return {"masses": [float(m) for m in masses], "swings_up": ok, "max_m_contiguous": contiguous,
            "max_m_any": max((float(m) for m, good in zip(masses, ok) if good), default=0.0)}
