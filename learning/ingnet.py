"""Incremental Normalized Gaussian Network (INGnet), thesis Appendix A, eqs. A.1-A.3.

A function approximator ``y(x) = sum_k w_k b_k(x)`` over normalized Gaussian basis functions

    a_k(x) = exp(-|| s_k^T (x - c_k) ||^2)            (A.2)
    b_k(x) = a_k(x) / sum_l a_l(x)                    (A.1)

whose units are allocated on line: a new unit is added at ``x`` when

    |y(x) - y_hat(x)| > e_max  and  max_k a_k(x) < a_min     (A.3)

with ``w_k = y_hat(x)``, ``c_k = x`` and ``s_k = diag(mu_i)``.

Units: the state ``x`` is in SI units (radians, rad/s for the stand-up robot), so ``mu`` is in
inverse state units (1/rad, s/rad). The thesis gives mu in degree units (Appendix A, used in
secs. 3.3 and 3.4); :meth:`INGnetParams.from_thesis_units` converts them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class INGnetParams:
    """Allocation parameters of an INGnet (Appendix A).

    Attributes:
        mu: inverse radius of a new unit per state dimension, in 1/(state unit), e.g. 1/rad.
        e_max: error criterion of A.3, in output units; the thesis uses 0.0.
        a_min: activation threshold of A.3 (dimensionless, 0 < a_min <= 1); the thesis uses 0.4.
        initial_capacity: units preallocated before the first doubling.
    """

    mu: tuple[float, ...]
    e_max: float = 0.0
    a_min: float = 0.4
    initial_capacity: int = 64

    def __post_init__(self) -> None:
        if len(self.mu) == 0 or any(not (m > 0.0 and math.isfinite(m)) for m in self.mu):
            raise ValueError(f"INGnetParams.mu: expected positive finite values, got {self.mu}")
        if not (self.e_max >= 0.0):
            raise ValueError(f"INGnetParams.e_max: expected >= 0, got {self.e_max}")
        if not (0.0 < self.a_min <= 1.0):
            raise ValueError(f"INGnetParams.a_min: expected in (0, 1], got {self.a_min}")
        if self.initial_capacity < 1:
            raise ValueError(
                f"INGnetParams.initial_capacity: expected >= 1, got {self.initial_capacity}"
            )

    @classmethod
    def from_thesis_units(
        cls,
        n_angles: int = 3,
        mu_theta_per_deg: float = 0.035,
        mu_thetadot_s_per_deg: float = 0.0087,
        e_max: float = 0.0,
        a_min: float = 0.4,
    ) -> INGnetParams:
        """Parameters for a state ``(angles [rad], angular velocities [rad/s])``.

        The defaults are the thesis values (Appendix A, secs. 3.3-3.4): mu_theta = 0.035 1/deg,
        mu_thetadot = 0.0087 s/deg, e_max = 0, a_min = 0.4. The product ``s * (x - c)`` must be
        the same number whichever unit x is in, so with x in radians s is multiplied by
        180/pi: mu_theta = 2.005 1/rad, mu_thetadot = 0.4985 s/rad.
        """
        per_rad = 180.0 / math.pi
        mu_angle, mu_rate = mu_theta_per_deg * per_rad, mu_thetadot_s_per_deg * per_rad
        return cls(mu=(mu_angle,) * n_angles + (mu_rate,) * n_angles, e_max=e_max, a_min=a_min)


class INGnet:
    """Normalized Gaussian network with on-line unit allocation (Appendix A).

    Units live in preallocated arrays whose capacity doubles when full, stored dimension-major
    (d, capacity) so that all log-activations come from two matrix-vector products:
    ||s_k * (x - c_k)||^2 = sum_i s_ki^2 x_i^2 - 2 sum_i s_ki^2 c_ki x_i + sum_i s_ki^2 c_ki^2,
    with the last term and s^2, s^2 c cached per unit (about 3x faster than forming x - c_k
    for 2,000 units in 6-D; the rounding error, ~1e-16 of the terms, is irrelevant to A.1).
    ``weights`` is a writable view of the live rows: learners update it in place, and must fetch
    it again after an allocation, since growing the arrays replaces them.
    """

    def __init__(self, params: INGnetParams, n_outputs: int = 1) -> None:
        if n_outputs < 1:
            raise ValueError(f"INGnet n_outputs: expected >= 1, got {n_outputs}")
        self.params = params
        self.n_inputs = len(params.mu)
        self.n_outputs = n_outputs
        self._mu = np.asarray(params.mu, dtype=np.float64)
        capacity = params.initial_capacity
        self._centres = np.zeros((self.n_inputs, capacity))
        self._scales = np.zeros((self.n_inputs, capacity))
        self._s2 = np.zeros((self.n_inputs, capacity))
        self._s2c = np.zeros((self.n_inputs, capacity))
        self._s2c2 = np.zeros((self.n_inputs, capacity))
        self._k0 = np.zeros(capacity)
        self._weights = np.zeros((capacity, n_outputs))
        self._n_units = 0
        self._shape = (self.n_inputs,)
        # views of the live units' s^2 c, s^2 and k0 (A.2's terms), renewed by an allocation
        self._live = (self._s2c2[:, :0], self._s2[:, :0], self._k0[:0])
        # The last (x, units) evaluated, its largest log-activation and its normalized
        # activations: a learning step asks for the same x several times (value, traces,
        # output, A.3), and the basis depends only on x and the units, not on the weights.
        self._memo: tuple[bytes, int, float, FloatArray] | None = None

    @classmethod
    def from_arrays(
        cls, params: INGnetParams, centres: ArrayLike, scales: ArrayLike, weights: ArrayLike
    ) -> INGnet:
        """Rebuild a network from its unit arrays (shapes (K, d), (K, d), (K, n_outputs))."""
        c = np.array(centres, dtype=np.float64, ndmin=2)
        s = np.array(scales, dtype=np.float64, ndmin=2)
        w = np.array(weights, dtype=np.float64, ndmin=2)
        d = len(params.mu)
        if c.shape[1] != d or s.shape != c.shape or w.shape[0] != c.shape[0]:
            raise ValueError(
                f"INGnet.from_arrays: expected centres and scales of shape (K, {d}) and weights "
                f"of shape (K, n_outputs); got {c.shape}, {s.shape}, {w.shape}"
            )
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(w)) and np.all(s > 0.0)):
            raise ValueError("INGnet.from_arrays: expected finite centres/weights, positive scales")
        net = cls(params, n_outputs=w.shape[1])
        for ck, sk, wk in zip(c, s, w):
            net._append(ck, sk, wk)
        return net

    @property
    def n_units(self) -> int:
        return self._n_units

    @property
    def centres(self) -> FloatArray:
        """Copy of the centres c_k, shape (K, d)."""
        return self._centres[:, : self._n_units].T.copy()

    @property
    def scales(self) -> FloatArray:
        """Copy of the inverse radii s_k, shape (K, d)."""
        return self._scales[:, : self._n_units].T.copy()

    @property
    def weights(self) -> FloatArray:
        """Writable view (K, n_outputs) of the live weights w_k."""
        return self._weights[: self._n_units]

    def _basis(self, x: FloatArray) -> tuple[float, FloatArray]:
        """(max_k log a_k(x) of A.2, b_k(x) of A.1 of shape (K,)), for K > 0; the array is
        shared with later calls at the same x, so callers must not write to it."""
        key, k = x.tobytes(), self._n_units
        memo = self._memo
        if memo is not None and memo[1] == k and memo[0] == key:
            return memo[2], memo[3]
        s2c2, s2, k0 = self._live
        # 2 s^2 c is stored doubled: scaling by 2 is exact, so x @ (2 s^2 c) is 2 (x @ s^2 c)
        # bit for bit, one array operation fewer; the rest in place, the same operations
        log_a = x @ s2c2
        log_a -= (x * x) @ s2
        log_a -= k0
        # Subtracting the largest log-activation keeps the ratio A.1 exact where every a_k
        # underflows to 0 (far from all centres), instead of giving 0/0.
        top = log_a.max()
        log_a -= top
        e = np.exp(log_a, out=log_a)
        e /= e.sum()
        self._memo = (key, k, top, e)
        return top, e

    def _check_x(self, x: ArrayLike) -> FloatArray:
        if type(x) is np.ndarray and x.dtype == np.float64 and x.shape == self._shape:
            return x
        xa = np.asarray(x, dtype=np.float64)
        if xa.shape != (self.n_inputs,):
            raise ValueError(f"INGnet input x: expected shape ({self.n_inputs},), got {xa.shape}")
        return xa

    def activations(self, x: ArrayLike, copy: bool = True) -> FloatArray:
        """Normalized activations b_k(x) (A.1), shape (K,); they sum to 1 when K > 0. With
        `copy` False the network's own array, valid until the next call at another x or an
        allocation, which the caller must not write to (a learner's step reads it once)."""
        xa = self._check_x(x)
        if self._n_units == 0:
            return np.zeros(0)
        b = self._basis(xa)[1]
        return b.copy() if copy else b

    def max_activation(self, x: ArrayLike) -> float:
        """max_k a_k(x) of the unnormalized Gaussians (A.2), the quantity A.3 compares to a_min."""
        xa = self._check_x(x)
        if self._n_units == 0:
            return 0.0
        return float(np.exp(min(0.0, self._basis(xa)[0])))

    def output(self, x: ArrayLike) -> FloatArray:
        """y(x) = sum_k w_k b_k(x), shape (n_outputs,); zeros while the network has no unit."""
        xa = self._check_x(x)
        if self._n_units == 0:
            return np.zeros(self.n_outputs)
        return self._basis(xa)[1] @ self._weights[: self._n_units]

    def value0(self, x: FloatArray) -> float:
        """y_0(x), the first output as a float, for a float64 x of shape (n_inputs,) (a
        learner's own state; `output` checks what it is given)."""
        if self._n_units == 0:
            return 0.0
        return float((self._basis(x)[1] @ self._weights[: self._n_units])[0])

    def gradient(self, x: ArrayLike) -> FloatArray:
        """dy/dx, shape (n_outputs, n_inputs), in output units per state unit.

        With g_k = d log a_k / dx = -2 s_k^2 (x - c_k) and g_bar = sum_k b_k g_k, the quotient
        rule on A.1 gives db_k/dx = b_k (g_k - g_bar), hence dy/dx = W^T (b g) - y g_bar^T.
        """
        xa = self._check_x(x)
        k = self._n_units
        if k == 0:
            return np.zeros((self.n_outputs, self.n_inputs))
        b = self._basis(xa)[1]
        g = -2.0 * (self._s2[:, :k] * xa[:, None] - self._s2c[:, :k])
        w = self._weights[:k]
        return ((g * b) @ w).T - np.outer(b @ w, g @ b)

    def maybe_allocate(self, x: ArrayLike, y_hat: ArrayLike, error: float | None = None) -> bool:
        """Allocate a unit at ``x`` if rule A.3 holds; return whether one was allocated.

        The error of A.3 is computed here as max_j |y_j(x) - y_hat_j| (the infinity norm, so a
        vector output allocates when any component is off by more than e_max) rather than taken
        from the caller, so it cannot disagree with ``y_hat``. The new unit gets
        w = y_hat, c = x, s = diag(mu).

        A learner whose error signal is not an output error (the TD error of a critic, say) passes
        it as ``error``; ``y_hat`` is then only the new unit's weight.
        """
        xa = self._check_x(x)
        target = np.asarray(y_hat, dtype=np.float64).reshape(-1)
        if target.shape != (self.n_outputs,) or not all(map(math.isfinite, target.tolist())):
            raise ValueError(
                f"INGnet y_hat: expected {self.n_outputs} finite values, got {np.asarray(y_hat)}"
            )
        if not all(map(math.isfinite, xa.tolist())):
            raise ValueError(f"INGnet input x: expected finite values, got {xa}")
        if self._n_units == 0:
            a_max = 0.0
            if error is None:
                error = float(np.max(np.abs(target)))
        else:
            top, b = self._basis(xa)
            a_max = float(np.exp(min(0.0, top)))
            if error is None:
                error = float(np.max(np.abs(b @ self.weights - target)))
        if not (error > self.params.e_max and a_max < self.params.a_min):
            return False
        self._append(xa, self._mu, target)
        return True

    def _append(self, c: FloatArray, s: FloatArray, w: FloatArray) -> None:
        k = self._n_units
        if k == self._k0.shape[0]:
            self._grow()
        self._centres[:, k], self._scales[:, k], self._weights[k] = c, s, w
        s2 = s * s
        self._s2[:, k], self._s2c[:, k], self._k0[k] = s2, s2 * c, float(s2 @ (c * c))
        self._s2c2[:, k] = 2.0 * self._s2c[:, k]
        self._n_units = k + 1
        self._live = (self._s2c2[:, : k + 1], self._s2[:, : k + 1], self._k0[: k + 1])

    def _grow(self) -> None:
        k = self._n_units
        for name in ("_centres", "_scales", "_s2", "_s2c", "_s2c2"):
            old = getattr(self, name)
            new = np.zeros((old.shape[0], 2 * old.shape[1]))
            new[:, :k] = old[:, :k]
            setattr(self, name, new)
        k0 = np.zeros(2 * k)
        k0[:k] = self._k0[:k]
        self._k0 = k0
        w = np.zeros((2 * k, self.n_outputs))
        w[:k] = self._weights[:k]
        self._weights = w
