"""Continuous-time actor-critic TD(lambda) of the lower level (sec. 3.2.3, eqs. 3.11-3.18),
discretised as in the thesis's Appendix D (eqs. D.20-D.24).

Continuous-time rules (sec. 3.2.3):

    V(x) = sum_i v_i b^C_i(x)                                       (3.11)
    delta(t) = r(t) - V(x(t)) / tau + dV(x(t))/dt                   (3.12)
    dv_i/dt = alpha_c delta(t) e_i(t)                               (3.13)
    de_i/dt = -e_i(t) / kappa + b^C_i(x(t))                         (3.14)
    f_j(x) = sum_i w_ij b^A_i(x)                                    (3.15)
    u_j = u_max h(f_j(x) + sigma n_j(t))                            (3.16)
    dw_ij/dt = alpha_a delta(t) sigma n_j(t) b^A_i(x(t))            (3.17)

Discretisation (Appendix D): dV/dt is not a finite difference of successive values but
(V - V_bar) / kappa, with V_bar the value low-pass filtered with time constant kappa along the
trajectory (the derivation of D.19 shows this makes the update exactly the eligibility-trace
rule B.9). One learning step of length dt, from x(t) to x(t + dt), is

    e_i <- (1 - dt/kappa) e_i + b^C_i(x(t)) dt                                   (D.20)
    delta = r(t+dt) - V(x(t+dt)) / tau + (V(x(t+dt)) - V_bar(t)) / kappa         (D.21)
    v_i <- v_i + alpha_c delta e_i                                               (D.22)
    w_ij <- w_ij + alpha_a delta sigma n_j(t) b^A_i(x(t))                         (D.23)
    V_bar <- (1 - dt/kappa) V_bar + (dt/kappa) V(x(t+dt))                         (D.24)

with V_bar = V(x(0)) at the start. D.22-D.23 have no factor dt, so alpha_c and alpha_a
(0.02 in sec. 3.3.1) are rates per learning step, equivalent to continuous-time rates
alpha / dt (2 1/s at dt = 0.01 s); we follow D.22-D.23 as printed, so changing dt changes the
learning speed. V(x(t+dt)) in D.24 is the same number that entered D.21 (before D.22).

Measured property of this scheme (tests/learning, 1-D drift x' = c): V_bar lags V by about
kappa, so the fixed point has the effective time constant tau - kappa where the value curves
(exactly right for values linear in time), and learning needs units wider than the distance
the state moves in kappa. With kappa c mu = 0.25-0.4 (mu the unit's inverse radius) it
converged; at 0.6-1.0 it was slow and poor; at 2 it diverged even with alpha_c = 0.005. With
the thesis's mu (2.0 1/rad, 0.50 s/rad) 0.4 corresponds to 2 rad/s and 8 rad/s^2.

Terminal states: at a terminal state the reward of eq. 3.20 is given once, as an impulse.
An impulse R at t_e contributes R exp(-(t_e - t)/tau) to V(t) (eq. 2.4), which is exactly what
a terminal state of value R contributes, so we fold it in by setting V(x(t_e)) := R in D.21
(no network is evaluated there), and the trial ends: reset before the next update. When the time limit is reached
the thesis does not update the lower level at the end (sec. 3.2.3): the caller just stops.

Unit allocation (Appendix A, rule A.3) is tried every step in both networks. The "desired
output" is not stated for either; our reading:
- error: the TD error |delta| in both networks (e_max = 0: any TD error), the learners' only
  error signal;
- weight: the network's present output there (critic V(x(t+dt)), actor f(x(t))), so that an
  allocation adds resolution without changing the function where it is made.
Why not a target such as V + tau delta: delta contains the derivative estimate
(V - V_bar) / kappa, so a unit that moves V by a jump J raises the next delta by about J / kappa
and the next target by tau J / kappa = 5 J. On the stand-up robot, whose state moves through
several fresh units per 10 ms at first, that loop made the value diverge within 0.1 s.

The linear term of chapter 4 (eq. 4.41, u = f(x) + b x + c): the lower level's actor adds a
linear function of the state to the Gaussian network's output. The thesis initialises it "as the
PD servo controller" toward the sub-goal; here the PD servo of eq. 3.18 stays where it is (inside
h, run every servo tick with the freshest state) and the linear term L phi(x) learns what is added
to it, starting from 0, so at the start the actor is exactly the PD servo and a learned gain is a
change of the servo's gains, or a gain on the pitch, which the servo has none of. Features:
phi = (angles, rate_scale x rates, 1).

The thesis gives no rule or rate for b and c. Ours explores in the parameters, not the actions,
by the cross-entropy method (CEM; Rubinstein 1999, for policies Szita and Lorincz 2006): the
module keeps a mean L and a spread s of the same shape; each option it drives with
L + s * z, z ~ N(0, I), and each option that ends at a terminal state (sub-goal achieved, fall,
stand-up) is scored by the caller (`end_option`; learning.hierarchy gives the option's return
as the upper level sees it, 4.35). After `linear_population` scored options the `linear_elite`
best give the new mean and spread, blended with the old (keep = linear_keep):

    L <- keep L + (1 - keep) mean_elite(L + s z),   s <- max(keep s + (1 - keep) std_elite, s_min).

The bare controller (sigma_s = 0) is L itself, and an unexplored option credits nothing; an
option cut by the time limit teaches nothing (as it teaches the critic nothing, sec. 3.2.3).
Why parameters and not actions: what a gain on the pitch decides (braking the rise) shows only
at the option's end, while the actor's rule (3.17) credits the 10 ms TD error; measured on the
three-link robot, that rule normalised by |phi|^2 passed u_max within 60 trials at 0.05 and made
the robot fall or jump within 0.4 s in every trial after, and at 0.005 no sub-goal was achieved
after trial 150 in 1000. Why selection and not a gradient: a stand-up's outcome is chaotic in the gains (a given robot
stands in every trial or in none as a gain moves by a few hundredths), so the difference of two
returns is mostly noise; symmetric parameter-exploring gradients (PGPE, and ARS with four
directions a step) wandered away from the servo's own stand-up on the nominal robot within 200
trials and found no gains standing both test robots in 800, where CEM from the same start did
(bench/RESULTS.md, E7r). Why s apart
from sigma_s: at the final goal sigma_s is sigma_0 = 0.01 (3.21), and the option whose pitch
feedback decides the balance would explore gains of 0.003. `alpha_l = 0` is
chapter 3's actor (no term); `alpha_l > 0` switches the term on (its value is not a rate: CEM's
step is the blend above).

h(x): the thesis prints h(x) = (pi/2) arctan((2/pi) x) (sec. 3.2.3), which saturates at
+-pi^2/4 = +-2.47, so u_max would not be the maximum torque. We use
h(x) = (2/pi) arctan((pi/2) x): slope 1 at 0 like the printed one, and saturating at +-1, so
|u| < u_max as the text says ("a sigmoid function to saturate output with maximum torque u_max").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .ingnet import INGnet, INGnetParams
from .noise import LowPassNoise, exploration_sigma

FloatArray = NDArray[np.float64]


def h(x: ArrayLike) -> FloatArray:
    """Saturating sigmoid h(x) = (2/pi) arctan((pi/2) x): h'(0) = 1, |h| < 1 (see module doc)."""
    return (2.0 / math.pi) * np.arctan((math.pi / 2.0) * np.asarray(x, dtype=np.float64))


