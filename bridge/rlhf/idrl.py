"""Information-directed reward learning (IDRL, Lindner et al. 2021) as a query strategy (``query=idrl``;
docs/algorithm.md#information-directed-idrl): the pairs whose labels tell most about which of the constructions
that could be best is best. Only the candidates and the ensemble are read, never θ* or the search.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import torch

from bridge.rlhf.preferences import EpisodeBatch
from bridge.rlhf.queries import _ensemble_error, _ScoredQuery


# The variance of a label's noise on the logit of the Bradley–Terry model: the logistic distribution's, π²/3.
LOGISTIC_VARIANCE = math.pi ** 2 / 3


class IDRLQuery(_ScoredQuery):
    """Information-directed reward learning (IDRL, Lindner et al. 2021): the pairs whose labels tell most about
    which of the constructions that could be best is best, not about the reward everywhere.

    The ensemble stands for the posterior over rewards, as it does for the other strategies here (the paper's
    is a Gaussian process): member m's discounted returns ``G_m`` of the candidate episodes are its samples, and
    their covariance over the members, as a Gaussian, is what is uncertain. A query at a time:

    1. the plausibly optimal candidates: of each gap's candidate episodes, every member's best (the paper's
       candidate policies; a construction here is an episode, and a gap's layouts share its candidates);
    2. of the plausibly optimal pairs of a gap, the one whose return difference ``Δ = G(a) − G(b)`` is most
       uncertain (largest posterior variance);
    3. the candidate pair ``q = (i, j)`` whose label tells most about ``Δ``: the label observes the logit
       ``d_q = G(i) − G(j)`` with the logistic noise of the Bradley–Terry model (variance π²/3), and the
       information gain ``I(Δ; y_q) = −½ log(1 − Cov(Δ, d_q)² / (Var Δ · (Var d_q + π²/3)))`` is largest;
    4. the posterior's covariance is conditioned on that observation (the label's value is not needed to choose,
       only to fit), and the next query is chosen the same way, so that a batch does not ask the same thing twice.

    When no gap has two plausibly optimal candidates (the members agree on every gap's best), step 3 asks where
    ``d_q`` itself is most uncertain. Only the candidates and the ensemble are read: no tree, no θ*.

    Args:
        oversampling: candidate pairs per query (``2·oversampling·n`` episodes, paired off at random).

    Attributes:
        default_ensemble: ten members (a covariance of three samples has rank two). statistics: besides the
            members' spread, ``plausible_optima`` (how many distinct candidates some member ranks first in its gap)
            and ``delta_variance_reduction`` (the share of the first Δ's variance the chosen labels explain).

    Raises:
        ValueError: for ``oversampling < 1``; in ``select``, for an ensemble of fewer than two members.
    """

    default_ensemble = 10

    def select(self, episodes, n, ensemble, gamma, rng):
        if len(ensemble.members) < 2:
            raise ValueError(_ensemble_error(len(ensemble.members)))
        pairs = self.candidates(len(episodes), rng)
        self.statistics = {}
        if n <= 0 or not pairs:
            return []
        batch = EpisodeBatch.of(list(episodes), gamma, ensemble.needs_observations)
        returns = ensemble.member_returns(batch).double().numpy()  # (M, E)
        gaps = np.array([e.gap for e in episodes])
        chosen, first_delta, explained = information_directed(returns, gaps, pairs, n)
        probabilities = torch.sigmoid(torch.from_numpy(
            returns[:, [i for i, _ in pairs]] - returns[:, [j for _, j in pairs]])).float()
        self._measure(probabilities, torch.as_tensor(chosen))
        self.statistics.update({"plausible_optima": float(len(plausible_optima(returns, gaps))),
                                "delta_variance_reduction": explained})
        return [pairs[k] for k in chosen]


def plausible_optima(returns: np.ndarray, gaps: np.ndarray) -> dict[int, list[int]]:
    """Per gap, the distinct candidates that some member ranks first among the gap's (``returns``: ``(M, E)``)."""
    out = {}
    for gap in np.unique(gaps):
        mine = np.flatnonzero(gaps == gap)
        out[int(gap)] = sorted({int(mine[np.argmax(r[mine])]) for r in returns})
    return out


def information_directed(returns: np.ndarray, gaps: np.ndarray, pairs: Sequence[tuple[int, int]], n: int,
                         noise: float = LOGISTIC_VARIANCE) -> tuple[list[int], float, float]:
    """IDRL's greedy choice of ``n`` of ``pairs`` (:class:`IDRLQuery`): indices into ``pairs``, the first Δ's prior
    variance and the share of it that the chosen labels explain.

    The covariance of the members' returns is ``Aᵀ S A`` with ``A`` the centred returns ``(M, E)`` and ``S = I/M``
    before any label; conditioning on a label's logit keeps that form (``S`` is updated, ``M × M``).
    """
    members = returns.shape[0]
    centred = returns - returns.mean(0, keepdims=True)
    queries = np.stack([centred[:, i] - centred[:, j] for i, j in pairs], axis=1)  # (M, Q): each label's logit
    optima = [(a, b) for group in plausible_optima(returns, gaps).values()
              for x, a in enumerate(group) for b in group[x + 1:]]
    directions = np.stack([centred[:, a] - centred[:, b] for a, b in optima], axis=1) if optima else None
    s = np.eye(members) / members
    chosen, open_ = [], np.ones(len(pairs), dtype=bool)
    first_variance = explained_variance = None
    for _ in range(min(n, len(pairs))):
        sq = s @ queries
        query_variance = np.einsum("mq,mq->q", queries, sq)
        if directions is not None:
            delta_variance = np.einsum("md,md->d", directions, s @ directions)
            v = directions[:, int(np.argmax(delta_variance))]
            covariance = v @ sq
            score = covariance ** 2 / (float(delta_variance.max()) * (query_variance + noise) + 1e-300)
            if first_variance is None:
                first_variance, first_direction = float(delta_variance.max()), v
        else:
            score = query_variance / (query_variance + noise)
        score = np.where(open_, score, -np.inf)
        k = int(np.argmax(score))
        chosen.append(k)
        open_[k] = False
        u = sq[:, k]
        s = s - np.outer(u, u) / (query_variance[k] + noise)
    if first_variance:
        explained_variance = 1 - float(first_direction @ s @ first_direction) / first_variance
    return chosen, float(first_variance or 0.0), float(explained_variance if explained_variance is not None else 0.0)
