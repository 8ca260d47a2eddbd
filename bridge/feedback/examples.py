"""Pairs of real episodes to queue when there is no RLHF run: for the page's tests, benchmark and screenshots."""

from __future__ import annotations

import numpy as np

from bridge.sim import BridgeSim, play_random_episode
from bridge.sim.episode import Episode


def arch_episode() -> Episode:
    """The three-block arch over gap 1: a success in three actions."""
    sim = BridgeSim(gap=1)
    for direction in (1, 2, 3):
        sim.step(direction)
    return Episode.from_sim(sim)


def random_episode(gap: int, rng: np.random.Generator) -> Episode:
    """One episode of uniformly random valid play on ``gap``."""
    sim = BridgeSim(gap=gap)
    play_random_episode(sim, rng)
    return Episode.from_sim(sim)


def example_pairs(
    count: int, rng: np.random.Generator, gaps: tuple[int, ...] = (1, 2, 3, 4)
) -> list[tuple[Episode, Episode]]:
    """``count`` pairs of distinct episodes on the same gap, the first the arch against random play.

    The episodes come from a pool of at most about 24, so that thousands of pairs cost little to make.
    """
    per_gap = max(2, min(count, 24) // len(gaps))
    pool = {gap: [random_episode(gap, rng) for _ in range(per_gap)] for gap in gaps}
    if 1 in pool:
        pool[1][0] = arch_episode()
    pairs = [(pool[1][0], pool[1][1])] if 1 in pool and count else []
    while len(pairs) < count:
        episodes = pool[gaps[len(pairs) % len(gaps)]]
        i, j = rng.choice(len(episodes), size=2, replace=False)
        pairs.append((episodes[i], episodes[j]))
    return pairs
