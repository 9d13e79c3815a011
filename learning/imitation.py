"""Imitation from via-points (sec. 4.9): a teacher's stand-up in joint space becomes prior
knowledge of the upper level.

The thesis's four steps, and ours:

1. A target trajectory from the teacher's motion: a `Teacher`, sampled in time, with the pitch
   and joint angles (theta0, theta1, theta2), the centre-of-mass angle theta_m (the upper level's
   first coordinate) and the head's height (the reward model's input). Stored as a CSV file in
   degrees and metres (`save_teacher` / `load_teacher`); made from the PD servo's own stand-up,
   or from a recorded trial (bench/imitation.py).
2. Via-points by the minimum-jerk criterion (Wada and Kawato's extraction): start with the
   trajectory's two ends as via-points, fit the minimum-jerk trajectory through them, add the
   teacher's sample of largest error as a via-point, and again, until the fit is within
   `tolerance_deg` everywhere (`via_points`). The minimum-jerk fit (`minimum_jerk`) minimises the
   integral of the squared third derivative through the via-points at the teacher's times, at
   rest at both ends (Flash and Hogan's boundary conditions), discretised at the teacher's
   step: a quadratic program solved exactly by its KKT system.
3. Action values at the via-points from the reward model: the discounted return the teacher
   earns from each via-point on, with the upper level's reward r = 3.0 y/h (4.40) and time
   constant tau_u (4.19), plus the value of standing on (3.0 tau_u) if the teacher ends upright
   (`via_point_values`).
4. Sub-goals near the via-points get those values as initial action values (`seed_q`): each
   via-point's grid cell X_k, and the move from it toward the next via-point's cell, gets
   Q(X_k, U) = V(t_k); where two via-points' cells are not neighbours, the cells of the grid's
   straight walk between them get the value of the teacher's nearest sample.

Or, on our robot where the via-points sit 11-23 deg from the grid's postures, the via-points
as the sub-goals themselves (`route`, HRLParams.route_deg).

Pure numpy, no I/O except the teacher's file.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from standup.learning.qlambda import Grid

FloatArray = NDArray[np.float64]
D = math.pi / 180.0
COLUMNS = ("t_s", "theta0_deg", "theta1_deg", "theta2_deg", "theta_m_deg", "head_height_m")


class TeacherError(ValueError):
    """A teacher trajectory that cannot be used; the message says which file or field and why."""


@dataclass(frozen=True)
class Teacher:
    """A teacher's motion sampled at a constant step.

    Attributes:
        t: sample times, s, from 0, equally spaced (n,).
        angles: (theta0, theta1, theta2) per sample, rad (n, 3).
        theta_m: centre-of-mass angle per sample, rad (n,).
        head_height: m above the floor per sample (n,).
        stood: whether the motion ends standing (it is a stand-up).
    """

    t: FloatArray
    angles: FloatArray
    theta_m: FloatArray
    head_height: FloatArray
    stood: bool = True

    def __post_init__(self) -> None:
        n = self.t.shape[0]
        if n < 6:
            raise TeacherError(f"teacher: expected at least 6 samples, got {n}")
        if self.angles.shape != (n, 3) or self.theta_m.shape != (n,) or self.head_height.shape != (n,):
            raise TeacherError("teacher: angles must be (n, 3) and theta_m, head_height (n,) for n times")
        for name, a in (("t", self.t), ("angles", self.angles), ("theta_m", self.theta_m),
                        ("head_height", self.head_height)):
            if not np.isfinite(a).all():
                raise TeacherError(f"teacher: {name} has a value that is not finite")
        steps = np.diff(self.t)
        if steps.min() <= 0.0 or not np.allclose(steps, steps[0], rtol=1e-6, atol=1e-9):
            raise TeacherError("teacher: expected equally spaced, increasing times")

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0])

    def posture(self, i: int) -> FloatArray:
        """The upper level's X = (theta_m, theta1, theta2) at sample i, rad."""
        return np.array((self.theta_m[i], self.angles[i, 1], self.angles[i, 2]))


