"""Query strategies: which pairs of the round's episodes to ask about (docs/algorithm.md#query-strategies).

Contract: ``episodes_needed(n)`` says how many episodes to generate for ``n`` queries; ``select`` returns
``n`` index pairs into them (none for ``n = 0``: a round the schedule gives no query generates no episode and
asks nothing) and leaves in ``statistics`` what it measured of the ensemble on its candidates
(the loop logs it as ``queries/<name>``). Adding a strategy = one class here + one YAML in ``conf/query/``.
"""

from __future__ import annotations

from collections import Counter
from typing import Sequence

import numpy as np
import torch

from bridge.rlhf.preferences import EpisodeBatch
from bridge.rlhf.reward_models import RewardEnsemble, preference_variance
from bridge.sim.episode import Episode


def _ensemble_error(got, least: int = 2) -> str:
    if least < 2:
        return f"reward_model.ensemble_size={got}: allowed: ≥ {least}, or null (the query strategy's own)"
    return (f"reward_model.ensemble_size={got}: allowed: ≥ {least} for a query strategy that scores the ensemble's "
            f"disagreement (disagreement, entropy, info_gain, null: 3; idrl, null: 10), or query=random for one "
            f"reward model")


def ensemble_size(requested: int | None, query: "QueryStrategy") -> int:
    """The number of reward models: ``requested`` (``reward_model.ensemble_size``, the one key that sets it), or
    the strategy's own default when it is ``None`` (three for the strategies that score disagreement, ten for
    IDRL, one otherwise).

    Raises:
        ValueError: for fewer members than the strategy can score, naming the key.
    """
    size = query.default_ensemble if requested is None else int(requested)
    if size < query.min_ensemble:
        raise ValueError(_ensemble_error(size, query.min_ensemble))
    return size


def _check_oversampling(oversampling: float) -> None:
    if oversampling < 1:
        raise ValueError(f"query.oversampling must be ≥ 1, got {oversampling}")


class QueryStrategy:
    """Base class: pairs drawn uniformly without replacement (each episode in at most one pair).

    Attributes:
        default_ensemble: the reward models fitted when ``reward_model.ensemble_size`` is null (the one key that
            sets their number). min_ensemble: the fewest the strategy can score.
        statistics: what the last ``select`` measured: ``candidate_p_variance`` (the mean over the candidate
            pairs of the members' variance of ``P(σ¹ ≻ σ²)``) and ``chosen_p_variance`` (the same over the
            pairs chosen), for an ensemble of two or more members; empty otherwise.
    """

    default_ensemble: int = 1
    min_ensemble: int = 1
    oversampling: float = 1.0
    statistics: dict[str, float] = {}  # replaced by each select, never changed in place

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

    @staticmethod
    def probabilities(episodes: Sequence[Episode], pairs: Sequence[tuple[int, int]], ensemble: RewardEnsemble,
                      gamma: float) -> torch.Tensor:
        """The members' ``P_i(first ≻ second)`` on ``pairs``, shape ``(L, P)``."""
        needs_obs = ensemble.needs_observations
        first = EpisodeBatch.of([episodes[i] for i, _ in pairs], gamma, needs_obs)
        second = EpisodeBatch.of([episodes[j] for _, j in pairs], gamma, needs_obs)
        return ensemble.preference_probabilities(first, second)

    def _measure(self, probabilities: torch.Tensor, chosen: torch.Tensor) -> None:
        """Record the members' spread on the candidates (all columns) and on the chosen ones."""
        variance = preference_variance(probabilities)
        self.statistics = {"candidate_p_variance": float(variance.mean()),
                           "chosen_p_variance": float(variance[chosen].mean())}


class RandomQuery(QueryStrategy):
    """Uniform pairs without replacement (the original drew pairs independently, reusing episodes)."""

    def select(self, episodes, n, ensemble, gamma, rng):
        pairs = self.candidates(len(episodes), rng)[:n]
        self.statistics = {}
        if pairs and ensemble is not None and len(ensemble.members) > 1:
            self._measure(self.probabilities(episodes, pairs, ensemble, gamma), torch.arange(len(pairs)))
        return pairs


def outcome(episode: Episode) -> str:
    """How an episode ended, as the animation shows it: ``"bridged"``, or the simulator's reason for failing."""
    return "bridged" if episode.success else (episode.failure_reason or "failed")


