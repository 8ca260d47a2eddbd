"""How many queries each RLHF round asks (docs/algorithm.md#schedule)."""

from __future__ import annotations

import math

import numpy as np

SCHEDULES = ("hyperbolic", "constant", "inverse_quadratic")


def query_schedule(total_queries: int, rounds: int, initial_fraction: float = 0.1,
                   kind: str = "hyperbolic") -> list[int]:
    """Queries per round: ``⌊initial_fraction·total_queries⌋`` in round 0, the rest spread over rounds 1…K.

    Round k ≥ 1 gets weight ``1/(1+t)`` (hyperbolic), ``1`` (constant) or ``1/(1+t)²`` (inverse_quadratic) with
    ``t = (k−1)/(K−1)``; counts are rounded by largest remainders so that they sum to ``total_queries`` exactly.
    With the report's 400 queries and 21 rounds this gives 40, 26, 25, 23, …, 13.

    Args:
        total_queries: all queries of the run. rounds: rounds including round 0 (the report: 21).
        initial_fraction: share of round 0. kind: one of :data:`SCHEDULES`.

    Raises:
        ValueError: for a bad kind, fewer than one round, a negative total or a fraction outside [0, 1].
    """
    if kind not in SCHEDULES:
        raise ValueError(f"unknown schedule {kind!r}; allowed: {', '.join(SCHEDULES)}")
    total = total_queries
    if rounds < 1 or total < 0 or not 0.0 <= initial_fraction <= 1.0:
        raise ValueError(
            f"need rounds ≥ 1, total ≥ 0 and 0 ≤ initial_fraction ≤ 1; got rounds={rounds}, total={total}, "
            f"initial_fraction={initial_fraction}"
        )
    if rounds == 1:
        return [total]
    first = math.floor(initial_fraction * total)
    rest, k = total - first, rounds - 1
    t = np.arange(k) / max(k - 1, 1)
    weights = {"hyperbolic": 1 / (1 + t), "constant": np.ones(k), "inverse_quadratic": 1 / (1 + t) ** 2}[kind]
    quota = weights / weights.sum() * rest
    counts = np.floor(quota).astype(int)
    order = np.argsort(-(quota - counts), kind="stable")
    counts[order[: rest - counts.sum()]] += 1
    return [first, *counts.tolist()]
