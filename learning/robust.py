"""Robust reinforcement learning in the linear-quadratic case (ch. 5, sec. 5.3.4 and 5.4.1).

A control agent u and a disturbing agent w play a differential game on

    x' = A x + B1 w + B2 u,     q(x, u, w) = -x'Qx - u'Ru + gamma^2 w'w     (eq. 5.34)

with the labels of the robust-RL paper (NIPS 2000): B1 carries the disturbance, B2 the control;
the thesis's line above (5.35) swaps them, and (5.35) itself uses these (docs/DESIGN.md, "Known
slips"). The value V = int e^{-(s-t)/tau} q ds is maximised by u and minimised by w; it is
V = -x'Px with P the solution of the Riccati equation

    A'P + PA + P (B1 B1' / gamma^2 - B2 R^-1 B2') P + Q = P / tau          (eq. 5.35)

and the saddle point of the HJI equation (5.14) is, with V_x = -2 x'P,

    u = -R^-1 B2' P x,    w = gamma^-2 B1' P x                            (eq. 5.36, 5.37)

(the thesis prints both with the opposite signs; these are the maximiser and the minimiser of
5.16 for this V; for the pendulum they stabilise the closed loop, which a test checks).

Two learners, both on-line and from observed transitions only for the value:
- `ValueGradientRRL` (sec. 5.3.2, 5.3.3): V = -p'x~ with x~ = (x1^2, 2 x1 x2, x2^2) (eq. 5.40),
  p fitted by recursive least squares to the TD error (5.15); u and w are the value-gradient
  policies (5.32, 5.33), which for this V are 5.36 and 5.37 with the current P.
- `ActorDisturberCritic` (sec. 5.3.1): the same critic; a linear actor u = v^u x + n_u and a
  linear disturber w = v^w x + n_w, with n low-pass filtered Gaussian exploration (sec. 3.2.3),
  updated by eq. 5.20 and 5.21.

The TD error in discrete time (step dt, u and w held over the step) is a midpoint rule of 5.15:
delta = q(x_mid) + (V(x') - V(x)) / dt - V(x_mid) / tau, with x_mid the step's mid-point and
q evaluated there too (`run_trials`), which makes the bias of the fitted P second order in dt.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from standup.learning.noise import LowPassNoise

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class LinearQuadratic:
    """The game of eq. 5.34: dynamics matrices, the costs, the robustness criterion gamma and
    the evaluation time constant tau (s)."""

    A: FloatArray
    B1: FloatArray          # n x l, disturbance gain
    B2: FloatArray          # n x m, control gain
    Q: FloatArray
    R: FloatArray
    gamma: float
    tau: float

    def __post_init__(self) -> None:
        n = self.A.shape[0]
        if self.A.shape != (n, n) or self.Q.shape != (n, n) or self.B1.shape[0] != n or self.B2.shape[0] != n:
            raise ValueError("LinearQuadratic: A, Q must be n x n and B1, B2 have n rows")
        if self.R.shape != (self.B2.shape[1],) * 2:
            raise ValueError("LinearQuadratic: R must be m x m for B2 n x m")
        if not (self.gamma > 0.0 and self.tau > 0.0):
            raise ValueError(f"LinearQuadratic: gamma and tau must be > 0, got {self.gamma}, {self.tau}")

    def reward(self, x: FloatArray, u: FloatArray, w: FloatArray) -> float:
        """q of eq. 5.34 (per second)."""
        return float(-x @ self.Q @ x - u @ self.R @ u + self.gamma ** 2 * (w @ w))


def linear_pendulum(gamma: float = 2.0, tau: float = 1.0, m: float = 1.0, l: float = 1.0,
                    mu: float = 0.01, g: float = 9.8) -> LinearQuadratic:
    """The pendulum of sec. 5.4 linearised at the upright (eq. 5.38), gamma = 2.0 (sec. 5.4.1).
    The thesis does not state tau here; 1 s is the swing-up's of its reference [10] (Doya 2000;
    tests/learning/test_pendulum.py learns with it). x = (theta (rad), theta' (rad/s)). The
    control is a torque (N m) and enters through 1 / (m l^2), as the pendulum's equation of
    sec. 5.4 has it; the disturbance is an acceleration (rad/s^2) with gain 1. Eq. 5.38 and 5.41
    put 1 / (m l^2) on opposite inputs; with m = l = 1, the thesis's case, the two columns are
    the same."""
    A = np.array([[0.0, 1.0], [g / l, -mu / (m * l * l)]])
    return LinearQuadratic(A=A, B1=np.array([[0.0], [1.0]]), B2=np.array([[0.0], [1.0 / (m * l * l)]]),
                           Q=np.diag([1.0, 0.0]), R=np.eye(1), gamma=gamma, tau=tau)


def riccati(lq: LinearQuadratic) -> FloatArray:
    """P of eq. 5.35, the stabilising solution: from the stable invariant subspace of the
    Hamiltonian of A~ = A - I / (2 tau) (which turns 5.35 into a standard algebraic Riccati
    equation A~'P + PA~ - P G P + Q = 0, G = B2 R^-1 B2' - B1 B1' / gamma^2). Raises
    ValueError when gamma is too small for a saddle point to exist: then no solution of 5.35
    is both stabilising and positive semi-definite (with Q >= 0 and R > 0 the game's value
    V = -x'Px cannot be positive), or the Hamiltonian has eigenvalues on the axis."""
    n = lq.A.shape[0]
    At = lq.A - np.eye(n) / (2.0 * lq.tau)
    G = lq.B2 @ np.linalg.solve(lq.R, lq.B2.T) - lq.B1 @ lq.B1.T / lq.gamma ** 2
    H = np.block([[At, -G], [-lq.Q, -At.T]])
    vals, vecs = np.linalg.eig(H)
    stable = vecs[:, vals.real < 0.0]
    if stable.shape[1] != n or np.any(np.abs(vals.real) < 1e-12):
        raise ValueError(f"riccati: no stabilising solution for gamma = {lq.gamma} (below the H-infinity bound?)")
    U1, U2 = stable[:n], stable[n:]
    P = np.real(U2 @ np.linalg.inv(U1))
    P = 0.5 * (P + P.T)
    if np.max(np.abs(riccati_residual(lq, P))) > 1e-8 * max(1.0, np.max(np.abs(P))):
        raise ValueError(f"riccati: no stabilising solution for gamma = {lq.gamma}")
    if np.min(np.linalg.eigvalsh(P)) < -1e-9 * max(1.0, np.max(np.abs(P))):
        raise ValueError(f"riccati: no saddle point for gamma = {lq.gamma} (below the H-infinity bound): "
                         "the stabilising solution is indefinite")
    return P


def riccati_residual(lq: LinearQuadratic, P: FloatArray) -> FloatArray:
    """Left minus right side of eq. 5.35."""
    M = lq.B1 @ lq.B1.T / lq.gamma ** 2 - lq.B2 @ np.linalg.solve(lq.R, lq.B2.T)
    return lq.A.T @ P + P @ lq.A + P @ M @ P + lq.Q - P / lq.tau


def saddle_gains(lq: LinearQuadratic, P: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(K_u, K_w) with u = K_u x, w = K_w x: eq. 5.36 and 5.37 for V = -x'Px."""
    return -np.linalg.solve(lq.R, lq.B2.T @ P), lq.B1.T @ P / lq.gamma ** 2


class LinearPlant:
    """x' = A x + B1 w + B2 u stepped by one classical Runge-Kutta step with u and w held,
    written as x(t + dt) = M x + N1 w + N2 u (exact to O(dt^5))."""

    def __init__(self, lq: LinearQuadratic, dt: float) -> None:
        n = lq.A.shape[0]
        h, A, I = dt, lq.A, np.eye(n)
        A2 = A @ A
        self.M = I + h * A + h ** 2 / 2 * A2 + h ** 3 / 6 * A2 @ A + h ** 4 / 24 * A2 @ A2
        S = h * I + h ** 2 / 2 * A + h ** 3 / 6 * A2 + h ** 4 / 24 * A2 @ A
        self.N1, self.N2 = S @ lq.B1, S @ lq.B2

    def step(self, x: FloatArray, u: FloatArray, w: FloatArray) -> FloatArray:
        return self.M @ x + self.N1 @ w + self.N2 @ u


def quadratic_features(x: FloatArray) -> FloatArray:
    """x~ of sec. 5.4.1 for any n: x_i x_j over i <= j, doubled off the diagonal, so that
    x'Px = p . x~ with p the upper triangle of P (row by row)."""
    n = x.shape[0]
    i, j = np.triu_indices(n)
    return np.where(i == j, 1.0, 2.0) * x[i] * x[j]


def p_matrix(p: FloatArray, n: int) -> FloatArray:
    """The symmetric P whose upper triangle (row by row) is p."""
    P = np.zeros((n, n))
    P[np.triu_indices(n)] = p
    return P + np.triu(P, 1).T


class QuadraticCritic:
    """V(x) = -p . x~(x) + c fitted on-line by recursive least squares to the TD error
    (eq. 5.15) over transitions (x, q, x'): delta = q - p . phi - c / tau with
    phi = (x~(x') - x~(x)) / dt - x~(x_mid) / tau; q per second, tau and dt in s. `bias`: fit
    c too (exploration noise makes the value of a noisy policy lower by a constant). `forget`
    (< 1, per step) lets the fit follow a policy that changes as it learns. P0 is the start,
    `p0_var` the prior variance of each parameter (large: little trust in P0)."""

    def __init__(self, n: int, tau: float, dt: float, P0: FloatArray, forget: float = 0.999,
                 p0_var: float = 1e3, bias: bool = False) -> None:
        self.n, self.tau, self.dt, self.forget, self.bias = n, tau, dt, forget, bias
        k = n * (n + 1) // 2 + (1 if bias else 0)
        self.theta = np.zeros(k)
        self.theta[: n * (n + 1) // 2] = np.asarray(P0)[np.triu_indices(n)]
        self.p0_var = p0_var
        self.S = np.eye(k) * p0_var             # the RLS inverse-correlation matrix

    def restart(self) -> None:
        """Forget the data, keep the estimate: the next fit starts from it."""
        self.S = np.eye(self.theta.shape[0]) * self.p0_var

    @property
    def P(self) -> FloatArray:
        return p_matrix(self.theta[: self.n * (self.n + 1) // 2], self.n)

    def update(self, x: FloatArray, q: float, x_next: FloatArray) -> float:
        """One RLS step; returns the TD error before it."""
        f0, f1, fm = quadratic_features(x), quadratic_features(x_next), quadratic_features(0.5 * (x + x_next))
        phi = (f1 - f0) / self.dt - fm / self.tau
        if self.bias:
            phi = np.append(phi, 1.0 / self.tau)
        delta = q - phi @ self.theta
        Sphi = self.S @ phi
        gain = Sphi / (self.forget + phi @ Sphi)
        self.theta += gain * delta
        # symmetric, or round-off makes S indefinite in time (the actor-disturber-critic's
        # gains then diverged after about 300 s)
        self.S = (self.S - np.outer(gain, Sphi)) / self.forget
        self.S = 0.5 * (self.S + self.S.T)
        return float(delta)


class ValueGradientRRL:
    """Robust policy by value gradient (sec. 5.3.2-5.3.4): the critic's P gives the control
    and the disturbance of eq. 5.36, 5.37 (the model's input gains B1, B2 are known, as 5.32
    and 5.33 assume). Starts from P0, whose policy must stabilise the plant (sec. 5.4.1: "a
    pre-designed stabilizing controller as the initial setting").

    The policy follows the critic at the end of each trial (`end_trial`), and the critic then
    starts a fresh least-squares fit (its estimate kept as the start): each trial evaluates
    one fixed policy, a policy iteration of both players. Why not every step: a policy that
    follows an RLS fit after a handful of samples destabilised the loop (measured: from P0
    below, p22 went negative within 5 s and P settled far from 5.35's solution)."""

    def __init__(self, lq: LinearQuadratic, dt: float, P0: FloatArray) -> None:
        self.lq = lq
        self.critic = QuadraticCritic(lq.A.shape[0], lq.tau, dt, P0, forget=1.0)
        self.gains = saddle_gains(lq, np.asarray(P0, dtype=float))   # (K_u, K_w) of the policy in use

    def act(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        Ku, Kw = self.gains
        return Ku @ x, Kw @ x

    def learn(self, x: FloatArray, q: float, x_next: FloatArray) -> float:
        return self.critic.update(x, q, x_next)

    def end_trial(self) -> None:
        self.gains = saddle_gains(self.lq, self.critic.P)
        self.critic.restart()


class ActorDisturberCritic:
    """Sec. 5.3.1 with linear function approximators (sec. 5.4.1): u = v^u x + sigma_u n_u,
    w = v^w x + sigma_w n_w, n low-pass filtered unit Gaussian noise (tau_n), and

        dv^u/dt = eta_u delta n_u x,     dv^w/dt = -eta_w delta n_w x      (eq. 5.20, 5.21)

    (the noise terms n of 5.20, 5.21 are the exploration actually added, sigma n). The critic
    is the quadratic one with a constant, fitted by RLS. The actor's and disturber's gains
    start at `Ku0`, `Kw0` (a stabilising pair), the critic at P0."""

    def __init__(self, lq: LinearQuadratic, dt: float, P0: FloatArray, Ku0: FloatArray, Kw0: FloatArray,
                 rng: np.random.Generator, eta_u: float = 0.5, eta_w: float = 0.5, sigma_u: float = 0.5,
                 sigma_w: float = 0.5, tau_n: float = 0.1, forget: float = 0.999) -> None:
        self.lq, self.dt = lq, dt
        self.critic = QuadraticCritic(lq.A.shape[0], lq.tau, dt, P0, forget=forget, bias=True)
        self.Ku, self.Kw = np.array(Ku0, dtype=float), np.array(Kw0, dtype=float)
        self.eta_u, self.eta_w, self.sigma_u, self.sigma_w = eta_u, eta_w, sigma_u, sigma_w
        self.noise_u = LowPassNoise(lq.B2.shape[1], tau_n, dt)
        self.noise_w = LowPassNoise(lq.B1.shape[1], tau_n, dt)
        self.rng = rng
        self._nu = np.zeros(lq.B2.shape[1])
        self._nw = np.zeros(lq.B1.shape[1])

    def act(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        self._nu = self.sigma_u * self.noise_u.step(self.rng)
        self._nw = self.sigma_w * self.noise_w.step(self.rng)
        return self.Ku @ x + self._nu, self.Kw @ x + self._nw

    def learn(self, x: FloatArray, q: float, x_next: FloatArray) -> float:
        delta = self.critic.update(x, q, x_next)
        self.Ku += self.eta_u * delta * np.outer(self._nu, x) * self.dt
        self.Kw -= self.eta_w * delta * np.outer(self._nw, x) * self.dt
        return delta


def run_trials(agent: ValueGradientRRL | ActorDisturberCritic, lq: LinearQuadratic, rng: np.random.Generator,
               trials: int, trial_time: float = 2.0, dt: float = 0.01, x0_half_width: float = 1.0,
               record_every: int = 10) -> dict[str, FloatArray]:
    """Trials from random states uniform in [-x0_half_width, x0_half_width]^n, each
    `trial_time` s; the agent acts and learns every dt (s), with q at the step's mid-point.
    Returns the time course (simulated s) of the critic's P (upper triangle) and of the gains
    in use (K_u, K_w flattened), every `record_every` steps."""
    plant = LinearPlant(lq, dt)
    steps = int(round(trial_time / dt))
    t, ps, kus, kws = [], [], [], []
    k = 0
    n = lq.A.shape[0]
    for _ in range(trials):
        x = rng.uniform(-x0_half_width, x0_half_width, n)
        for _ in range(steps):
            u, w = agent.act(x)
            x_next = plant.step(x, u, w)
            agent.learn(x, lq.reward(0.5 * (x + x_next), u, w), x_next)
            x = x_next
            k += 1
            if k % record_every == 0:
                t.append(k * dt)
                ps.append(agent.critic.P[np.triu_indices(n)])
                Ku, Kw = gains_in_use(agent)
                kus.append(Ku.ravel().copy())
                kws.append(Kw.ravel().copy())
        if hasattr(agent, "end_trial"):
            agent.end_trial()
    return {"t": np.array(t), "p": np.array(ps), "Ku": np.array(kus), "Kw": np.array(kws)}


def gains_in_use(agent: ValueGradientRRL | ActorDisturberCritic) -> tuple[FloatArray, FloatArray]:
    """(K_u, K_w) the agent acts with now (without its exploration noise)."""
    if isinstance(agent, ActorDisturberCritic):
        return agent.Ku, agent.Kw
    return agent.gains
