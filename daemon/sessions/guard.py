"""The learning session's guard: learning on the robot keeps what it started with.

Sec. 3.4's schedule (sigma1 = 0.3, alpha = 0.05) can take a working controller apart before it
improves it, and on a real robot every fall is wear. The guard watches the session's rolling
stand-up rate, the share of the last `window` trials that stood, and:

- keeps the best weights seen: at first the weights the session started from, credited with the
  first full window's rate (those trials were run by them, learning); afterwards the weights at
  the end of any window whose rate beats the best rate so far;
- falls back to them when the rate drops more than `margin` below the best rate, once the best
  window holds at least `min_stand_ups` stand-ups (fewer is luck, not a controller to keep: from
  scratch, one lucky stand-up in a window of 5 made the best, and fallback after fallback to
  those weights shrank the exploration to nothing, so the session learned nothing more): the learner's
  networks, linear terms, action values and velocity memories become the best's again (the
  session's trial and stand-up counts and the random stream go on), the exploration is
  multiplied by `shrink` (0: learning goes on without it): the noise on the outputs (sigma1,
  sigma2 of eq. 3.21) and the linear term's spread (4.41, the cross-entropy method's: what takes
  a learned stand-up apart on the robot when it explores at training's size), `shrink` to the
  power of the fallbacks since the best was seen; the window starts afresh, so the next
  judgement is of the restored weights;
- drops a best that does not stand again: when the restored weights' own window (the first full
  one after a fallback) stands fewer than `min_stand_ups` times for `drop_after` fallbacks in a
  row, the best was luck too (from scratch, two lucky stand-ups in 5 made one, and 34 fallbacks
  to it shrank the exploration to nothing while it never stood again). The session then learns
  on from the weights it has, the exploration given back (the schedule's noise, the best's
  spread), and the next full window is a fresh start rate. A transferred session's best stands
  again when restored (4 of 5 where it fell back), so this never drops it;
- at the session's end installs the best weights if the last window fell below the best rate.

Each decision is returned as a dict the session puts in the trial's row (trials.jsonl), and so
in the Zenoh `trial` stream and the Rerun recording's trials/ entities.

Pure logic on the agent, no I/O: the state copies run on the control thread between trials
(learning.hierarchy.agent_state, as a checkpoint).
"""

from __future__ import annotations

import dataclasses
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from standup.learning.hierarchy import HierarchicalAgent, agent_state, restore_agent, with_learning_params
from standup.learning.noise import NoiseSchedule


@dataclass
class Decision:
    """What the guard did after a trial: `info` for the trial's row; `agent`, when it fell back,
    the learner to drive with from now on."""

    info: dict[str, Any]
    agent: HierarchicalAgent | None = None


