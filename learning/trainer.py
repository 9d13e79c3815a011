"""Trials of an agent on an environment (learning.episode.Environment), counted and recorded."""

from __future__ import annotations

from typing import Callable

from standup.learning.episode import Environment, Observation
from standup.learning.hierarchy import HierarchicalAgent, TrialRecord


def run_trial(agent: HierarchicalAgent, env: Environment,
              on_step: Callable[[Observation], None] | None = None) -> TrialRecord:
    """One trial from the lying robot to its end; the agent learns on the way. `on_step` sees
    every observation, the first (the reset's) included."""
    obs = env.reset()
    if on_step is not None:
        on_step(obs)
    cmd = agent.start_trial(obs)
    while cmd is not None:
        obs = env.advance(cmd)
        if on_step is not None:
            on_step(obs)
        cmd = agent.step(obs)
    return agent.record


def train(agent: HierarchicalAgent, env: Environment, max_trials: int, stop_after_successes: int | None = None,
          on_trial: Callable[[TrialRecord], None] | None = None) -> list[TrialRecord]:
    """Up to `max_trials` trials; stop early after `stop_after_successes` stand-ups (sec. 3.3.1
    counts trials to the 10th success)."""
    records = []
    for _ in range(max_trials):
        rec = run_trial(agent, env)
        records.append(rec)
        if on_trial is not None:
            on_trial(rec)
        if stop_after_successes is not None and agent.successes >= stop_after_successes:
            break
    return records