def save_teacher(path: str | Path, teacher: Teacher) -> None:
    """Write a teacher as CSV: a `# stood: true|false` line, a header, one row per sample."""
    rows = np.column_stack((teacher.t, np.degrees(teacher.angles), np.degrees(teacher.theta_m),
                            teacher.head_height))
    with open(path, "w", newline="") as f:
        f.write(f"# stood: {'true' if teacher.stood else 'false'}\n")
        w = csv.writer(f)
        w.writerow(COLUMNS)
        w.writerows([[f"{v:.6f}" for v in r] for r in rows])


def load_teacher(path: str | Path) -> Teacher:
    """Read a teacher written by `save_teacher`; TeacherError names the file and the problem."""
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise TeacherError(f"{path}: cannot read ({e})") from None
    if not lines or not lines[0].startswith("# stood:"):
        raise TeacherError(f"{path}: expected a first line '# stood: true|false'")
    stood_text = lines[0].split(":", 1)[1].strip()
    if stood_text not in ("true", "false"):
        raise TeacherError(f"{path}: stood: expected true or false, got {stood_text!r}")
    reader = csv.reader(lines[1:])
    header = next(reader, None)
    if header is None or tuple(header) != COLUMNS:
        raise TeacherError(f"{path}: expected the columns {','.join(COLUMNS)}, got {header}")
    try:
        data = np.array([[float(v) for v in row] for row in reader if row], dtype=np.float64)
    except ValueError as e:
        raise TeacherError(f"{path}: a value is not a number ({e})") from None
    if data.ndim != 2 or data.shape[1] != len(COLUMNS):
        raise TeacherError(f"{path}: expected {len(COLUMNS)} values in every row")
    try:
        return Teacher(data[:, 0], np.radians(data[:, 1:4]), np.radians(data[:, 4]), data[:, 5],
                       stood=stood_text == "true")
    except TeacherError as e:
        raise TeacherError(f"{path}: {e}") from None


def minimum_jerk(n: int, via: dict[int, FloatArray]) -> FloatArray:
    """The minimum-jerk trajectory on n equally spaced samples through `via` (sample index -> point,
    (d,)), at rest at both ends: min sum_i |x'''_i|^2 dt with x'''_i the third difference / dt^3,
    subject to x at the via samples and x_0 = x_1 = x_2, x_{n-3} = x_{n-2} = x_{n-1} (zero
    velocity and acceleration at the ends). Samples 0 and n - 1 must be via-points. Returns (n, d)."""
    if 0 not in via or n - 1 not in via:
        raise ValueError("minimum_jerk: the first and last samples must be via-points")
    d3 = np.zeros((n - 3, n))
    for i in range(n - 3):
        d3[i, i:i + 4] = (-1.0, 3.0, -3.0, 1.0)
    # the constant factor dt^-5 of the integral does not move the minimiser; left out, the KKT
    # system stays well conditioned
    hess = 2.0 * (d3.T @ d3)
    # constraints: via-points, and rest at the ends as equal neighbouring samples
    idx = sorted(via)
    rows: list[FloatArray] = []
    rhs: list[FloatArray] = []
    for i in idx:
        r = np.zeros(n)
        r[i] = 1.0
        rows.append(r)
        rhs.append(np.asarray(via[i], dtype=np.float64))
    for a, b in ((1, 0), (2, 0), (n - 2, n - 1), (n - 3, n - 1)):
        if a in via:          # a via-point there already fixes it
            continue
        r = np.zeros(n)
        r[a], r[b] = 1.0, -1.0
        rows.append(r)
        rhs.append(np.zeros_like(rhs[0]))
    c = np.array(rows)
    kkt = np.block([[hess, c.T], [c, np.zeros((len(rows), len(rows)))]])
    b = np.vstack([np.zeros((n, rhs[0].shape[0])), np.array(rhs)])
    return np.linalg.solve(kkt, b)[:n]


