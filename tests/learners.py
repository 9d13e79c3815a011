"""Helpers that drive a learner's parts directly in tests."""

import numpy as np


def equal_generations(ac, rng, generations: int) -> None:
    """`generations` full cross-entropy generations of `ac`'s linear term (learning.actor_critic)
    whose options all drove the mean (zero exploration) and scored alike: the elite's spread is
    0, so each step shrinks the spread toward its floor."""
    for _ in range(generations * ac.params.linear_population):
        ac.reset(np.zeros(len(ac.actor.params.mu)), rng)          # the lower state, all zeros
        ac._explored, ac._drawn = True, np.zeros_like(ac.linear)
        ac.end_option(1.0)