@dataclass(frozen=True)
class ActorCriticParams:
    """Parameters of the lower-level learner; defaults are the thesis's (secs. 3.2.3, 3.3.1, 3.4).

    Attributes:
        tau: time constant of the value function, s (0.5).
        kappa: time constant of the eligibility traces and of V_bar, s (0.1).
        alpha_c, alpha_a: critic and actor learning rates per learning step (0.02; see module doc).
        dt: learning step, s (0.01, sec. 3.4).
        u_max: output saturation of eq. 3.16, actuator units: on the robot its torque limit u_max
            (sec. 3.2.3, N m), the robot model's, which whoever builds the learner fills in
            (`learning.hierarchy.for_robot`); None until then, and an ActorCritic refuses it.
        v1: exploration parameter V1 of sigma = sigma_s min[1, max[0, V1 - V]] (0.5, sec. 3.3.1).
        tau_n: time constant of the exploration noise, s (0.1, sec. 3.2.3).
        alpha_l: > 0 switches on the linear term of eq. 4.41 and its learning (module doc).
        linear_sigma: the linear term's initial spread s, in gain units (module doc).
        linear_sigma_min: the least spread s keeps, gain units.
        linear_population: scored options per step of the mean and spread.
        linear_elite: the best of them a step uses, at most linear_population.
        linear_keep: the share of the old mean and spread a step keeps, in [0, 1).
        linear_inputs: "all" (every angle and rate) or "pitch" (theta0 and its rate only: the
            feedback the servo lacks; the joints' gains stay the servo's).
        rate_scale: s, the rates' factor in the linear term's features (rad/s -> rad).
    """

    tau: float = 0.5
    kappa: float = 0.1
    alpha_c: float = 0.02
    alpha_a: float = 0.02
    dt: float = 0.01
    u_max: float | None = None
    v1: float = 0.5
    tau_n: float = 0.1
    alpha_l: float = 0.0
    linear_sigma: float = 0.5
    linear_sigma_min: float = 0.15
    linear_population: int = 32
    linear_elite: int = 8
    linear_keep: float = 0.5
    rate_scale: float = 0.1
    linear_inputs: str = "all"

    def __post_init__(self) -> None:
        if self.linear_inputs not in ("all", "pitch"):
            raise ValueError(f"ActorCriticParams linear_inputs: expected 'all' or 'pitch', got {self.linear_inputs!r}")
        if not (0.0 < self.dt < self.kappa <= self.tau):
            raise ValueError(
                "ActorCriticParams: expected 0 < dt < kappa <= tau (D.20 and D.24 need "
                f"1 - dt/kappa > 0; B.10 needs kappa <= tau), got dt={self.dt}, "
                f"kappa={self.kappa}, tau={self.tau}"
            )
        if min(self.alpha_c, self.alpha_a, self.alpha_l, self.linear_sigma) < 0.0 or not (
                (self.u_max is None or self.u_max > 0.0) and self.tau_n > 0.0 and self.rate_scale > 0.0):
            raise ValueError(
                "ActorCriticParams: expected alpha_c, alpha_a, alpha_l, linear_sigma >= 0 and u_max, tau_n, "
                "rate_scale > 0"
            )
        if not 1 <= self.linear_elite <= self.linear_population:
            raise ValueError("ActorCriticParams: expected 1 <= linear_elite <= linear_population, got "
                             f"{self.linear_elite} and {self.linear_population}")
        if not (0.0 <= self.linear_keep < 1.0 and 0.0 <= self.linear_sigma_min):
            raise ValueError("ActorCriticParams: expected 0 <= linear_keep < 1 and linear_sigma_min >= 0, got "
                             f"{self.linear_keep} and {self.linear_sigma_min}")


