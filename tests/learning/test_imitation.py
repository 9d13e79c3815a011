"""Imitation from via-points (sec. 4.9): the minimum-jerk fit, via-point extraction, their
values from the reward model, the initial action values, and teacher files."""

from __future__ import annotations

import math

import numpy as np
import pytest

from standup.learning.imitation import (
    Teacher,
    TeacherError,
    load_teacher,
    minimum_jerk,
    route,
    save_teacher,
    seed_q,
    via_point_values,
    via_points,
)
from standup.learning.qlambda import Grid
from tests.robot_constants import L

D = math.pi / 180


def test_two_point_fit_is_flash_and_hogans_minimum_jerk():
    n = 201
    s = np.linspace(0.0, 1.0, n)
    exact = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
    fit = minimum_jerk(n, {0: np.array([0.0]), n - 1: np.array([1.0])})
    assert np.abs(fit[:, 0] - exact).max() < 0.005


def test_fit_passes_through_its_via_points_and_rests_at_both_ends():
    n = 120
    via = {0: np.array([1.0, 0.0, 0.0]), 47: np.array([0.3, -1.8, 0.4]), n - 1: np.array([0.0, 0.0, 0.1])}
    fit = minimum_jerk(n, via)
    for i, p in via.items():
        assert np.allclose(fit[i], p, atol=1e-9)
    assert np.allclose(fit[0], fit[2], atol=1e-9) and np.allclose(fit[-1], fit[-3], atol=1e-9)
    with pytest.raises(ValueError, match="first and last"):
        minimum_jerk(n, {0: np.zeros(3), 50: np.zeros(3)})


def _teacher(n=160, seed=0, stood=True):
    rng = np.random.default_rng(seed)
    via = {0: np.array([1.7, 0.1, 0.15]), n - 1: np.zeros(3)}
    for i in sorted(rng.choice(np.arange(10, n - 10), size=2, replace=False)):
        via[int(i)] = rng.uniform(-2.0, 2.0, size=3)
    angles = minimum_jerk(n, via)
    t = np.arange(n) * 0.01
    return Teacher(t, angles, angles[:, 0] * 0.9, np.linspace(-0.05, 0.70, n), stood=stood)


@pytest.mark.parametrize("seed", range(6))
def test_extracted_via_points_fit_the_teacher_within_the_tolerance(seed):
    teacher = _teacher(seed=seed)
    counts = []
    for tol in (2.0, 5.0, 10.0, 20.0):
        points = via_points(teacher, tol)
        assert points[0] == 0 and points[-1] == len(teacher.t) - 1 and points == sorted(set(points))
        fit = minimum_jerk(len(teacher.t), {i: teacher.angles[i] for i in points})
        assert np.linalg.norm(fit - teacher.angles, axis=1).max() <= tol * D + 1e-12
        counts.append(len(points))
    assert counts[-1] < counts[0]          # a looser fit needs fewer via-points


@pytest.mark.parametrize("seed", range(4))
def test_a_route_takes_the_first_via_points_extracted_in_time_order(seed):
    teacher = _teacher(seed=seed)
    n = len(teacher.t)
    straight = minimum_jerk(n, {0: teacher.angles[0], n - 1: teacher.angles[-1]})
    worst = int(np.linalg.norm(straight - teacher.angles, axis=1).argmax())
    one = route(teacher, 1)
    # the sample farthest from the straight minimum-jerk motion, in (theta_m, theta1, theta2) deg
    assert one[-1] == (0.0, 0.0, 0.0) and len(one) == 2
    assert one[0] == pytest.approx(tuple(np.degrees(teacher.posture(worst))), abs=0.05)
    two = route(teacher, 2)
    assert len(two) == 3 and one[0] in two[:2]
    times = [min(range(n), key=lambda i: np.abs(np.degrees(teacher.posture(i)) - np.array(p)).max()) for p in two[:2]]
    assert times == sorted(times)
    with pytest.raises(ValueError, match="n_points"):
        route(teacher, 0)


