"""Verdicts of stability checks, kept so that an identical configuration is never solved twice."""

from __future__ import annotations

from typing import Hashable

from bridge.sim.physics import StabilityResult


class StabilityCache:
    """Verdicts of stability checks, keyed by everything the problem is built from.

    The problem is a deterministic function of the task settings that enter it (μ, solver path), the
    supports, the hexagons in placement order and who holds what (``BridgeSim.verdict_key`` builds that
    key), so an identical configuration gets the identical result without a new solve. Learning agents
    revisit the same early structures constantly, which makes this the largest single speed-up. Bounded:
    when full, it is emptied (cheaper than LRU bookkeeping on this hot path).

    Args:
        max_entries: the most results kept.

    Raises:
        ValueError: if ``max_entries`` < 1.
    """

    def __init__(self, max_entries: int = 200_000):
        if max_entries < 1:
            raise ValueError(f"max_entries must be ≥ 1, got {max_entries}")
        self.max_entries = max_entries
        self._results: dict = {}
        self.hits = self.misses = 0

    def get(self, key: Hashable) -> StabilityResult | None:
        """The stored result for ``key``, or ``None``."""
        result = self._results.get(key)
        if result is None:
            self.misses += 1
        else:
            self.hits += 1
        return result

    def put(self, key: Hashable, result: StabilityResult) -> None:
        """Store ``result`` under ``key``."""
        if len(self._results) >= self.max_entries:
            self._results.clear()
        self._results[key] = result

    def __len__(self) -> int:
        return len(self._results)


def new_cache(settings) -> StabilityCache | None:
    """A fresh cache to share among the episodes of one owner, or ``None`` when ``settings.cache`` is off."""
    return StabilityCache() if settings.cache else None
