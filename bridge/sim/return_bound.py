"""An upper bound on the return of any continuation of a state: what lets the exact search prune (tree_walk.py)."""

from __future__ import annotations

import bisect

import numpy as np

from bridge.sim.features import failed_action_features, feature_vector
from bridge.sim.simulator import BridgeSim

# A placement that touches all six faces leaves no valid direction, so it ends the episode (boxed in).
MAX_SIDES, MAX_SIDES_OPEN = 6, 5


class ReturnBound:
    """An upper bound on the return of any continuation of a state, for a linear reward θ and discount γ.

    An action's features range over a finite set: a placement that does not end the episode has
    ``action = 1``, ``closer ∈ {−1, 0, 1}``, ``1 ≤ sides ≤ 5`` (six faces in contact leave no valid direction),
    ``opposing ∈ {0, 1}``; a successful or boxed-in placement has up to six sides and ``success`` or
    ``failure`` = 1; an action that fails before placing has ``(1, 0, 0, 1, 0, 0)``. After ``n`` blocks at
    most ``max_blocks − n`` actions follow, and the last possible one fails (block cap). ``closer = +1``
    needs a strictly smaller corner-to-corner distance between the regions, and squared distances are
    integers ``a² + ab + b²``, so at most as many ``+1`` actions follow as there are such integers below
    the current squared distance. The bound is the best return of an episode free of every other rule
    (a small dynamic programme over actions left and ``+1`` actions left).

    Args:
        theta: the reward's six coefficients.
        gamma: the discount, in (0, 1].
        max_blocks: the task's block cap.
        gap: the task's gap (the regions' distance starts there and never grows).
    """

    def __init__(self, theta: np.ndarray, gamma: float, max_blocks: int, gap: int):
        self.gamma = gamma
        def value(**features: float) -> float:
            return float(np.dot(theta, feature_vector(action=1.0, **features)))

        open_step = {c: max(value(closer=c, sides=s, opposing=o) for s in (1, MAX_SIDES_OPEN) for o in (0, 1))
                     for c in (-1, 0, 1)}
        ending = {c: max(value(closer=c, sides=s, opposing=o, **{end: 1.0})
                         for s in (1, MAX_SIDES) for o in (0, 1) for end in ("success", "failure"))
                  for c in (-1, 0, 1)}
        failed = float(np.dot(theta, failed_action_features()))
        step_plus, step_other = open_step[1], max(open_step[0], open_step[-1])
        end_plus, end_other = ending[1], max(ending[0], ending[-1], failed)
        # best[r][k]: the best return of r actions at most, the last of which may only fail, with at most
        # k of them "closer = +1".
        best = [[failed] * (max_blocks + 1) for _ in range(max_blocks + 1)]
        for r in range(2, max_blocks + 1):
            for k in range(max_blocks + 1):
                options = [end_other, step_other + gamma * best[r - 1][k]]
                if k:
                    options += [end_plus, step_plus + gamma * best[r - 1][k - 1]]
                best[r][k] = max(options)
        self._best, self.max_blocks = best, max_blocks
        # Every squared corner distance a² + ab + b² up to gap² (a, b ≥ 0 write each one), sorted, 0 first.
        self._squares = sorted({a * a + a * b + b * b for a in range(gap + 1) for b in range(gap + 1)})

    def closer_steps_left(self, min_dist: float) -> int:
        """How many more times the regions' distance can drop strictly below ``min_dist``."""
        return bisect.bisect_left(self._squares, round(min_dist * min_dist))

    def of(self, sim: BridgeSim, return_so_far: float) -> float:
        """An upper bound on the return of any episode that continues ``sim`` (a state that has not ended)."""
        actions_left = self.max_blocks - sim.num_blocks
        closer = min(self.closer_steps_left(sim.min_dist), self.max_blocks)
        return return_so_far + self.gamma ** sim.num_actions * self._best[actions_left][closer]