class SessionGuard:
    """Args: window: trials in the rolling stand-up rate. margin: fall back when the rate is
    more than this below the best (0-1). shrink: the noise's factor at each fallback (0-1).
    min_stand_ups: the stand-ups the best window must hold before the guard falls back to it
    (0..window; 1 falls back to any best). drop_after: the restored best's windows in a row that
    stand fewer than `min_stand_ups` times before it is dropped (0: never)."""

    def __init__(self, window: int, margin: float, shrink: float, min_stand_ups: int = 2,
                 drop_after: int = 3) -> None:
        if window < 1 or not 0.0 <= margin <= 1.0 or not 0.0 <= shrink <= 1.0 \
                or not 0 <= min_stand_ups <= window or drop_after < 0:
            raise ValueError(f"SessionGuard: expected window >= 1, margin and shrink in [0, 1], "
                             f"min_stand_ups in [0, window], drop_after >= 0, got {window}, {margin}, "
                             f"{shrink}, {min_stand_ups}, {drop_after}")
        self.window, self.margin, self.shrink, self.min_stand_ups = window, margin, shrink, min_stand_ups
        self.drop_after = drop_after
        self.outcomes: deque[bool] = deque(maxlen=window)
        self.best_rate: float | None = None
        self.best_trial = 0                     # the session trial count the best weights had
        self.best_fallbacks = 0                 # `shrinks` when the best weights were seen
        self.best: tuple[dict, dict[str, np.ndarray]] | None = None
        self.fallbacks = 0                      # in the session
        self.shrinks = 0                        # fallbacks since the last drop: the noise's power of shrink
        self.luckless = 0                       # restored windows in a row that did not stand again
        self.restored = False                   # is the window being filled the restored weights' first
        self.noise: NoiseSchedule | None = None  # the session's own, given back at a drop

    def start(self, agent: HierarchicalAgent) -> None:
        """The session begins: the weights it starts from are the first best."""
        self.best = agent_state(agent)
        self.best_trial = agent.trials
        self.noise = agent.params.noise

    def resume(self, agent: HierarchicalAgent, rows: list[dict[str, Any]],
               best: tuple[dict, dict[str, np.ndarray]] | None, ended_on_best: bool = False) -> None:
        """A resumed session: the guard as it was at the checkpoint `agent` was read from.
        `rows`: the session's trial rows up to it (trials.jsonl), whose "guard" entries give
        the best rate, its trial and the fallbacks (so the noise keeps its shrink), and whose
        outcomes since the last fallback refill the window. `best`: the best weights
        (best.npz, or the source's when no window beat the start); None: the checkpoint's.
        `ended_on_best`: the run before ended by installing the best weights (summary.json),
        which emptied the window. The agent's noise is shrunk as the fallbacks before left it
        (call after the session's own learning parameters are applied)."""
        self.best = best if best is not None else agent_state(agent)
        self.best_trial = agent.trials
        self.noise = agent.params.noise
        self.outcomes.clear()
        start_trial = 0                          # the trial the first best (the start's, a drop's) had
        for row in rows:
            self.outcomes.append(row.get("outcome") == "stood")
            g = row.get("guard") or {}
            event = g.get("event")
            if event in ("start rate", "best"):
                self.best_rate = float(g["rate"])
                self.best_trial = int(g.get("trial", start_trial))
                self.best_fallbacks, self.luckless, self.restored = self.shrinks, 0, False
            elif event == "fallback":
                self.fallbacks += 1
                self.shrinks += 1
                self.luckless = int(g.get("luckless", 0))
                self.restored = True
                self.outcomes.clear()
            elif event == "drop best":
                start_trial = self.best_trial = int(g["trial"])
                self.best_rate, self.best_fallbacks, self.shrinks, self.luckless = None, 0, 0, 0
                self.restored = False
                self.outcomes.clear()
            elif self.rate is not None:
                self.restored = False
        if ended_on_best:
            self.outcomes.clear()
        if self.shrinks:
            scale_noise(agent, self.noise_scale)

    @property
    def noise_scale(self) -> float:
        """The noise's factor now, against the session's schedule."""
        return self.shrink ** self.shrinks

    @property
    def rate(self) -> float | None:
        """The rolling stand-up rate, once the window is full."""
        return sum(self.outcomes) / self.window if len(self.outcomes) == self.window else None

    def after_trial(self, agent: HierarchicalAgent, stood: bool) -> Decision | None:
        self.outcomes.append(stood)
        rate = self.rate
        if rate is None:
            return None
        restored, self.restored = self.restored, False
        if self.best_rate is None:               # the first full window: the start's own rate
            self.best_rate = rate
            return Decision({"event": "start rate", "rate": rate, "window": self.window})
        if rate > self.best_rate:
            self.best_rate, self.best, self.best_trial = rate, agent_state(agent), agent.trials
            self.best_fallbacks, self.luckless = self.shrinks, 0
            return Decision({"event": "best", "rate": rate, "trial": agent.trials})
        if rate < self.best_rate - self.margin and self.armed:
            stood = round(rate * self.window)
            self.luckless = self.luckless + 1 if restored and stood < self.min_stand_ups else 0
            if self.drop_after and self.luckless >= self.drop_after:
                return self._drop(agent, rate)
            return self._fall_back(agent, rate, "fallback")
        return None

    @property
    def armed(self) -> bool:
        """Is the best worth falling back to: did its window stand `min_stand_ups` times?"""
        return self.best_rate is not None and round(self.best_rate * self.window) >= self.min_stand_ups

    def finish(self, agent: HierarchicalAgent) -> Decision | None:
        """The session ends (between trials): the best weights, if the last window fell below."""
        rate = self.rate
        if self.best_rate is None or rate is None or rate >= self.best_rate or not self.armed:
            return None
        return self._fall_back(agent, rate, "end on best")

    def _fall_back(self, agent: HierarchicalAgent, rate: float, event: str) -> Decision:
        meta, arrays = self.best
        new = restore_agent(agent.params, meta, arrays)
        new.trials, new.successes, new.rng, new.frozen = agent.trials, agent.successes, agent.rng, agent.frozen
        self.outcomes.clear()
        info = {"event": event, "rate": rate, "best_rate": self.best_rate, "best_trial": self.best_trial}
        if event == "fallback":
            self.fallbacks += 1
            self.shrinks += 1
            self.restored = True
            scale_noise(new, self.shrink)
            # the best's spread, as explored when it was seen, shrunk once a fallback since
            for m in new.modules.values():
                m.ac.linear_spread *= self.shrink ** (self.shrinks - self.best_fallbacks)
            info |= {"fallbacks": self.fallbacks, "noise_scale": self.noise_scale, "luckless": self.luckless}
        return Decision(info, new)

    def _drop(self, agent: HierarchicalAgent, rate: float) -> Decision:
        """The best did not stand again: forget it, learn on from `agent` with the exploration
        given back (the session's noise, the best's spread as explored when it was seen)."""
        info = {"event": "drop best", "rate": rate, "best_rate": self.best_rate, "best_trial": self.best_trial,
                "luckless": self.luckless, "trial": agent.trials}
        if self.noise is not None:
            with_learning_params(agent, noise=self.noise)
        best = restore_agent(agent.params, *self.best).modules
        for cell, m in agent.modules.items():
            if cell in best:
                m.ac.linear_spread[:] = best[cell].ac.linear_spread
        self.best, self.best_trial = agent_state(agent), agent.trials
        self.best_rate, self.best_fallbacks, self.shrinks, self.luckless = None, 0, 0, 0
        self.outcomes.clear()
        return Decision(info, agent)


def scale_noise(agent: HierarchicalAgent, factor: float) -> None:
    """The exploration noise of eq. 3.21 (sigma1, sigma2) times `factor`: a fallback's shrink."""
    n = agent.params.noise
    with_learning_params(agent, noise=dataclasses.replace(n, sigma1=n.sigma1 * factor, sigma2=n.sigma2 * factor))