class TDCritic:
    """The critic V(x) (3.11) learned by continuous-time TD(lambda) as in D.20-D.22 and D.24."""

    def __init__(self, params: ActorCriticParams, net: INGnetParams) -> None:
        self.params = params
        self.net = INGnet(net, n_outputs=1)
        self._e = np.zeros(0)
        self._v_bar: float | None = None

    def value(self, x: ArrayLike) -> float:
        """V(x), in reward units x seconds."""
        net = self.net
        return net.value0(net._check_x(x))

    def reset(self, x0: ArrayLike) -> None:
        """Start a trial at x0: traces to zero and V_bar(0) = V(x(0)) (Appendix D, step 1)."""
        self._e = np.zeros(self.net.n_units)
        self._v_bar = self.value(x0)

    def update(
        self, x: ArrayLike, r: float, x_next: ArrayLike, terminal_value: float | None = None
    ) -> float:
        """One learning step from x(t) to x(t+dt); returns delta(t+dt) of D.21, reward units.

        Args:
            x, x_next: states at t and t + dt.
            r: reward rate r(t+dt), reward units per second.
            terminal_value: if x_next is terminal, the terminal reward (eq. 3.20), used as
                V(x(t+dt)); the trial then ends and needs :meth:`reset` before the next update.
        """
        if self._v_bar is None:
            raise RuntimeError("TDCritic.update: call reset(x0) at the start of a trial")
        p = self.params
        decay = 1.0 - p.dt / p.kappa
        self._e *= decay
        self._e += self.net.activations(x, copy=False) * p.dt
        v_next = self.value(x_next) if terminal_value is None else float(terminal_value)
        delta = r - v_next / p.tau + (v_next - self._v_bar) / p.kappa
        self.net.weights[:, 0] += p.alpha_c * delta * self._e
        if terminal_value is None:
            self._v_bar = decay * self._v_bar + (p.dt / p.kappa) * v_next
            if self.net.maybe_allocate(x_next, [v_next], error=abs(delta)):
                self._e = np.append(self._e, 0.0)
        else:
            self._v_bar = None
        return delta