def via_points(teacher: Teacher, tolerance_deg: float = 5.0, max_points: int = 20) -> list[int]:
    """Sample indices of the via-points of `teacher` (Wada and Kawato): the two ends, then the
    sample of largest error to the minimum-jerk fit in (theta0, theta1, theta2), until every
    sample is within `tolerance_deg` (Euclidean) or `max_points` via-points are taken."""
    if not tolerance_deg > 0.0:
        raise ValueError(f"via_points: expected tolerance_deg > 0, got {tolerance_deg}")
    x = teacher.angles
    n = x.shape[0]
    chosen = {0: x[0], n - 1: x[-1]}
    while True:
        fit = minimum_jerk(n, chosen)
        err = np.linalg.norm(fit - x, axis=1)
        worst = int(err.argmax())
        if err[worst] <= tolerance_deg * D or len(chosen) >= max_points or worst in chosen:
            return sorted(chosen)
        chosen[worst] = x[worst]


def route(teacher: Teacher, n_points: int = 1) -> tuple[tuple[float, ...], ...]:
    """Via-points as the sub-goals themselves (HRLParams.route_deg), deg: the first `n_points`
    via-points extracted (the most informative: the first is the teacher's sample farthest from
    the straight minimum-jerk motion between its ends) in the teacher's order, then upright."""
    if n_points < 1:
        raise ValueError(f"route: expected n_points >= 1, got {n_points}")
    points = via_points(teacher, tolerance_deg=1e-6, max_points=n_points + 2)[1:-1]
    postures = [tuple(round(math.degrees(float(v)), 1) for v in teacher.posture(i)) for i in points]
    return (*postures, (0.0, 0.0, 0.0))


def via_point_values(teacher: Teacher, points: list[int], upper_tau: float, height_reward: float = 3.0, *,
                     total_length: float) -> FloatArray:
    """V(t_k) at each via-point: int_{t_k}^{T} e^{-(s - t_k)/tau_u} r(s) ds with r = 3.0 y/h
    (4.19, 4.40), plus e^{-(T - t_k)/tau_u} 3.0 tau_u if the teacher ends standing. total_length:
    h of 4.40, the robot's L (m)."""
    r = height_reward * teacher.head_height / total_length
    t, dt = teacher.t, teacher.dt
    out = []
    for k in points:
        w = np.exp(-(t[k:] - t[k]) / upper_tau)
        v = float(np.sum(w[:-1] * r[k:-1]) * dt)
        if teacher.stood:
            v += math.exp(-(t[-1] - t[k]) / upper_tau) * height_reward * upper_tau
        out.append(v)
    return np.array(out)


def _walk(grid: Grid, a: int, b: int) -> list[int]:
    """The grid's cells from a to b, one move at a time (each coordinate a step toward b)."""
    shape = grid.shape
    ca, cb = np.array(np.unravel_index(a, shape)), np.array(np.unravel_index(b, shape))
    cells = [a]
    while not np.array_equal(ca, cb):
        ca = ca + np.sign(cb - ca)
        cells.append(int(np.ravel_multi_index(tuple(ca), shape)))
    return cells


def seed_q(q: FloatArray, grid: Grid, teacher: Teacher, points: list[int], values: FloatArray) -> list[tuple[int, int]]:
    """Set the initial action values (step 4 of the module doc) in `q` (n_cells, n_actions), in
    place; returns the (cell, action) pairs set, in the teacher's order."""
    cells = [grid.cell(teacher.posture(i)) for i in points]
    chain: list[tuple[int, float]] = []          # (cell, value) along the teacher's route
    for k in range(len(points) - 1):
        walk = _walk(grid, cells[k], cells[k + 1])
        for c in walk[:-1]:
            if c == cells[k]:
                v = values[k]
            else:   # the teacher's sample nearest to this grid point, between the two via-points
                seg = range(points[k], points[k + 1] + 1)
                near = min(seg, key=lambda i: float(np.linalg.norm(teacher.posture(i) - grid.point(c))))
                v = values[k] + (values[k + 1] - values[k]) * (near - points[k]) / max(1, points[k + 1] - points[k])
            if not chain or chain[-1][0] != c:
                chain.append((c, float(v)))
    chain.append((cells[-1], float(values[-1])))
    pairs = []
    for (c, v), (c_next, _) in zip(chain, chain[1:]):
        move = np.array(np.unravel_index(c_next, grid.shape)) - np.array(np.unravel_index(c, grid.shape))
        action = int(np.flatnonzero((grid.moves == move).all(axis=1))[0])
        q[c, action] = v
        pairs.append((c, action))
    return pairs
