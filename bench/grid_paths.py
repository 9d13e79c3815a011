"""Can any controller make our robot pass a route of the upper level's grid postures within the
thesis's 10-deg sub-goal test and then stand (sec. 3.2.3, 3.3.1)?

    nice -n 5 .venv/bin/python bench/grid_paths.py [--routes all,A,B,...] [--generations 40]

bench/e1_paths.py shows that the PD servo's one-throw stand-up passes the grid's theta_m = 30
and 0 postures 14-22 deg away. This asks whether that is our robot's or only that controller's:
a direct search, by the cross-entropy method, over open-loop controllers on the same simulated
robot and trial path the learners use (sim_bus.learning_env: sensor models, state estimator,
kinematics, the task judge of learning.task, u_max = 24 N m, eq. 3.18's servo at 1 ms with a
command every 10 ms, the settled lying start E1 and E6 use).

The controller: the servo's goal angles (hip, knee) as a piecewise-linear function of time,
knots every KNOT_S over the first KNOTS_S seconds, each knot free in [-GOAL_LIMIT, GOAL_LIMIT]
deg (a goal far beyond the joint saturates eq. 3.18's h: any torque within +-u_max is
reachable); from the first observation within 10 deg of (0, 0, 0) on (where the learner's
final module takes over), or after KNOTS_S, the hold: the servo toward goals of their own,
knots every HOLD_KNOT_S from the hold's start and straight after the last, with eq. 4.41's
linear term on every angle and rate, b (theta, 0.1 theta_dot) + c per joint. `--free hold`
searches the hold alone, the throw's knots fixed at the start's. Every learner's module drives through
the same servo with a learned term f(x) of any size added inside h (3.18), so whatever
trajectory this finds, the lower level could in principle produce.

A route is a sequence of grid postures (theta_m, theta1, theta2), each a neighbour of the one
before in the upper level's action set (learning.qlambda.Grid: every coordinate -1, 0 or +1
step), the first a neighbour of the lying start's cell (90, 0, 0), the last (0, 0, 0). Its miss
on a trajectory, sampled every 10 ms as the learner observes it, is the least over ordered
pass times t_1 < ... < t_n of the largest distance |(theta_m, theta1, theta2) - U_i| at t_i
(`route_miss`, a minimax dynamic programme): below 10 deg, the learner's greedy first-entry
test (sec. 3.2.3) passes every posture of the route in order. `best_route` takes the same
minimax over every route of the grid at once (a loop in a route never lowers its miss, so
routes without revisits, as learning.hierarchy requires, lose nothing).

Objective (lower is better): the route's miss in deg, plus, when the task judge did not say
"stood", STAND_PENALTY less up to 2/3 of it for the time the robot stayed upright
(|theta_m| < 10 deg) towards the 2-s hold (a fall late in the hold is nearer a stand-up).
A route is searched from the PD servo's own stand-up (hip -143 / knee 5 deg until within 7
deg, then straight, as bench/e1_paths.py; `--starts throw`), or the servo stepped through the
route's postures (the learner's lower level without learned feedback; `steps`), or a saved
search's controller (`--init-from`). The search state is saved every generation under
bench/runs/grid_paths/ and a run started again resumes. Writes bench/results/grid_paths.json.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from standup.learning.episode import ServoCommand
from standup.learning.qlambda import Grid
from standup.learning.task import Outcome

HERE = Path(__file__).parent
D = math.pi / 180.0
KNOT_S = 0.05              # s between the goal knots
KNOTS_S = 1.0              # s of open-loop goals, then the hold
N_KNOTS = int(round(KNOTS_S / KNOT_S)) + 1
HOLD_KNOT_S = 0.1          # s between the hold's goal knots (from its start; straight after them)
N_HOLD_KNOTS = 6
N_GAINS = 14               # the hold's b (6 gains) and c, per joint
N_HOLD = 2 * N_HOLD_KNOTS + N_GAINS
GOAL_LIMIT = 400.0         # deg: a knot's goal bound (400 deg off the joint saturates h at 0.88 u_max)
GAIN_LIMIT = 3.0           # the hold's linear gains, units of u_max per rad (as 4.41's)
TRIAL_S = 5.0              # s: a trial's length (1 s of throw, 2 s of hold, margins)
STAND_PENALTY = 30.0       # deg added when the trial does not end standing
REACH_DEG = 10.0           # the sub-goal test (sec. 3.2.3)
START_DEG = (90.0, 0.0, 0.0)   # the lying start's grid cell (theta_m 98 deg clipped to 90)

#: Routes worth a search of their own (theta_m, theta1, theta2 in deg), every step a move of
#: the upper level's action set; the lying start (90, 0, 0) precedes each.
ROUTES: dict[str, tuple[tuple[float, float, float], ...]] = {
    "A": ((90, -50, 25), (60, -100, 25), (30, -150, 0), (0, -100, 0), (0, -50, 0), (0, 0, 0)),
    "B": ((60, -50, 25), (30, -100, 25), (0, -50, 0), (0, 0, 0)),
    "C": ((90, -50, 25), (60, -100, 25), (30, -100, 25), (0, -50, 0), (0, 0, 0)),
    "D": ((90, -50, 25), (60, -100, 25), (30, -150, 0), (0, -150, 0), (0, -100, 0), (0, -50, 0), (0, 0, 0)),
    "E": ((90, -50, 25), (60, -100, 25), (30, -50, 0), (0, 0, 0)),
    "F": ((60, -50, 25), (30, -100, 25), (0, -100, 0), (0, -50, 0), (0, 0, 0)),
    "G": ((90, -50, 25), (60, -100, 25), (30, -100, 0), (0, -50, 0), (0, 0, 0)),
    # near the robot's resting postures (propped on head and toe, then crouched on the foot):
    # bench/static_postures.py
    "H": ((90, -50, 25), (60, -100, 25), (30, -100, 0), (0, -150, 0), (0, -100, 0), (0, -50, 0), (0, 0, 0)),
    "I": ((60, -50, 0), (60, -100, 25), (30, -100, 0), (0, -150, 0), (0, -100, 0), (0, -50, 0), (0, 0, 0)),
}


def grid() -> Grid:
    return Grid.thesis_standup()


def is_route(route: tuple[tuple[float, ...], ...], g: Grid | None = None) -> bool:
    """Whether `route` (deg) is a walk of the upper level from the lying start to (0, 0, 0):
    every posture a grid point, each a one-step move (learning.qlambda) from the one before."""
    g = g or grid()
    cells = [g.cell(np.radians(START_DEG))] + [g.cell(np.radians(p)) for p in route]
    if any(not np.allclose(g.point(c), np.radians(p)) for c, p in zip(cells[1:], route)):
        return False
    if any(float(v) != 0.0 for v in route[-1]):
        return False
    return all(c1 in g._next[c0][g.valid[c0]] for c0, c1 in zip(cells, cells[1:]))


def route_miss(path_deg: np.ndarray, route: tuple[tuple[float, ...], ...]) -> tuple[float, list[float], list[int]]:
    """The route's miss on a sampled path (module doc): min over t_1 < ... < t_n of
    max_i |path[t_i] - U_i| (deg), with the distance at each chosen sample and the samples."""
    d = np.linalg.norm(path_deg[None, :, :] - np.asarray(route, dtype=float)[:, None, :], axis=2)   # (n, T)
    n, T = d.shape
    F = np.empty_like(d)
    F[0] = d[0]
    for i in range(1, n):
        # the best bottleneck of postures 0..i-1 passed strictly before each sample
        before = np.concatenate(([np.inf], np.minimum.accumulate(F[i - 1])[:-1]))
        F[i] = np.maximum(d[i], before)
    t = int(np.argmin(F[-1]))
    times = [t]
    for i in range(n - 1, 0, -1):
        # the earlier posture's sample: the best one before t (its F is what made F[i][t])
        t = int(np.argmin(F[i - 1][:t]))
        times.append(t)
    times.reverse()
    return float(F[-1].min()), [round(float(d[i, s]), 2) for i, s in enumerate(times)], times


def best_route(path_deg: np.ndarray, g: Grid | None = None) -> tuple[float, list[tuple[float, ...]]]:
    """The least miss over every route of the grid (module doc) and a route that has it:
    a minimax dynamic programme over (sample, cell), predecessors passed strictly earlier."""
    g = g or grid()
    pts = np.degrees(np.array([g.point(c) for c in range(g.n_cells)]))
    d = np.linalg.norm(path_deg[:, None, :] - pts[None, :, :], axis=2)                  # (T, cells)
    start = g.cell(np.radians(START_DEG))
    final = g.cell(np.zeros(3))
    moves = np.zeros((g.n_cells, g.n_cells), dtype=bool)                 # moves[c, p]: p -> c
    for p in range(g.n_cells):
        moves[g._next[p][g.valid[p]], p] = True
    moves[start, :] = False                    # the start is no sub-goal
    best = np.full(g.n_cells, np.inf)          # best bottleneck of a walk ending at the cell so far
    best[start] = -np.inf                      # the lying start, "passed" before the first sample
    came: list[list[int]] = [[] for _ in range(g.n_cells)]   # each cell's best walk
    for t in range(d.shape[0]):
        via = np.where(moves, best[None, :], np.inf)         # predecessors passed before t
        p_best = via.argmin(axis=1)
        v = np.maximum(d[t], via[np.arange(g.n_cells), p_best])
        better = np.flatnonzero(v < best)
        routes = {int(c): came[p_best[c]] + [int(c)] for c in better}
        best[better] = v[better]
        for c, r in routes.items():
            came[c] = r
    route = [tuple(float(round(v)) for v in pts[c]) for c in came[final]]
    return float(best[final]), route


# ---------------------------------------------------------------------- the controller
@dataclass
class Rollout:
    path: np.ndarray          # (T, 3): (theta_m, theta1, theta2) every 10 ms, deg
    outcome: str              # stood, fell, jumped, time limit


def goals_at(theta: np.ndarray, t: float) -> tuple[float, float]:
    """The open-loop goals (deg) at t from the knots (hip knots, then knee knots)."""
    knots = np.arange(N_KNOTS) * KNOT_S
    return float(np.interp(t, knots, theta[:N_KNOTS])), float(np.interp(t, knots, theta[N_KNOTS:2 * N_KNOTS]))


def rollout(env, theta: np.ndarray, noise_seed: int = 0) -> Rollout:
    """One trial of the controller `theta` (module doc: 2 N_KNOTS goal knots in deg, then the
    hold's gains on (theta, 0.1 theta_dot, 1) for the hip and the knee) on `env`, a
    SimLearningEnv, from the settled lying start with the sensor noise of `noise_seed`."""
    env.robot.sensors.reseed(np.random.default_rng([noise_seed, 0x6A1D]))
    o = env.reset()
    hold_knots = theta[2 * N_KNOTS:2 * N_KNOTS + 2 * N_HOLD_KNOTS]
    gains = theta[2 * N_KNOTS + 2 * N_HOLD_KNOTS:].reshape(2, 7)
    path = []
    t_hold = None
    while o.outcome is None and o.t < TRIAL_S:
        if t_hold is None and (o.t >= KNOTS_S or math.hypot(o.theta_m, o.x[1], o.x[2]) < REACH_DEG * D):
            t_hold = o.t
        if t_hold is None:
            gh, gk = goals_at(theta, o.t)
            cmd = ServoCommand(gh * D, gk * D)
        else:
            f = gains @ np.concatenate((o.x[:3], 0.1 * o.x[3:], (1.0,)))
            # the hold's knots from its start, then straight one step after the last
            tk = np.arange(N_HOLD_KNOTS + 1) * HOLD_KNOT_S
            gh, gk = (float(np.interp(o.t - t_hold, tk, np.append(hold_knots[j * N_HOLD_KNOTS:(j + 1) * N_HOLD_KNOTS], 0.0)))
                      for j in (0, 1))
            cmd = ServoCommand(gh * D, gk * D, float(f[0]), float(f[1]))
        o = env.advance(cmd)
        path.append((o.theta_m / D, o.x[1] / D, o.x[2] / D))
    return Rollout(np.array(path), o.outcome.value if o.outcome is not None else "time limit")


def score(r: Rollout, route: tuple[tuple[float, ...], ...] | None) -> tuple[float, float, list]:
    """(objective, miss in deg, the route) of a rollout: `route` None takes the best of all."""
    if route is None:
        miss, best = best_route(r.path)
    else:
        miss, best = route_miss(r.path, route)[0], list(route)
    return miss + stand_penalty(r), miss, best


def stand_penalty(r: Rollout) -> float:
    """0 for a stand-up; else STAND_PENALTY less up to 2/3 of it for the longest spell upright
    (|theta_m| < 10 deg, samples of 10 ms) towards the judge's 2-s hold."""
    if r.outcome == Outcome.STOOD.value:
        return 0.0
    up = np.abs(r.path[:, 0]) < REACH_DEG
    edges = np.flatnonzero(np.diff(np.concatenate(([0], up.astype(int), [0]))))
    longest = int(np.max(edges[1::2] - edges[::2])) if edges.size else 0
    return STAND_PENALTY * (1.0 - (2.0 / 3.0) * min(1.0, longest / 200.0))


def servo_throw(env) -> np.ndarray:
    """The PD servo's own stand-up as knots: hip -143 / knee 5 deg until both are within 7 deg
    of it (bench/e1_paths.py), then straight; hold gains 0."""
    o = env.reset()
    t_fold = KNOTS_S
    while o.t < KNOTS_S:
        o = env.advance(ServoCommand(-143 * D, 5 * D))
        if abs(o.x[1] / D + 143) < 7 and abs(o.x[2] / D - 5) < 7:
            t_fold = o.t
            break
    t = np.arange(N_KNOTS) * KNOT_S
    hip = np.where(t < t_fold, -143.0, 0.0)
    knee = np.where(t < t_fold, 5.0, 0.0)
    return np.concatenate((hip, knee, np.zeros(N_HOLD)))


def servo_steps(route: tuple[tuple[float, ...], ...]) -> np.ndarray:
    """The servo stepped through the route's joint angles, equal time each over the throw."""
    t = np.arange(N_KNOTS) * KNOT_S
    i = np.minimum((t / (KNOTS_S * 0.6) * len(route)).astype(int), len(route) - 1)
    r = np.asarray(route, dtype=float)
    return np.concatenate((r[i, 1], r[i, 2], np.zeros(N_HOLD)))


def rollout_modules(env, theta: np.ndarray, route: tuple[tuple[float, ...], ...], noise_seed: int = 0,
                    inputs: str = "pitch", goal_rate: float = 0.0) -> Rollout:
    """One trial in the learner's own form (learning.hierarchy): one module per posture of the
    route, each servoing toward its posture's (theta1, theta2) with eq. 4.41's term b phi + c
    added inside h (3.18), phi = (theta0, 0.1 theta0_dot) with `inputs` = "pitch" or every
    angle and 0.1 x every rate with "all" (learning.actor_critic's features), 2 x (len(phi) + 1)
    of `theta` per module (hip's, then knee's); a module hands over when the posture is within
    10 deg (sec. 3.2.3), the last one holds to the end. What the chapter-4 lower level with the
    linear term on every option (`linear_modules = "all"`, `linear_inputs` = `inputs`) can
    represent without its INGnet. `goal_rate` > 0 (deg/s) rate-limits the servo's goal: it
    starts at the measured joint angles and moves toward the module's posture at most that fast
    (as the daemon's reset ramps), instead of jumping to it."""
    env.robot.sensors.reseed(np.random.default_rng([noise_seed, 0x6A1D]))
    o = env.reset()
    terms = theta.reshape(len(route), 2, n_features(inputs))
    i, path = 0, []
    goal = np.array((o.x[1], o.x[2]), dtype=float) / D
    step = goal_rate * env.learning_dt
    while o.outcome is None and o.t < TRIAL_S:
        u = route[i]
        if i < len(route) - 1 and math.dist((o.theta_m / D, o.x[1] / D, o.x[2] / D), u) < REACH_DEG:
            i += 1
            u = route[i]
        goal = goal + np.clip(np.array(u[1:]) - goal, -step, step) if step > 0 else np.array(u[1:], dtype=float)
        x = np.asarray(o.x, dtype=float)
        phi = (np.array((x[0], 0.1 * x[3], 1.0)) if inputs == "pitch"
               else np.concatenate((x[:3], 0.1 * x[3:], (1.0,))))
        f = terms[i] @ phi
        o = env.advance(ServoCommand(goal[0] * D, goal[1] * D, float(f[0]), float(f[1])))
        path.append((o.theta_m / D, o.x[1] / D, o.x[2] / D))
    return Rollout(np.array(path), o.outcome.value if o.outcome is not None else "time limit")


# ---------------------------------------------------------------------- the search
@dataclass
class SearchParams:
    generations: int = 40
    population: int = 24
    elite: int = 6
    sigma_goal: float = 40.0      # deg, the knots' initial spread
    sigma_gain: float = 0.3       # the hold gains' initial spread
    sigma_goal_min: float = 2.0   # deg, the least spread kept (the search never stops looking)
    sigma_gain_min: float = 0.02
    keep: float = 0.3             # the share of the old mean and spread a generation keeps
    noise_seeds: int = 1          # sensor-noise draws a candidate is scored on (its worst)
    free: str = "all"             # "all" | "hold": which parameters the search moves
    controller: str = "open"      # "open" (knots, then the hold) | "modules" (rollout_modules)
    linear_inputs: str = "pitch"  # the modules' features: "pitch" | "all" (rollout_modules)
    goal_rate: float = 0.0        # deg/s: the modules' servo goal rate-limited (0: it jumps)


def n_features(inputs: str) -> int:
    """Features of a module's linear term per joint, the constant included."""
    return 3 if inputs == "pitch" else 7


def run(env, theta: np.ndarray, route, noise_seed: int, p: SearchParams) -> Rollout:
    if p.controller == "modules":
        return rollout_modules(env, theta, route, noise_seed, p.linear_inputs, p.goal_rate)
    return rollout(env, theta, noise_seed)


def bounds(p: SearchParams, n_route: int = 0) -> tuple[np.ndarray, np.ndarray]:
    if p.controller == "modules":
        n = 2 * n_features(p.linear_inputs) * n_route
        return np.full(n, -GAIN_LIMIT), np.full(n, GAIN_LIMIT)
    hi = np.concatenate((np.full(2 * (N_KNOTS + N_HOLD_KNOTS), GOAL_LIMIT), np.full(N_GAINS, GAIN_LIMIT)))
    return -hi, hi


def spreads(p: SearchParams, n_route: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(initial, least) spreads of every parameter; the throw's knots 0 with `p.free` = "hold"."""
    if p.controller == "modules":
        n = 2 * n_features(p.linear_inputs) * n_route
        return np.full(n, p.sigma_gain), np.full(n, p.sigma_gain_min)
    throw = 0.0 if p.free == "hold" else 1.0
    goals = np.concatenate((np.full(2 * N_KNOTS, throw), np.ones(2 * N_HOLD_KNOTS)))
    return (np.concatenate((goals * p.sigma_goal, np.full(N_GAINS, p.sigma_gain))),
            np.concatenate((goals * p.sigma_goal_min, np.full(N_GAINS, p.sigma_gain_min))))


def widened(theta: np.ndarray, fill: float) -> np.ndarray:
    """An open-loop controller saved before the hold had goal knots (2 N_KNOTS + N_GAINS
    values) with them set to `fill` (0: straight, as it drove); others as they are."""
    if theta.size == 2 * N_KNOTS + N_GAINS:
        return np.concatenate((theta[:2 * N_KNOTS], np.full(2 * N_HOLD_KNOTS, fill), theta[2 * N_KNOTS:]))
    return theta


def evaluate(env, theta: np.ndarray, route, p: SearchParams) -> tuple[float, float, str, list]:
    """A candidate's worst objective over `p.noise_seeds` sensor-noise draws, its miss and outcome there."""
    worst = None
    for s in range(p.noise_seeds):
        r = run(env, theta, route, s, p)
        obj, miss, best = score(r, route)
        if worst is None or obj > worst[0]:
            worst = (obj, miss, r.outcome, best)
    return worst


def search(env, name: str, route, init: np.ndarray, p: SearchParams, state_file: Path,
           rng_seed: int = 0, log=print) -> dict:
    """CEM from `init` (mean; spreads from `p`), resumable from `state_file` (JSON)."""
    n_route = len(route) if route else 0
    lo, hi = bounds(p, n_route)
    if state_file.exists():
        st = json.loads(state_file.read_text())
        if p.controller == "open":
            for k in ("mean", "spread", "best_theta"):
                st[k] = widened(np.array(st[k]), 0.0)
        mean, spread = np.array(st["mean"]), np.array(st["spread"])
        rng = np.random.default_rng()
        rng.bit_generator.state = st["rng"]
        st["best_theta"] = np.array(st["best_theta"])
    else:
        mean = np.clip(init, lo, hi)
        spread = spreads(p, n_route)[0]
        rng = np.random.default_rng(rng_seed)
        obj, miss, outcome, best = evaluate(env, mean, route, p)
        st = {"generation": 0, "evaluations": 1, "history": [], "best": obj, "best_miss": miss,
              "best_outcome": outcome, "best_route": best, "best_theta": mean.copy(),
              "init": {"objective": obj, "miss": miss, "outcome": outcome}}
    while st["generation"] < p.generations:
        z = rng.standard_normal((p.population, mean.size))
        cands = np.clip(mean + spread * z, lo, hi)
        scored = [evaluate(env, c, route, p) for c in cands]
        st["evaluations"] += len(cands)
        order = np.argsort([s[0] for s in scored])
        elite = cands[order[:p.elite]]
        k = p.keep
        mean = k * mean + (1 - k) * elite.mean(axis=0)
        floor = spreads(p, n_route)[1]
        spread = np.maximum(k * spread + (1 - k) * elite.std(axis=0), floor)
        b = scored[order[0]]
        if b[0] < st["best"]:
            st.update(best=b[0], best_miss=b[1], best_outcome=b[2], best_route=b[3], best_theta=cands[order[0]].copy())
        st["generation"] += 1
        st["history"].append({"generation": st["generation"], "gen_best": round(b[0], 2),
                              "gen_best_miss": round(b[1], 2), "best": round(st["best"], 2)})
        log(f"{name}: gen {st['generation']:3d} best {b[0]:6.2f} (miss {b[1]:5.2f}, {b[2]}) "
            f"overall {st['best']:6.2f} (miss {st['best_miss']:5.2f}, {st['best_outcome']})")
        out = dict(st, mean=mean.tolist(), spread=spread.tolist(), rng=rng.bit_generator.state,
                   best_theta=st["best_theta"].tolist())
        tmp = state_file.with_suffix(".tmp")
        tmp.write_text(json.dumps(out))
        tmp.replace(state_file)
    return dict(st, best_theta=np.asarray(st["best_theta"]).tolist())


def describe(env, theta: np.ndarray, route, p: SearchParams, seeds: int = 10) -> dict:
    """The found controller on `seeds` sensor-noise draws: misses per posture and outcomes."""
    rows = []
    for s in range(seeds):
        r = run(env, theta, route, s, p)
        if route is None:
            miss, rt = best_route(r.path)
            m = route_miss(r.path, tuple(rt)) if rt else (miss, [], [])
        else:
            rt, m = list(route), route_miss(r.path, route)
        rows.append({"noise_seed": s, "outcome": r.outcome, "miss": round(m[0], 2), "route": rt,
                     "per_posture": m[1], "t": [round(0.01 * (i + 1), 2) for i in m[2]]})
    return {"stood": sum(r["outcome"] == "stood" for r in rows), "of": seeds,
            "passed_within_10": sum(r["miss"] < REACH_DEG and r["outcome"] == "stood" for r in rows),
            "worst_miss": max(r["miss"] for r in rows), "runs": rows}


def robustness(theta: np.ndarray, route, p: SearchParams, draws: int = 20,
               knot_sigmas_deg: tuple[float, ...] = (0.5, 1.0, 2.0, 5.0), jitter_deg: float = 3.0) -> dict:
    """How much room a found controller leaves (how hard a learner would find it): the share of
    `draws` trials that pass `route` within 10 deg and stand (i) from starts like the daemon's
    reset (the joints' goals up to `jitter_deg` off, then straight: sim_bus.learning_env), and
    (ii) with the goal knots perturbed by Gaussian noise of each spread (deg, every knot its
    own draw: a learner's exploration and its errors), from the settled start."""
    from standup.sim_bus.learning_env import Randomization, SimLearningEnv

    def count(rollouts) -> dict:
        stood = passed = 0
        for r in rollouts:
            miss = best_route(r.path)[0] if route is None else route_miss(r.path, route)[0]
            stood += r.outcome == Outcome.STOOD.value
            passed += r.outcome == Outcome.STOOD.value and miss < REACH_DEG
        return {"stood": stood, "passed_and_stood": passed}

    jit = SimLearningEnv(seed=0, randomization=Randomization(start_jitter_deg=jitter_deg))
    res = {"draws": draws, "start_jitter_deg": jitter_deg,
           "jittered_starts": count(run(jit, theta, route, s, p) for s in range(draws))}
    env = SimLearningEnv(seed=0)
    rng = np.random.default_rng(7)
    knots = np.zeros_like(theta)
    if p.controller == "open":
        knots[:2 * (N_KNOTS + N_HOLD_KNOTS)] = 1.0
    res["knots_perturbed"] = {
        str(sig): count(run(env, theta + sig * knots * rng.standard_normal(theta.size), route, s, p)
                        for s in range(draws)) for sig in knot_sigmas_deg}
    return res


def main(argv: list[str] | None = None) -> int:
    global TRIAL_S
    from standup.sim_bus.learning_env import SimLearningEnv

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--routes", default="all," + ",".join(ROUTES),
                    help="comma-separated: 'all' (the best of every route) and names of ROUTES")
    ap.add_argument("--starts", default="throw,steps", help="comma-separated initial controllers")
    ap.add_argument("--generations", type=int, default=SearchParams.generations)
    ap.add_argument("--population", type=int, default=SearchParams.population)
    ap.add_argument("--noise-seeds", type=int, default=1)
    ap.add_argument("--controller", default="open", choices=("open", "modules"),
                    help="open-loop knots and a hold, or the learner's modules (rollout_modules)")
    ap.add_argument("--linear-inputs", default="pitch", choices=("pitch", "all"),
                    help="with --controller modules: the linear term's features (rollout_modules)")
    ap.add_argument("--goal-rate", type=float, default=0.0,
                    help="deg/s, with --controller modules: the servo goal's rate limit (0: none)")
    ap.add_argument("--free", default="all", choices=("all", "hold"), help="which parameters the search moves")
    ap.add_argument("--sigma-goal", type=float, default=SearchParams.sigma_goal, help="deg, the knots' initial spread")
    ap.add_argument("--init-from", default=None,
                    help="a search state file (JSON) whose best controller is the start instead")
    ap.add_argument("--init-field", default="best_theta", choices=("best_theta", "mean"),
                    help="which of --init-from's controllers: its best, or its search's mean")
    ap.add_argument("--tag", default="", help="a suffix of the searches' names (another start)")
    ap.add_argument("--robustness", action="store_true",
                    help="also measure each search's room (`robustness`): jittered starts, perturbed knots")
    ap.add_argument("--trial-s", type=float, default=TRIAL_S, help="s, a rollout's length")
    ap.add_argument("--runs", default=str(HERE / "runs" / "grid_paths"))
    ap.add_argument("--out", default=str(HERE / "results" / "grid_paths.json"))
    a = ap.parse_args(argv)
    TRIAL_S = a.trial_s
    p = SearchParams(generations=a.generations, population=a.population, elite=max(2, a.population // 4),
                     noise_seeds=a.noise_seeds, sigma_goal=a.sigma_goal, free=a.free, controller=a.controller,
                     linear_inputs=a.linear_inputs, goal_rate=a.goal_rate)
    runs = Path(a.runs)
    runs.mkdir(parents=True, exist_ok=True)
    env = SimLearningEnv(seed=0)
    throw = servo_throw(env)
    base = rollout(env, throw)
    out_path = Path(a.out)
    results = json.loads(out_path.read_text()) if out_path.exists() else {}
    results.setdefault("searches", {})
    results.update({
        "question": "routes of grid postures (sec. 3.3.1) passed within 10 deg, then a stand-up",
        "servo_throw": {"outcome": base.outcome, "best_route": best_route(base.path),
                        **{n: route_miss(base.path, r)[:2] for n, r in ROUTES.items()}},
        "routes": {n: [list(p_) for p_ in r] for n, r in ROUTES.items()},
        "controller": {"knot_s": KNOT_S, "knots_s": KNOTS_S, "goal_limit_deg": GOAL_LIMIT,
                       "gain_limit": GAIN_LIMIT, "trial_s": TRIAL_S, "stand_penalty_deg": STAND_PENALTY},
        "search": {"generations": p.generations, "population": p.population, "elite": p.elite,
                   "sigma_goal_deg": p.sigma_goal, "sigma_gain": p.sigma_gain, "keep": p.keep,
                   "noise_seeds": p.noise_seeds, "free": p.free},
    })
    for name in a.routes.split(","):
        route = None if name == "all" else ROUTES[name]
        if route is not None and not is_route(route):
            raise SystemExit(f"route {name} is not a walk of the upper level's moves: {route}")
        for start in a.starts.split(","):
            init = throw if start == "throw" or route is None else servo_steps(route)
            if p.controller == "modules":
                if route is None:
                    raise SystemExit("--controller modules needs a route")
                init = np.zeros(2 * n_features(p.linear_inputs) * len(route))   # the learner's start: no term
                start = ("servo" if p.linear_inputs == "pitch" else "servo-all") + (
                    f"-rate{p.goal_rate:g}" if p.goal_rate > 0 else "")
            if route is None and start != "throw":
                continue
            if a.init_from:
                init = np.array(json.loads(Path(a.init_from).read_text())[a.init_field])
                init = widened(init, 0.0)
                start = "from " + Path(a.init_from).stem
            key = f"{name}/{start}{a.tag}"
            t0 = time.perf_counter()
            st = search(env, key, route, init, p, runs / (key.replace("/", "_").replace(" ", "_") + ".json"),
                        rng_seed=hash(key) % 2**32, log=lambda s: print(s, flush=True))
            theta = np.array(st["best_theta"])
            results["searches"][key] = {
                "route": [list(x) for x in route] if route else "all", "start": start,
                "controller": p.controller, "linear_inputs": p.linear_inputs if p.controller == "modules" else None,
                "goal_rate_deg_s": p.goal_rate if p.controller == "modules" else None,
                "free": p.free, "population": p.population,
                "sigma_goal_deg": p.sigma_goal, "noise_seeds_scored": p.noise_seeds,
                "init": st["init"], "generations": st["generation"], "evaluations": st["evaluations"],
                "best_objective": round(st["best"], 2), "best_miss_deg": round(st["best_miss"], 2),
                "best_outcome": st["best_outcome"], "best_route": st["best_route"],
                "check_10_noise_seeds": describe(env, theta, route, p),
                "best_theta": [round(float(v), 3) for v in theta],
                "wall_s_this_call": round(time.perf_counter() - t0, 1),
            }
            if a.robustness:
                results["searches"][key]["robustness"] = robustness(theta, route, p)
            # another process may have written other searches meanwhile: keep them
            if out_path.exists():
                others = json.loads(out_path.read_text()).get("searches", {})
                results["searches"] = {**others, key: results["searches"][key]}
            results.update(date=dt.date.today().isoformat(),
                           command="nice -n 5 .venv/bin/python bench/grid_paths.py " + " ".join(
                               argv if argv is not None else sys.argv[1:]))
            out_path.write_text(json.dumps(results, indent=1) + "\n")
            s = results["searches"][key]
            print(f"{key}: best miss {s['best_miss_deg']} deg ({s['best_outcome']}); on 10 noise draws "
                  f"worst miss {s['check_10_noise_seeds']['worst_miss']}, stood "
                  f"{s['check_10_noise_seeds']['stood']}/10", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
