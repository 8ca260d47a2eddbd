"""The walk over the tree of episodes of one task (:mod:`bridge.sim.search` says what it answers, and why exactly).

:class:`TreeWalk` expands a state by stepping each of its valid directions on a :meth:`BridgeSim.copy` of it,
and records every episode that ends: the fewest-block success and, under a linear reward θ, the best return.

How the walk goes: best-first towards the other support (the state whose regions are closest first) until
it meets a success or has taken ``best_first_nodes`` steps, then depth-first over everything that is left,
closest child first. A node is one :meth:`BridgeSim.step` (the whole tree of gap 7 on the report's layout,
μ 0.7, has 13 528). When ``node_budget`` steps are spent first, :meth:`TreeWalk.run` returns ``False`` and
the walk holds the best found so far.

A state is expanded only while one of its descendants could still improve on what has been found
(:meth:`TreeWalk.worth_expanding`): fewer blocks than the best success, or a return above the best by more
than :data:`OPTIMUM_TOLERANCE` by the bound of :class:`~bridge.sim.return_bound.ReturnBound`.
"""

from __future__ import annotations

import heapq
import itertools
import math
from typing import Callable

import numpy as np

from bridge.sim import lattice as L
from bridge.sim.return_bound import ReturnBound
from bridge.sim.simulator import BridgeSim

# The full tree of any layout of the default task has under 17 000 nodes; a million leaves room for larger tasks.
DEFAULT_NODE_BUDGET = 1_000_000
# Best-first keeps every open state in memory (~16 kB each); after this many steps the walk goes depth-first.
BEST_FIRST_NODES = 1_000
# A subtree is skipped when its bound exceeds the best return by no more than this (float rounding).
OPTIMUM_TOLERANCE = 1e-9


class OutOfBudget(Exception):
    """The node budget ran out."""


class TreeWalk:
    """One search of one task: the incumbents, the counters and the two phases.

    Args:
        root: the task's first state (an empty layout, with the :class:`StabilityCache` the walk shares).
        theta: the linear reward whose best return to find, or ``None`` (only the fewest blocks).
        gamma: the return's discount.
        node_budget: the most simulator steps.
        first_success_only: stop expanding at the first success (enough to know a layout is bridged).
        allowed: ``allowed(state, direction)``: a rule every construction keeps to, or ``None``.
    """

    def __init__(self, root: BridgeSim, theta: np.ndarray | None, gamma: float, node_budget: int,
                 first_success_only: bool = False, allowed: Callable[[BridgeSim, int], bool] | None = None):
        self.root, self.theta, self.gamma, self.node_budget = root, theta, gamma, node_budget
        self.first_success_only, self.allowed = first_success_only, allowed
        self.bound = None if theta is None else ReturnBound(theta, gamma, root.max_blocks, root.gap)
        self.nodes = 0
        self.fewest: tuple[int, ...] | None = None
        self.best_return, self.best_directions = -math.inf, ()
        self._ticket = itertools.count()  # heap tie-breaker: states themselves do not compare

    # -------------------------------------------------------------- one state
    def worth_expanding(self, sim: BridgeSim, return_so_far: float) -> bool:
        """Could a descendant of ``sim`` improve on what has been found? (The pruning rule.)"""
        if self.fewest is None:
            return True
        if self.first_success_only:
            return False
        if sim.num_blocks + 1 < len(self.fewest):
            return True
        return self.bound is not None and self.bound.of(sim, return_so_far) > self.best_return + OPTIMUM_TOLERANCE

    def children(self, sim: BridgeSim, return_so_far: float) -> list[tuple[BridgeSim, float]]:
        """Step every valid direction of ``sim``; record the ended episodes, return the others closest first."""
        discount = self.gamma ** sim.num_actions
        open_states = []
        for d in np.flatnonzero(sim.valid_directions()):
            if self.allowed is not None and not self.allowed(sim, int(d)):
                continue
            if self.nodes >= self.node_budget:
                raise OutOfBudget
            self.nodes += 1
            child = sim.copy()
            step = child.step(int(d))
            value = return_so_far
            if self.theta is not None:
                value += discount * float(np.dot(self.theta, step.features))
            if child.done:
                self._record(child, value)
            else:
                open_states.append((child, value))
        open_states.sort(key=lambda state: _closeness(state[0]))  # stable: ties keep direction order
        return open_states

    def _record(self, sim: BridgeSim, value: float) -> None:
        if sim.success and (self.fewest is None or sim.num_blocks < len(self.fewest)):
            self.fewest = tuple(sim.directions)
        if self.theta is not None and value > self.best_return:
            self.best_return, self.best_directions = value, tuple(sim.directions)

    # -------------------------------------------------------------- the two phases
    def run(self, best_first_nodes: int) -> bool:
        """Walk the tree; ``True`` when it was walked to the end (the answers are proved)."""
        try:
            frontier = self._best_first(best_first_nodes)
            for _, _, _, sim, value in sorted(frontier):
                self._depth_first(sim, value)
        except OutOfBudget:
            return False
        return True

    def _best_first(self, step_limit: int) -> list:
        """Expand the open state closest to the other support until a success or ``step_limit`` steps.

        Returns the open states left (heap entries), which the depth-first phase finishes.
        """
        heap = [(_closeness(self.root), 0, next(self._ticket), self.root, 0.0)]
        while heap and self.fewest is None and self.nodes < step_limit:
            _, _, _, sim, value = heapq.heappop(heap)
            if not self.worth_expanding(sim, value):
                continue
            for child, child_value in self.children(sim, value):
                # Closest first; among equals the deepest, so that the search dives towards a success.
                heapq.heappush(heap, (_closeness(child), -child.num_blocks, next(self._ticket), child, child_value))
        return heap

    def _depth_first(self, start: BridgeSim, start_value: float) -> None:
        """Walk the subtree of ``start`` to its end, except the states not worth expanding."""
        stack = [(start, start_value)]
        while stack:
            sim, value = stack.pop()
            if self.worth_expanding(sim, value):
                stack.extend(reversed(self.children(sim, value)))  # the closest child is expanded first


def _closeness(sim: BridgeSim) -> tuple[float, float]:
    """How near a state is to bridging: the regions' distance, then the last block's centre to the left
    support's inner corner (the distance alone ties for long stretches, e.g. along the top of a small gap)."""
    if not sim.offsets:
        return sim.min_dist, math.inf
    x, y = L.hexagon_centre(*sim.offsets[-1])
    return sim.min_dist, math.hypot(x - (sim.right_support_x - sim.gap), y)
