"""An option's linear term (eq. 4.41) tuned for robustness over drawn robots, offline.

Why: the route learner's final option (learning.actor_critic, CEM inside the on-line learner)
scores each candidate gain on the one robot its trial happened to draw, and a stand-up's outcome
hinges on the body: the bundled weights of 2026-12-22 stood the nominal robot up 20 of 20 times
and a robot whose upper body was 15 % heavier (or 15 % lighter) 0 of 10 times, the knee sagging
under the load until the centre of mass left the foot (bench/RESULTS.md, "Robust final
option"). A candidate that happened to draw light robots is chosen as often as one that stands
every robot up. Here every candidate of a generation is run on the same `robots` drawn robots
(common random numbers: the drawn bodies, contacts, sensor biases, latencies and starts are the
same for all of them), frozen and without exploration noise, as the daemon runs the controller,
so that the selection compares gains, not luck.

The rule is the cross-entropy method of learning.actor_critic (mean L, spread s; a generation's
`elite` best of `population` candidates L + s z give the new mean and spread, blended with the
old by `keep`), with the score

    stand-ups on the generation's robots + 0.01 x mean performance (head height integrated
    over the trial, m s),

the second term only breaking ties. The mean itself is scored in every generation (it is the
controller the tuning hands back) and kept in the history.

`widen` switches the agent's linear term from the pitch features (theta0, rate_scale
theta0_dot, 1) to all of them (angles, rate_scale x rates, 1), keeping what was learned on the
pitch: a gain on the knee angle (a stiffer knee) is what a heavier upper body asks for, and the
pitch features have none.
"""

from __future__ import annotations

import dataclasses
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from standup.learning.hierarchy import HierarchicalAgent, with_learning_params


@dataclass(frozen=True)
class TuneParams:
    """CEM over drawn robots (module doc). Spreads in the linear term's gain units (the actor's
    output is in units of u_max: a gain of 1 on a joint angle adds u_max N m/rad)."""

    generations: int = 12
    population: int = 16
    elite: int = 4
    robots: int = 10              # drawn robots per generation, the same for every candidate
    sigma: float = 0.15           # initial spread of the gains
    sigma_constant: float = 0.02  # of the constant c: 0.02 u_max is 0.5 N m on each joint, all the time
    sigma_min: float = 0.02
    keep: float = 0.3
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0 < self.elite <= self.population:
            raise ValueError(f"TuneParams: expected 0 < elite <= population, got {self.elite}, {self.population}")
        if self.generations < 1 or self.robots < 1:
            raise ValueError("TuneParams: generations and robots must be at least 1")
        if not 0.0 <= self.keep < 1.0 or min(self.sigma, self.sigma_constant, self.sigma_min) < 0.0:
            raise ValueError("TuneParams: expected 0 <= keep < 1 and spreads >= 0")


@dataclass
class TuneState:
    """Where a tuning run is: resumable between generations."""

    generation: int
    mean: np.ndarray
    spread: np.ndarray
    history: list[dict] = field(default_factory=list)


def widen(agent: HierarchicalAgent) -> None:
    """Give `agent` the linear term on all features (module doc), in place, between trials:
    the pitch features' gains move to their columns, the new columns start at 0."""
    p = agent.params.actor_critic
    if p.linear_inputs == "all":
        return
    n = len(agent.x_index) // 2
    with_learning_params(agent, actor_critic=dataclasses.replace(p, linear_inputs="all"))
    for m in agent.modules.values():
        ac = m.ac
        old, old_s = ac.linear, ac.linear_spread
        new = np.zeros((old.shape[0], 2 * n + 1))
        new_s = np.full_like(new, p.linear_sigma)
        for src, dst in ((0, 0), (1, n), (2, 2 * n)):          # theta0, its rate, the constant
            new[:, dst], new_s[:, dst] = old[:, src], old_s[:, src]
        ac.linear, ac.linear_spread = new, new_s
        ac._drawn = np.zeros_like(new)
        ac._explore = np.zeros_like(new)


@contextmanager
def _evaluating(agent: HierarchicalAgent):
    """The agent frozen and without exploration noise, as the daemon runs a controller; its
    noise schedule, trial and stand-up counts as they were afterwards."""
    saved = (agent.params.noise, agent.frozen, agent.trials, agent.successes)
    with_learning_params(agent, noise=dataclasses.replace(agent.params.noise, sigma0=0.0, sigma1=0.0, sigma2=0.0))
    agent.frozen = True
    try:
        yield
    finally:
        noise, agent.frozen, agent.trials, agent.successes = saved
        with_learning_params(agent, noise=noise)


def score_trials(agent: HierarchicalAgent, env, seeds: list[int]) -> tuple[int, float]:
    """(stand-ups, mean performance) of the agent, frozen and without exploration noise, on the
    robots, starts and sensor noise that generators seeded by `seeds` draw (env.reset(rng=...):
    SimLearningEnv's randomisation; the simulated sensors reseeded alike)."""
    stood, perf = 0, 0.0
    with _evaluating(agent):
        for s in seeds:
            env.robot.sensors.reseed(np.random.default_rng([s, 1]))
            obs = env.reset(rng=np.random.default_rng(s))
            cmd = agent.start_trial(obs)
            while cmd is not None:
                obs = env.advance(cmd)
                cmd = agent.step(obs)
            stood += agent.record.outcome == "stood"
            perf += agent.record.performance
    return stood, perf / len(seeds)


def tune(agent: HierarchicalAgent, env, cell: int, p: TuneParams, state: TuneState | None = None,
         on_generation: Callable[[TuneState], None] | None = None) -> TuneState:
    """Tune module `cell`'s linear term over drawn robots (module doc); the agent keeps the
    mean after each generation (`on_generation` sees it so), everything else it had unchanged.
    `state`: resume from there."""
    ac = agent.modules[cell].ac
    if state is None:
        spread = np.full_like(ac.linear, p.sigma)
        spread[:, -1] = p.sigma_constant                    # the features' last is the constant
        state = TuneState(0, ac.linear.copy(), spread)
    while state.generation < p.generations:
        g = state.generation
        rng = np.random.default_rng([p.seed, g, 0xC0E])
        seeds = [int(v) for v in rng.integers(0, 2**63, p.robots)]
        cands = state.mean + state.spread * rng.standard_normal((p.population, *state.mean.shape))
        scores = []
        for c in (state.mean, *cands):
            ac.linear[:] = c
            stood, perf = score_trials(agent, env, seeds)
            scores.append((stood, stood + 0.01 * perf))
        elite = cands[np.argsort([-s[1] for s in scores[1:]], kind="stable")[:p.elite]]
        state.history.append({"generation": g, "mean_stood": scores[0][0], "robots": p.robots,
                              "best_stood": max(s[0] for s in scores[1:]),
                              "population_stood": float(np.mean([s[0] for s in scores[1:]])),
                              "spread": float(state.spread.mean())})
        state.mean = p.keep * state.mean + (1.0 - p.keep) * elite.mean(axis=0)
        state.spread = np.maximum(p.keep * state.spread + (1.0 - p.keep) * elite.std(axis=0), p.sigma_min)
        state.generation = g + 1
        ac.linear[:] = state.mean
        if on_generation is not None:
            on_generation(state)
    ac.linear[:] = state.mean
    return state