@dataclass(frozen=True)
class Action:
    """What :meth:`ActorCritic.act` chose at x(t).

    Attributes:
        u: u_max h(f + sigma n) of eq. 3.16, actuator units.
        f: the actor's output f(x) (3.15), dimensionless.
        noise: n(t), unit-variance low-pass noise (one per output).
        sigma: the noise size sigma used.
        value: V(x(t)) that set sigma.
    """

    u: FloatArray
    f: FloatArray
    noise: FloatArray
    sigma: float
    value: float


class ActorCritic:
    """Lower-level learner: a TD(lambda) critic and an INGnet actor (sec. 3.2.3, Appendix D).

    A 100 Hz loop does, per learning step: ``a = ac.act(x, rng, sigma_s)``, apply ``a.u`` (or
    learning.rewards.servo_joint_torque (eq. 3.18) with ``a.f`` and ``a.sigma * a.noise``), then
    ``ac.update(x, a, r, x_next)``; at a trial's start ``ac.reset(x0, rng)``.
    """

    def __init__(
        self,
        params: ActorCriticParams,
        critic_net: INGnetParams,
        actor_net: INGnetParams,
        n_outputs: int,
    ) -> None:
        if len(critic_net.mu) != len(actor_net.mu):
            raise ValueError(
                f"ActorCritic: critic and actor inputs differ ({len(critic_net.mu)} vs "
                f"{len(actor_net.mu)} dimensions)"
            )
        if params.u_max is None:
            raise ValueError("ActorCritic: ActorCriticParams.u_max is not set (the robot's torque limit, "
                             "N m: learning.hierarchy.for_robot fills it from the robot model)")
        self.params = params
        self.critic = TDCritic(params, critic_net)
        self.actor = INGnet(actor_net, n_outputs=n_outputs)
        #: The linear term of eq. 4.41, (n_outputs, n_inputs + 1): gains on the features of
        #: :meth:`features`, the last column the constant c. Zero for chapter 3's actor.
        n_features = 3 if params.linear_inputs == "pitch" else len(actor_net.mu) + 1
        self.linear = np.zeros((n_outputs, n_features))
        self._noise = LowPassNoise(n_outputs, tau_n=params.tau_n, dt=params.dt)
        #: The spread s of the linear term's exploration (module doc), gain units.
        self.linear_spread = np.full_like(self.linear, params.linear_sigma)
        # this option's exploration s z and the generation's scored options as (s z, score)
        self._explore = np.zeros_like(self.linear)
        self._drawn = np.zeros_like(self.linear)
        self._population: list[tuple[np.ndarray, float]] = []
        self._explored = False
        self._linear_on = params.alpha_l > 0.0

    def features(self, x: ArrayLike) -> FloatArray:
        """phi(x) = (angles, rate_scale x rates, 1) of the linear term (eq. 4.41), or with
        `linear_inputs = "pitch"` (theta0, rate_scale x theta0_dot, 1)."""
        xa = np.asarray(x, dtype=np.float64)
        n = xa.shape[0] // 2
        if self.params.linear_inputs == "pitch":
            return np.array((xa[0], self.params.rate_scale * xa[n], 1.0))
        phi = np.empty(xa.shape[0] + 1)
        phi[:n] = xa[:n]
        phi[n:-1] = self.params.rate_scale * xa[n:]
        phi[-1] = 1.0
        return phi

    def output(self, x: ArrayLike) -> FloatArray:
        """The actor's learned term f(x) + b x + c (3.15, 4.41), dimensionless, unexplored."""
        return self.actor.output(x) + self.linear @ self.features(x)

    def reset(self, x0: ArrayLike, rng: np.random.Generator) -> None:
        """Start a trial (or this module's control) at x0; the noise starts stationary and the
        linear term's exploration is drawn for this option (module doc)."""
        self.critic.reset(x0)
        self._noise.reset(rng)
        if self.params.alpha_l > 0.0:
            self._drawn = self.linear_spread * rng.standard_normal(self.linear.shape)
        self._explored = False
        # chapter 3's actor (no rate, no term) skips the linear term's work on every step
        self._linear_on = self.params.alpha_l > 0.0 or bool(self.linear.any())

    def end_option(self, score: float | None) -> None:
        """The option this module drove since `reset` ended: `score` is what it earned (higher
        is better), None if it was cut (time limit, interruption) and teaches nothing. An option
        driven unexplored (sigma_s = 0, or not `learn_linear`) teaches nothing either."""
        if self._explored and score is not None:
            self._population.append((self._drawn, float(score)))
            if len(self._population) == self.params.linear_population:
                self._linear_step()
        self._explored = False

    def _linear_step(self) -> None:
        """CEM's step from a full generation of scored options (module doc)."""
        p = self.params
        order = sorted(range(len(self._population)), key=lambda i: self._population[i][1], reverse=True)
        elite = np.array([self._population[i][0] for i in order[:p.linear_elite]])
        self._population = []
        k = p.linear_keep
        self.linear += (1.0 - k) * elite.mean(axis=0)
        self.linear_spread = np.maximum(k * self.linear_spread + (1.0 - k) * elite.std(axis=0), p.linear_sigma_min)

    def act(self, x: ArrayLike, rng: np.random.Generator, sigma_s: float,
            learn_linear: bool = True) -> Action:
        """Choose u(t) at x(t) (3.15-3.16); the noise advances by one step dt.

        ``sigma_s`` is the maximal noise size (eq. 3.21, :class:`~.noise.NoiseSchedule`); the
        size used is sigma_s min[1, max[0, V1 - V(x)]] (sec. 3.3.1). ``learn_linear`` False
        drives this option with the linear term unexplored (the caller's per-option choice).
        """
        value = self.critic.value(x)
        sigma = exploration_sigma(sigma_s, self.params.v1, value)
        n = self._noise.step(rng)
        f = self.actor.output(x)
        if self._linear_on:
            self._explored = learn_linear and sigma_s > 0.0 and self.params.alpha_l > 0.0
            self._explore = self._drawn if self._explored else 0.0 * self._drawn
            f = f + (self.linear + self._explore) @ self.features(x)
        u = self.params.u_max * h(f + sigma * n)
        return Action(u=u, f=f, noise=n, sigma=sigma, value=value)

    def update(
        self,
        x: ArrayLike,
        action: Action,
        r: float,
        x_next: ArrayLike,
        terminal_value: float | None = None,
    ) -> float:
        """Learn from the step x(t) --action--> x(t+dt) with reward rate r(t+dt) (D.20-D.24).

        ``terminal_value`` is the terminal reward of eq. 3.20 when x_next is terminal (see the
        module doc). Returns the TD error
        delta(t+dt).
        """
        p = self.params
        b_actor = self.actor.activations(x, copy=False)
        f_net = (action.f - (self.linear + self._explore) @ self.features(x)   # the network's part
                 if self._linear_on else action.f)
        delta = self.critic.update(x, r, x_next, terminal_value)
        exploration = action.sigma * action.noise
        # np.outer's products, without its ravel and reshape
        self.actor.weights[:] += p.alpha_a * delta * (b_actor[:, None] * exploration)
        # an allocated unit takes the network's own output there (see the module doc)
        self.actor.maybe_allocate(x, f_net, error=abs(delta))
        return delta
