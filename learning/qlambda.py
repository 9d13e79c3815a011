"""Upper-level learner (sec. 3.2.2): Q(lambda) over a coarse grid of postures, eqs. 3.1-3.6,
Boltzmann action selection (3.7) with beta = 0.2 M(T) (sec. 3.3.1); its rewards (3.8-3.10) are
learning.rewards'.

State: the posture X = (theta_m, theta1, theta2), rad, discretised to the nearest point of a
grid (sec. 3.3.1: 0 <= theta_m <= 90, -150 <= theta1 <= 0, 0 <= theta2 <= 25 deg, steps
Delta X = (30, 50, 25) deg: 4 x 4 x 2 = 32 points). Postures outside the ranges are clipped
to the grid (docs/DESIGN.md: the settled lying pose has theta_m about 98 deg).

Actions (our reading of sec. 3.2.2, "the actions are defined as transitions to nearby
states", U(T) = X(T-1) + Delta X): an action is the sub-goal posture of a neighbouring grid
point, each coordinate moving by -1, 0 or +1 step, all combined: up to 3^3 - 1 = 26 moves,
without "stay" (it is no sub-goal) and without moves off the grid, so A(X) has 7 to 26
members. The thesis writes X(T-1) where the current state is meant: the sub-goal is chosen
once the previous one is reached, when the discretised posture is that previous sub-goal, so
we take moves from the current grid state X(T).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


class Grid:
    """A regular grid of low-dimensional states and its one-step moves.

    Args:
        lo, hi: the ranges per dimension, SI units (rad); hi - lo must be a whole number of steps.
        step: grid step Delta X per dimension, same units.
    """

    def __init__(self, lo: ArrayLike, hi: ArrayLike, step: ArrayLike) -> None:
        self.lo = np.asarray(lo, dtype=np.float64).reshape(-1)
        self.hi = np.asarray(hi, dtype=np.float64).reshape(-1)
        self.step = np.asarray(step, dtype=np.float64).reshape(-1)
        if not (self.lo.shape == self.hi.shape == self.step.shape) or self.lo.size == 0:
            raise ValueError("Grid: expected lo, hi and step of one equal, non-zero length")
        if not (np.all(self.step > 0.0) and np.all(self.hi >= self.lo)):
            raise ValueError(f"Grid: expected step > 0 and hi >= lo, got {lo}, {hi}, {step}")
        spans = (self.hi - self.lo) / self.step
        if not np.allclose(spans, np.round(spans), rtol=0.0, atol=1e-9):
            raise ValueError(f"Grid: expected (hi - lo) / step to be whole numbers, got {spans}")
        self.shape: tuple[int, ...] = tuple(int(n) + 1 for n in np.round(spans))
        self.n_cells = int(np.prod(self.shape))
        d = self.lo.size
        self.moves = np.array(
            [m for m in itertools.product((-1, 0, 1), repeat=d) if any(m)], dtype=np.int64
        )
        coords = np.array(list(np.ndindex(*self.shape)), dtype=np.int64)  # row i = cell i
        targets = coords[:, None, :] + self.moves[None, :, :]
        limits = np.array(self.shape)
        self.valid: BoolArray = np.all((targets >= 0) & (targets < limits), axis=2)
        clipped = tuple(np.clip(targets, 0, limits - 1).T)
        self._next = np.where(self.valid, np.ravel_multi_index(clipped, self.shape).T, -1)

    @classmethod
    def from_degrees(cls, lo_deg: ArrayLike, hi_deg: ArrayLike, step_deg: ArrayLike) -> Grid:
        return cls(np.radians(lo_deg), np.radians(hi_deg), np.radians(step_deg))

    @classmethod
    def thesis_standup(cls) -> Grid:
        """The grid of sec. 3.3.1 over (theta_m, theta1, theta2)."""
        return cls.from_degrees((0.0, -150.0, 0.0), (90.0, 0.0, 25.0), (30.0, 50.0, 25.0))

    @property
    def n_actions(self) -> int:
        return int(self.moves.shape[0])

    def cell(self, x: ArrayLike) -> int:
        """Index of the grid point nearest to x (clipped into the ranges); ties round up."""
        xa = np.asarray(x, dtype=np.float64)
        if xa.shape != self.lo.shape or not np.isfinite(xa).all():
            raise ValueError(f"Grid.cell: expected {self.lo.size} finite values, got {x}")
        idx = np.floor((xa - self.lo) / self.step + 0.5).astype(np.int64)
        idx = np.clip(idx, 0, np.array(self.shape) - 1)
        return int(np.ravel_multi_index(tuple(idx), self.shape))

    def point(self, cell: int) -> FloatArray:
        """The state of grid point ``cell``, SI units."""
        return self.lo + self.step * np.array(np.unravel_index(cell, self.shape), dtype=np.float64)

    def next_cell(self, cell: int, action: int) -> int:
        """The grid point U = X + move reached by ``action`` from ``cell``."""
        if not self.valid[cell, action]:
            raise ValueError(f"Grid.next_cell: action {action} leaves the grid from cell {cell}")
        return int(self._next[cell, action])


@dataclass(frozen=True)
class QLambdaParams:
    """Parameters of the upper level; defaults from sec. 3.2.2 and 3.3.1.

    Attributes:
        gamma: discount per upper-level step (0.5). lam: trace decay lambda (0.9).
        alpha: learning rate alpha_Q (0.1). beta_per_trial: beta = beta_per_trial M(T) (0.2).
    """

    gamma: float = 0.5
    lam: float = 0.9
    alpha: float = 0.1
    beta_per_trial: float = 0.2

    def __post_init__(self) -> None:
        if not (0.0 <= self.gamma <= 1.0 and 0.0 <= self.lam <= 1.0):
            raise ValueError(
                f"QLambdaParams: expected gamma, lam in [0, 1], got {self.gamma}, {self.lam}"
            )
        if not (self.alpha > 0.0 and self.beta_per_trial >= 0.0):
            raise ValueError("QLambdaParams: expected alpha > 0 and beta_per_trial >= 0")


class QLambda:
    """Tabular Q(lambda) exactly as eqs. 3.1-3.6 (Peng's form, ref. [28]).

    For a transition X(T) --U(T)--> X(T+1) with reward R(T), using Q_T throughout:

        delta  = R + gamma V(X(T+1)) - V(X(T)),  V(X) = max_{U in A(X)} Q(X, U)   (3.1)
        e      <- gamma lambda e           for all pairs                          (3.2)
        Q      <- Q + alpha e delta        for all pairs                          (3.3)
        delta' = R + gamma V(X(T+1)) - Q_T(X(T), U(T))                            (3.4)
        Q(X(T), U(T)) <- Q(X(T), U(T)) + alpha delta'                             (3.5)
        e(X(T), U(T)) <- e(X(T), U(T)) + 1                                        (3.6)

    A terminal X(T+1) (the trial ended: fall, time limit or success) has V = 0. Traces are
    cleared at the start of each trial (:meth:`start_trial`), since a trial's credit should not
    leak into the next; the thesis does not say.

    Args:
        valid: (n_states, n_actions) mask of A(X), e.g. :attr:`Grid.valid`.
    """

    def __init__(self, params: QLambdaParams, valid: ArrayLike) -> None:
        self.params = params
        self.valid = np.array(valid, dtype=bool)
        if self.valid.ndim != 2 or not np.all(self.valid.any(axis=1)):
            raise ValueError("QLambda valid: expected a 2-D mask with an action in every state")
        self.q = np.zeros(self.valid.shape)
        self.e = np.zeros(self.valid.shape)

    def value(self, state: int) -> float:
        """V(X) = max over A(X) of Q(X, U) (after eq. 3.3)."""
        return float(self.q[state][self.valid[state]].max())

    def start_trial(self) -> None:
        self.e[:] = 0.0

    def probabilities(self, state: int, beta: float, allowed: BoolArray | None = None) -> FloatArray:
        """Boltzmann distribution of eq. 3.7 over A(X) (narrowed to ``allowed`` if given);
        zero outside it."""
        ok = self.valid[state] if allowed is None else self.valid[state] & allowed
        if not ok.any():
            raise ValueError(f"QLambda.probabilities: no allowed action in state {state}")
        logits = np.where(ok, beta * self.q[state], -np.inf)
        p = np.exp(logits - logits.max())  # shifted so large beta Q cannot overflow
        return p / p.sum()

    def select(self, state: int, beta: float, rng: np.random.Generator,
               allowed: BoolArray | None = None) -> int:
        """Draw U(T) from eq. 3.7."""
        return int(rng.choice(self.valid.shape[1], p=self.probabilities(state, beta, allowed)))

    def update(self, state: int, action: int, reward: float, next_state: int | None,
               discount: float | None = None) -> float:
        """Apply eqs. 3.1-3.6 to one transition; ``next_state=None`` if it is terminal.

        ``discount`` replaces gamma for this transition: the SMDP rule of sec. 4.4 (4.35)
        discounts the next value by e^{-(t_T - t)/tau} over the option's duration, so each
        transition has its own. With lam = 0 this is eq. 4.35 exactly.

        Returns delta' of eq. 3.4.
        """
        if not self.valid[state, action]:
            raise ValueError(f"QLambda.update: action {action} is not in A(X) of state {state}")
        p = self.params
        gamma = p.gamma if discount is None else discount
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"QLambda.update: expected a discount in [0, 1], got {gamma}")
        target = reward + (0.0 if next_state is None else gamma * self.value(next_state))
        delta = target - self.value(state)
        delta_prime = target - self.q[state, action]
        self.e *= gamma * p.lam
        self.q += p.alpha * delta * self.e
        self.q[state, action] += p.alpha * delta_prime
        self.e[state, action] += 1.0
        return float(delta_prime)


class TrialDepthCounter:
    """M(T), the number of past trials lasting no fewer than T upper-level steps (sec. 3.3.1),
    and the exploration parameter beta = beta_per_trial M(T) of eq. 3.7.

    Steps are counted from T = 1 for a trial's first sub-goal choice; a trial's length is its
    number of sub-goal choices. So beta rises, and exploration falls, first for the early
    sub-goals, and a depth no trial has reached yet is explored uniformly (M = 0).
    """

    def __init__(self, beta_per_trial: float = 0.2) -> None:
        self.beta_per_trial = beta_per_trial
        self._trials_by_length = np.zeros(8, dtype=np.int64)

    def record_trial(self, n_steps: int) -> None:
        if n_steps < 0:
            raise ValueError(
                f"TrialDepthCounter.record_trial: expected n_steps >= 0, got {n_steps}"
            )
        if n_steps >= self._trials_by_length.size:
            grown = np.zeros(2 * (n_steps + 1), dtype=np.int64)
            grown[: self._trials_by_length.size] = self._trials_by_length
            self._trials_by_length = grown
        self._trials_by_length[n_steps] += 1

    def m(self, t: int) -> int:
        """M(T) for step T >= 1."""
        if t < 1:
            raise ValueError(f"TrialDepthCounter.m: expected T >= 1, got {t}")
        return int(self._trials_by_length[t:].sum())

    def beta(self, t: int) -> float:
        return self.beta_per_trial * self.m(t)