class OutcomeQuery(QueryStrategy):
    """Pairs that show the round's rare outcomes first, then uniform pairs; no reward model is asked.

    The round's episodes are paired off into ``oversampling·n`` disjoint random candidates, as for the ensemble
    strategies. An episode's share is that of its gap's episodes that ended the same way (bridged, or the
    failure's reason); a candidate whose rarer episode's share is at most ``rare_share`` is rare. The rare
    candidates come first, the rarest first, and the rest of the ``n`` are the other candidates in their random
    order, as ``query=random`` would pair them. So a bridge that few of its gap's episodes reach is labelled in
    the round it happens, and so is a failure where most episodes bridge, while every gap keeps its share of the
    labels. Uniform pairs label a bridge that one episode in a hundred reaches once in fifty pairs; a teacher that
    ranks failures by how close the two sides came (``feedback=person``) gives a tower that has not yet spanned
    no credit until a bridge is labelled.

    Args:
        oversampling: candidate pairs per query (the round generates ``2·oversampling·n`` episodes; they only
            feed the choice of pairs, never the policy's replay buffer).
        rare_share: the largest share of its gap's episodes an outcome may have to be rare, in (0, 1].

    Attributes:
        statistics: besides the members' spread (for an ensemble), ``candidate_bridged`` and ``chosen_bridged``
            (the share of the candidates' and of the chosen pairs' episodes that bridged), ``chosen_rare`` (the
            share of the chosen pairs that were rare), and per gap ``candidate_bridges_gap<g>`` and
            ``chosen_bridges_gap<g>`` (how many of its candidate and chosen episodes bridged).

    Raises:
        ValueError: for ``oversampling < 1`` or ``rare_share`` outside (0, 1].
    """

    def __init__(self, oversampling: float = 10.0, rare_share: float = 0.1):
        _check_oversampling(oversampling)
        if not 0 < rare_share <= 1:
            raise ValueError(f"query.rare_share must be in (0, 1], got {rare_share}")
        self.oversampling, self.rare_share = float(oversampling), float(rare_share)

    @staticmethod
    def shares(episodes: Sequence[Episode]) -> np.ndarray:
        """Per episode, the share of its gap's episodes that ended as it did (smaller is rarer)."""
        endings = Counter((e.gap, outcome(e)) for e in episodes)
        per_gap = Counter(e.gap for e in episodes)
        return np.array([endings[e.gap, outcome(e)] / per_gap[e.gap] for e in episodes])

    def select(self, episodes, n, ensemble, gamma, rng):
        pairs = self.candidates(len(episodes), rng)
        share = self.shares(episodes)
        score = np.array([min(share[i], share[j]) for i, j in pairs])
        rare = np.flatnonzero(score <= self.rare_share)
        rare = rare[np.argsort(score[rare], kind="stable")]
        best = np.concatenate([rare, np.flatnonzero(score > self.rare_share)])[:n].astype(int)
        chosen = [pairs[k] for k in best]
        self.statistics = {}
        if chosen and ensemble is not None and len(ensemble.members) > 1:
            self._measure(self.probabilities(episodes, pairs, ensemble, gamma), torch.as_tensor(best))
        if chosen:
            bridged = np.array([e.success for e in episodes], dtype=float)
            gaps = np.array([e.gap for e in episodes])
            shown, labelled = np.ravel(pairs), np.ravel(chosen)
            self.statistics.update({"candidate_bridged": float(bridged[shown].mean()),
                                    "chosen_bridged": float(bridged[labelled].mean()),
                                    "chosen_rare": float(np.mean(score[best] <= self.rare_share))})
            for gap in np.unique(gaps):
                self.statistics[f"candidate_bridges_gap{gap}"] = float(bridged[shown][gaps[shown] == gap].sum())
                self.statistics[f"chosen_bridges_gap{gap}"] = float(bridged[labelled][gaps[labelled] == gap].sum())
        return chosen


class _ScoredQuery(QueryStrategy):
    """Draw ``oversampling·n`` candidate pairs, keep the ``n`` with the highest score (of an ensemble: three
    members unless ``reward_model.ensemble_size`` says otherwise; the report: 3, its outlook suggests 10).

    Raises:
        ValueError: for ``oversampling < 1``; in ``select``, for an ensemble of fewer than two members.
    """

    default_ensemble = 3
    min_ensemble = 2

    def __init__(self, oversampling: float = 2.0):
        _check_oversampling(oversampling)
        self.oversampling = float(oversampling)

    def score(self, probabilities: torch.Tensor) -> torch.Tensor:
        """One score per candidate from the members' ``P_i(first ≻ second)``, shape ``(L, P)``."""
        raise NotImplementedError

    def select(self, episodes, n, ensemble, gamma, rng):
        if len(ensemble.members) < 2:
            raise ValueError(_ensemble_error(len(ensemble.members)))
        pairs = self.candidates(len(episodes), rng)
        if n <= 0 or not pairs:  # a round that asks nothing (its schedule gave it no query): nothing to score
            self.statistics = {}
            return []
        probabilities = self.probabilities(episodes, pairs, ensemble, gamma)
        best = torch.argsort(self.score(probabilities), descending=True, stable=True)[:n]
        self._measure(probabilities, best)
        return [pairs[int(k)] for k in best]


class DisagreementQuery(_ScoredQuery):
    """Highest variance across the ensemble of the predicted preference probability.

    (The original scored the spread of hard votes, which takes two values in practice; docs/algorithm.md#disagreement.)
    """

    def score(self, probabilities):
        return preference_variance(probabilities)


def binary_entropy(p: torch.Tensor) -> torch.Tensor:
    """``H(p)`` in nats of a yes/no answer given with probability ``p``."""
    p = p.clamp(1e-6, 1 - 1e-6)
    return -(p * p.log() + (1 - p) * (1 - p).log())


class EntropyQuery(_ScoredQuery):
    """Highest entropy of the ensemble-mean preference probability."""

    def score(self, probabilities):
        return binary_entropy(probabilities.mean(0))


class InfoGainQuery(_ScoredQuery):
    """The pairs whose label would tell most about which member is right (BALD, Houlsby et al. 2011).

    The score is the mutual information between the label y and the member m, with the members equally likely:
    ``I(y; m) = H(mean_m P_m) − mean_m H(P_m)``. It is high where members are each sure and disagree, and low
    both where they agree and where every member is unsure (where entropy alone is highest: a label there
    tells the ensemble nothing it can act on).
    """

    def score(self, probabilities):
        return binary_entropy(probabilities.mean(0)) - binary_entropy(probabilities).mean(0)

