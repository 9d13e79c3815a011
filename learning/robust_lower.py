"""Robust RL in the hierarchy's lower level (sec. 5.5): each module an actor-disturber-critic
(sec. 5.3.1, Fig. 5.3) instead of chapter 3's actor-critic (learning.actor_critic).

The module's actor and critic are chapter 3's (eqs. 3.11-3.18 as discretised in Appendix D,
D.20-D.24, with chapter 4's linear term). Beside them a disturber: an INGnet g(x) like the
actor's f(x), on the same inputs, one output per joint, whose output is a torque at the joint
besides the motor's,

    w_j = w_max h(g_j(x) + sigma_w n_w,j(t))                       (the disturber's policy, 5.3.1)

with h the actor's saturating sigmoid (learning.actor_critic: |h| < 1, so |w_j| < w_max = 10
N m, sec. 5.5.1) and n_w low-pass filtered unit noise like the actor's (tau_n, sec. 3.2.3). The
simulated robot applies w to its joints outside the motors' saturation (sim_bus.physics: the
disturbance is the world's, not the motor's, so u_max stays the actor's alone).

Our reading of sec. 5.3's augmented reward: the critic learns from

    q(t) = r(t) + omega(w(t)),   omega(w) = gamma^2 w'w            (5.11, 5.12)

with r the lower level's reward (3.19, 4.42, the terminal rewards of 3.20 and 4.43 as they
are) and w in N m, so gamma^2 is in 1/(s N^2 m^2). The thesis calls omega "an additional
reward for withstanding a disturbing input": the actor earns it, and the disturber, which
minimises the value the actor maximises, pays it, so it does not push where pushing does not
lower the value. Sec. 5.5 gives no gamma; ours (0.03, table RobustLowerParams) makes the
disturber's full 10 N m on both joints worth 0.18 per second, a fifth of the reward's range of
3.19 ([-1, 0] per second): large enough that the disturber is held back where it achieves
nothing, small enough that the critic's value still says where the sub-goal is.

The TD error delta (5.15, in the discrete form D.21 with q for r) drives all three:

    v_i   <- v_i   + alpha_c delta e_i                              (5.18, D.22)
    w^u_ij <- w^u_ij + alpha_a delta sigma n_u,j b^A_i(x)            (5.20, D.23)
    w^w_ij <- w^w_ij - alpha_w delta sigma_w n_w,j b^A_i(x)          (5.21)

the disturber's step the actor's with the sign turned: it moves g where its exploration made
the TD error negative (the value lower than expected).

Turns (sec. 5.4.2, "we train the actor and the disturber in turns", against the credit
assignment of two explorations at once): with `turns = "trials"` odd-numbered trials are the
actor's (it explores and learns, eq. 3.21's schedule; the disturber acts with its present
g(x), unexplored and unlearned) and even-numbered ones the disturber's (it explores and learns
with sigma_w; the actor acts unexplored, and chapter 4's linear term is not explored). The
critic learns in every trial. `turns = "together"` explores and learns both in every trial.

Frozen (`HierarchicalAgent.frozen`) or where nothing can apply a disturbance (the daemon:
`HierarchicalAgent.disturb` False) the disturber is absent, w = 0, and the module is exactly
the actor-critic it contains: the stand-up is the actor's alone. Pure numpy, no global state;
all randomness from the Generator passed in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .actor_critic import Action, ActorCritic, ActorCriticParams, FloatArray, h
from .ingnet import INGnet, INGnetParams
from .noise import LowPassNoise


@dataclass(frozen=True)
class RobustLowerParams:
    """The disturber's parameters (sec. 5.3.1, 5.5.1); the actor's and the critic's are
    ActorCriticParams.

    Attributes:
        w_max: the disturbance's bound, N m per joint (10, sec. 5.5.1).
        gamma: robustness criterion of omega = gamma^2 w'w (5.12), 1/(s^0.5 N m) (ours, module doc).
        alpha_w: the disturber's learning rate per learning step (5.21), like alpha_a.
        sigma_w: the disturber's exploration size, dimensionless inside h (in units of w_max).
        turns: "trials" (actor and disturber learn in alternate trials, sec. 5.4.2) or "together".
    """

    w_max: float = 10.0
    gamma: float = 0.03
    alpha_w: float = 0.02
    sigma_w: float = 0.3
    turns: str = "trials"

    def __post_init__(self) -> None:
        if self.turns not in ("trials", "together"):
            raise ValueError(f"RobustLowerParams turns: expected 'trials' or 'together', got {self.turns!r}")
        if not (self.w_max >= 0.0 and self.gamma >= 0.0 and self.alpha_w >= 0.0 and self.sigma_w >= 0.0):
            raise ValueError("RobustLowerParams: expected w_max, gamma, alpha_w, sigma_w >= 0, got "
                             f"{self.w_max}, {self.gamma}, {self.alpha_w}, {self.sigma_w}")


@dataclass(frozen=True)
class Disturbance:
    """What :meth:`ActorDisturberCritic.disturb` chose at x(t): w (N m per joint), g(x)
    (dimensionless), the noise n_w(t) and the size sigma_w it was explored with (0: not)."""

    w: FloatArray
    g: FloatArray
    noise: FloatArray
    sigma: float


class ActorDisturberCritic(ActorCritic):
    """A lower-level module of sec. 5.5: chapter 3's actor-critic plus a disturber (module doc).

    Per learning step: ``a = m.act(x, rng, sigma_s)``, ``d = m.disturb(x, rng, explore)``, apply
    the servo with ``a`` and the joint torques ``d.w``, then ``m.update(x, a, r, x_next)``: the
    update takes the disturbance of the step from the last `disturb` (none since `reset`: w = 0).
    """

    def __init__(self, params: ActorCriticParams, robust: RobustLowerParams, critic_net: INGnetParams,
                 actor_net: INGnetParams, n_outputs: int) -> None:
        super().__init__(params, critic_net, actor_net, n_outputs)
        self.robust = robust
        self.disturber = INGnet(actor_net, n_outputs=n_outputs)
        self._w_noise = LowPassNoise(n_outputs, tau_n=params.tau_n, dt=params.dt)
        self._last: Disturbance | None = None

    def reset(self, x0: ArrayLike, rng: np.random.Generator) -> None:
        super().reset(x0, rng)
        self._w_noise.reset(rng)
        self._last = None

    def disturb(self, x: ArrayLike, rng: np.random.Generator, explore: bool) -> Disturbance:
        """w(t) at x(t), N m; explored with sigma_w when `explore` (the noise advances one
        step dt either way, so a trial's noise does not depend on whose turn it is)."""
        rp = self.robust
        n = self._w_noise.step(rng)
        g = self.disturber.output(x)
        sigma = rp.sigma_w if explore else 0.0
        d = Disturbance(w=rp.w_max * h(g + sigma * n), g=g, noise=n, sigma=sigma)
        self._last = d
        return d

    def omega(self, w: ArrayLike) -> float:
        """omega(w) = gamma^2 w'w of eq. 5.12, per second (w in N m)."""
        wa = np.asarray(w, dtype=np.float64)
        return self.robust.gamma ** 2 * float(wa @ wa)

    def update(self, x: ArrayLike, action: Action, r: float, x_next: ArrayLike,
               terminal_value: float | None = None) -> float:
        """D.20-D.24 with q = r + omega(w) (5.11) for r, then the disturber's step (5.21);
        returns the TD error delta(t+dt)."""
        d = self._last
        if d is None:
            return super().update(x, action, r, x_next, terminal_value)
        b = self.disturber.activations(x)
        delta = super().update(x, action, r + self.omega(d.w), x_next, terminal_value)
        if d.sigma > 0.0:
            self.disturber.weights[:] -= self.robust.alpha_w * delta * np.outer(b, d.sigma * d.noise)
        # an allocated unit takes the network's own output there (as the actor's)
        self.disturber.maybe_allocate(x, d.g, error=abs(delta))
        return delta
