"""Query strategies: which pairs of the round's episodes to ask about (rlhf.md §3).

Contract: ``episodes_needed(n)`` says how many episodes to generate for ``n`` queries; ``select`` returns
``n`` index pairs into them. Adding a strategy = one class here + one YAML in ``conf/query/``.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from bridge.rlhf.preferences import EpisodeBatch
from bridge.rlhf.reward_models import RewardEnsemble
from bridge.sim.episode import Episode


class QueryStrategy:
    """Base class: pairs drawn uniformly without replacement (each episode in at most one pair).

    Attributes:
        ensemble_size: reward models the strategy needs (``None``: whatever the reward model asks).
    """

    ensemble_size: int | None = None
    oversampling: float = 1.0

    def episodes_needed(self, n: int) -> int:
        """Episodes to generate for ``n`` queries."""
        return 2 * max(n, int(round(self.oversampling * n)))

    def candidates(self, count: int, rng: np.random.Generator) -> list[tuple[int, int]]:
        """Disjoint random pairs covering a shuffled list of ``count`` episodes."""
        order = rng.permutation(count)
        return [(int(order[2 * i]), int(order[2 * i + 1])) for i in range(count // 2)]

    def select(self, episodes: Sequence[Episode], n: int, ensemble: RewardEnsemble, gamma: float,
               rng: np.random.Generator) -> list[tuple[int, int]]:
        """``n`` pairs of indices into ``episodes``."""
        raise NotImplementedError


class RandomQuery(QueryStrategy):
    """Uniform pairs without replacement (the original drew pairs independently, reusing episodes)."""

    def select(self, episodes, n, ensemble, gamma, rng):
        return self.candidates(len(episodes), rng)[:n]


class _ScoredQuery(QueryStrategy):
    """Draw ``oversampling·n`` candidate pairs, keep the ``n`` with the highest score."""

    def __init__(self, oversampling: float = 2.0, ensemble_size: int = 3):
        if oversampling < 1:
            raise ValueError(f"oversampling must be ≥ 1, got {oversampling}")
        if ensemble_size < 2:
            raise ValueError(f"ensemble_size must be ≥ 2 to measure disagreement, got {ensemble_size}")
        self.oversampling, self.ensemble_size = float(oversampling), int(ensemble_size)

    def score(self, probabilities: torch.Tensor) -> torch.Tensor:
        """One score per candidate from the members' ``P_i(first ≻ second)``, shape ``(L, P)``."""
        raise NotImplementedError

    def select(self, episodes, n, ensemble, gamma, rng):
        pairs = self.candidates(len(episodes), rng)
        needs_obs = ensemble.needs_observations
        first = EpisodeBatch.of([episodes[i] for i, _ in pairs], gamma, needs_obs)
        second = EpisodeBatch.of([episodes[j] for _, j in pairs], gamma, needs_obs)
        scores = self.score(ensemble.preference_probabilities(first, second))
        best = torch.argsort(scores, descending=True, stable=True)[:n]
        return [pairs[int(k)] for k in best]


class DisagreementQuery(_ScoredQuery):
    """Highest variance across the ensemble of the predicted preference probability.

    (The original scored the spread of hard votes, which takes two values in practice; rlhf.md §3.)
    """

    def score(self, probabilities):
        return probabilities.var(0, unbiased=False)


class EntropyQuery(_ScoredQuery):
    """Highest entropy of the ensemble-mean preference probability."""

    def score(self, probabilities):
        p = probabilities.mean(0).clamp(1e-6, 1 - 1e-6)
        return -(p * p.log() + (1 - p) * (1 - p).log())
