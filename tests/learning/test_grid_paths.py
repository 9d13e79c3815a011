"""bench/grid_paths.py: the ordered minimax miss of a route of grid postures, the best route over
the grid, which routes are the upper level's walks, and the PD servo's throw as its controller."""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[2] / "bench" / "grid_paths.py"
spec = importlib.util.spec_from_file_location("grid_paths", BENCH)
gp = importlib.util.module_from_spec(spec)
sys.modules["grid_paths"] = gp            # its dataclasses look their module up
spec.loader.exec_module(gp)


def _through(points, steps=5):
    """A path (deg) moving in straight lines through `points`, `steps` samples per leg."""
    out = []
    for a, b in zip(points, points[1:]):
        for s in np.linspace(0.0, 1.0, steps, endpoint=False):
            out.append((1 - s) * np.asarray(a, float) + s * np.asarray(b, float))
    out.append(np.asarray(points[-1], float))
    return np.array(out)


def test_route_miss_is_ordered_minimax():
    route = ((60, -100, 25), (30, -150, 0), (0, 0, 0))
    # passes the three postures off by 3, 6 and 2 deg in theta_m, in the route's order
    path = _through([(98, 0, 0), (63, -100, 25), (36, -150, 0), (2, 0, 0)])
    miss, per, times = gp.route_miss(path, route)
    assert miss == pytest.approx(6.0)
    assert per == [pytest.approx(3.0), pytest.approx(6.0), pytest.approx(2.0)]
    assert times == sorted(times) and len(set(times)) == 3
    # the same postures in the other order are not passed in order: the miss is large
    backwards = _through([(98, 0, 0), (2, 0, 0), (36, -150, 0), (63, -100, 25)])
    assert gp.route_miss(backwards, route)[0] > 30.0


def test_best_route_finds_a_passed_walk():
    route = ((60, -50, 25), (30, -100, 25), (0, -50, 0), (0, 0, 0))
    assert gp.is_route(route)
    path = _through([(98, 0, 0)] + [(p[0] + 1.0, p[1], p[2]) for p in route], steps=8)
    miss, best = gp.best_route(path)
    assert miss == pytest.approx(1.0)
    assert gp.is_route(tuple(best)) and best[-1] == (0.0, 0.0, 0.0)
    assert gp.route_miss(path, tuple(best))[0] == pytest.approx(1.0)


def test_is_route_refuses_jumps_and_other_ends():
    assert not gp.is_route(((30, -100, 25), (0, 0, 0)))            # 2 steps in theta_m from lying
    assert not gp.is_route(((90, -50, 25), (60, -100, 25)))       # does not end upright
    assert not gp.is_route(((90, -40, 25), (60, -100, 25), (30, -50, 0), (0, 0, 0)))   # off the grid
    for r in gp.ROUTES.values():
        assert gp.is_route(r)


def test_servo_throw_stands_but_misses_the_grid():
    from standup.sim_bus.learning_env import SimLearningEnv

    env = SimLearningEnv(seed=0)
    r = gp.rollout(env, gp.servo_throw(env))
    assert r.outcome == "stood"
    miss, _ = gp.best_route(r.path)
    # bench/e1_paths.py: the throw passes theta_m = 30 and 0 postures 14-22 deg away
    assert 12.0 < miss < 30.0
    assert gp.score(r, None)[0] == pytest.approx(miss)


def test_modules_without_terms_are_the_plain_servo_until_a_hand_over():
    from standup.learning.episode import ServoCommand
    from standup.sim_bus.learning_env import SimLearningEnv

    env = SimLearningEnv(seed=0)
    route = gp.ROUTES["E"]
    r = gp.rollout_modules(env, np.zeros(6 * len(route)), route, noise_seed=3)
    # the plain servo toward the first posture's joints misses it (more than 10 deg away all
    # along), so no module hands over: the same trial as that servo with the same noise
    assert gp.route_miss(r.path, route[:1])[0] > gp.REACH_DEG
    env.robot.sensors.reseed(np.random.default_rng([3, 0x6A1D]))
    o = env.reset()
    direct = []
    while o.outcome is None and o.t < gp.TRIAL_S:
        o = env.advance(ServoCommand(np.radians(route[0][1]), np.radians(route[0][2])))
        direct.append((np.degrees(o.theta_m), np.degrees(o.x[1]), np.degrees(o.x[2])))
    assert np.allclose(r.path, np.array(direct), rtol=0.0, atol=1e-9)
    # a constant term on the hip (c = -1, in units of u_max) drives another trial
    terms = np.zeros((len(route), 2, 3))
    terms[0, 0, 2] = -1.0
    assert not np.array_equal(gp.rollout_modules(env, terms.ravel(), route, 3).path[:50], r.path[:50])