def test_values_are_the_teachers_discounted_height_reward_and_standing_on():
    n, dt, tau, y = 101, 0.01, 0.5, 0.35
    t = np.arange(n) * dt
    teacher = Teacher(t, np.zeros((n, 3)), np.zeros(n), np.full(n, y))
    v = via_point_values(teacher, [0, 60], upper_tau=tau, total_length=L)
    for vk, k in zip(v, (0, 60)):
        m = n - 1 - k
        rect = sum(math.exp(-j * dt / tau) for j in range(m)) * 3.0 * y / 0.70 * dt
        assert vk == pytest.approx(rect + math.exp(-m * dt / tau) * 3.0 * tau)
    fallen = Teacher(t, np.zeros((n, 3)), np.zeros(n), np.full(n, y), stood=False)
    assert (via_point_values(fallen, [0], upper_tau=tau, total_length=L)[0]
            == pytest.approx(v[0] - math.exp(-1.0 / tau * 1.0) * 1.5))


def test_seeded_action_values_lead_along_the_teachers_route():
    grid = Grid.thesis_standup()
    n = 100
    # lying (theta_m 95, straight) -> folded (40, -110, 20) -> upright
    route = [(95, 0, 0), (40, -110, 20), (0, 0, 0)]
    post = np.concatenate([np.linspace(route[0], route[1], 50), np.linspace(route[1], route[2], 50)]) * D
    angles = np.column_stack((post[:, 0], post[:, 1], post[:, 2]))
    teacher = Teacher(np.arange(n) * 0.01, angles, post[:, 0], np.linspace(-0.05, 0.7, n))
    points = [0, 49, 99]
    values = np.array([1.0, 2.0, 3.0])
    q = np.zeros((grid.n_cells, grid.n_actions))
    pairs = seed_q(q, grid, teacher, points, values)
    cell = grid.cell(np.radians(route[0]))
    assert pairs[0][0] == cell
    for c, a in pairs:
        assert c == cell and grid.valid[c, a] and q[c, a] > 0.0
        cell = grid.next_cell(c, a)
    assert cell == grid.cell(np.zeros(3))               # the walk ends upright
    assert q[pairs[0]] == 1.0 and np.count_nonzero(q) == len(pairs)


def test_teacher_file_round_trip(tmp_path):
    teacher = _teacher(stood=False)
    path = tmp_path / "teacher.csv"
    save_teacher(path, teacher)
    back = load_teacher(path)
    assert not back.stood
    assert np.allclose(back.angles, teacher.angles, atol=1e-7) and np.allclose(back.t, teacher.t)


def _variants(text: str, rng: np.random.Generator):
    lines = text.splitlines()
    yield "\n".join(lines[1:])                                           # no stood line
    yield "# stood: maybe\n" + "\n".join(lines[1:])
    yield lines[0] + "\nt,a,b\n" + "\n".join(lines[2:])                  # wrong columns
    for _ in range(12):                                                  # a bad value somewhere
        i = int(rng.integers(2, len(lines)))
        cells = lines[i].split(",")
        cells[int(rng.integers(len(cells)))] = str(rng.choice(["nan", "inf", "x", "", "1e400"]))
        yield "\n".join(lines[:i] + [",".join(cells)] + lines[i + 1:])
    i = int(rng.integers(3, len(lines) - 1))
    yield "\n".join(lines[:i] + lines[i + 1:])                           # a sample missing: uneven times
    yield "\n".join(lines[:2] + lines[2:5])                              # too short


def test_bad_teacher_files_are_refused_naming_the_file(tmp_path):
    good = tmp_path / "good.csv"
    save_teacher(good, _teacher())
    rng = np.random.default_rng(7)
    for k, text in enumerate(_variants(good.read_text(), rng)):
        bad = tmp_path / f"bad{k}.csv"
        bad.write_text(text)
        with pytest.raises(TeacherError, match=f"bad{k}.csv"):
            load_teacher(bad)
    with pytest.raises(TeacherError, match="missing.csv"):
        load_teacher(tmp_path / "missing.csv")
    (tmp_path / "binary.csv").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(TeacherError, match="binary.csv"):
        load_teacher(tmp_path / "binary.csv")
