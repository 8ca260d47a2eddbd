"""Exact search over constructions: which layouts can be bridged, with how few blocks, and the best return.

A *task* is a gap, a layout (the column ``x`` of the right support, ``gap + 1 .. grid_size − 1``), μ and the
block cap. Every episode of a task is a path in one finite tree: the root is the empty layout, a node is the
state after an action, its children are the valid directions, and the block cap ends every path (at most
``max_blocks`` actions). :func:`solve_layout` walks that tree with the simulator's own :meth:`BridgeSim.step`
and stability verdicts and answers three questions:

- **fewest blocks**: the fewest hexagons of a successful construction (a success places one block per
  action, so it is also the fewest actions), with the directions of one such construction;
- **none**: a proof that no episode within the block cap succeeds;
- **optimum**: the best return ``Σ_t γ^t θ·φ_t`` of any episode under a linear reward θ (θ* by default,
  undiscounted), with the directions of one episode that reaches it.

How the walk goes: best-first towards the other support (the state whose regions are closest first) until
it meets a success or has taken ``best_first_nodes`` steps, then depth-first over everything that is left,
closest child first. A node is one :meth:`BridgeSim.step` (the whole tree of gap 7 on the report's layout,
μ 0.7, has 13 528). When ``node_budget`` steps are spent first, the answer is ``"undecided"`` and carries the
best found so far.

What is exact, and why:

- *Verdicts* are the simulator's: every state is reached by ``step`` on a :meth:`BridgeSim.copy` of its
  parent, and one :class:`StabilityCache` serves the whole walk. The cache is keyed by
  :meth:`BridgeSim.verdict_key` (the blocks in placement order and the holding), so it only returns the
  verdict of an identical problem; it saves the release check that all children of a state share. A
  construction reported here therefore replays to success in a fresh simulator, and ``"none"`` means that
  the simulator lets no episode of the task succeed.
- *Pruning* never hides a better answer. A state is expanded only if one of its descendants could still
  (a) succeed with fewer blocks than the best success so far (blocks only grow along a path), or (b) beat
  the best return so far by more than :data:`OPTIMUM_TOLERANCE`, by an upper bound on the return of any
  continuation (:class:`ReturnBound`). That bound follows from the task's rules alone: the features of an
  action take values in a known finite range, at most ``max_blocks − n`` actions follow a state of ``n``
  blocks, and "closer = +1" needs the regions' distance to drop strictly, which it can only do through the
  finitely many corner-to-corner distances below the current one (corners are lattice points, so every
  squared distance is an integer ``a² + ab + b²``).
- *Returns* are sums of floats in episode order; the optimum is exact up to that rounding.

Not exact: nothing else. The search assumes, as the simulator is, a deterministic task; ``"undecided"``
results are bounds, not answers (``fewest_blocks`` is then an upper bound and ``optimum`` a lower bound).
"""

from __future__ import annotations

import dataclasses
import functools
import heapq
import itertools
import math
import time
from typing import Callable, Sequence

import numpy as np

from bridge.sim import lattice as L
from bridge.sim.features import NUM_FEATURES, THETA_STAR
from bridge.sim.return_bound import ReturnBound
from bridge.sim.settings import TaskSettings
from bridge.sim.simulator import BridgeSim, replay
from bridge.sim.stability_cache import StabilityCache

SOLVED, NONE, UNDECIDED = "solved", "none", "undecided"
STATUSES = (SOLVED, NONE, UNDECIDED)
ALL_LAYOUTS, REPORT_LAYOUT = "all", "report"
LAYOUT_CHOICES = (ALL_LAYOUTS, REPORT_LAYOUT)

# The full tree of any layout of the default task has under 17 000 nodes; a million leaves room for larger tasks.
DEFAULT_NODE_BUDGET = 1_000_000
# Best-first keeps every open state in memory (~16 kB each); after this many steps the walk goes depth-first.
BEST_FIRST_NODES = 1_000
# A subtree is skipped when its bound exceeds the best return by no more than this (float rounding).
OPTIMUM_TOLERANCE = 1e-9


@dataclasses.dataclass(frozen=True)
class LayoutSolution:
    """What the search found for one task (a gap on one layout).

    Attributes:
        gap: the gap.
        right_support_x: the layout: the right support's column.
        status: ``"solved"`` (a successful construction exists, the fewest blocks and, if asked, the optimum
            are proved), ``"none"`` (no episode within the block cap succeeds; the optimum, if asked, is
            proved), or ``"undecided"`` (the node budget ran out first).
        fewest_blocks: hexagons in the fewest-block successful construction (``None``: none found).
        construction: its directions (empty if none was found).
        optimum: the best return of any episode under ``theta`` (``None`` if ``theta`` was not given, or if
            no episode ended within the node budget).
        optimum_directions: the directions of one episode that reaches it.
        theta: the linear reward of the optimum (``None``: not asked).
        gamma: its discount.
        nodes: simulator steps taken (nodes of the tree of episodes visited).
        seconds: wall-clock time of the search.
        settings: the task (``friction`` is the task's μ; the gap position is given by ``right_support_x``).
    """

    gap: int
    right_support_x: int
    status: str
    fewest_blocks: int | None
    construction: tuple[int, ...]
    optimum: float | None
    optimum_directions: tuple[int, ...]
    theta: tuple[float, ...] | None
    gamma: float
    nodes: int
    seconds: float
    settings: TaskSettings

    @property
    def solvable(self) -> bool:
        """True when a successful construction was found (for ``"undecided"`` too, if one was)."""
        return self.fewest_blocks is not None

    @property
    def is_report_layout(self) -> bool:
        """True for the report's layout (the right support in the last column)."""
        return self.right_support_x == report_layout(self.settings)

    def replay(self, directions: Sequence[int] | None = None) -> BridgeSim:
        """The fewest-block construction (or ``directions``) rebuilt in a fresh simulator, e.g. to draw it.

        Raises:
            ValueError: if there is no construction and no ``directions`` are given.
        """
        if directions is None:
            if not self.construction:
                raise ValueError(f"gap {self.gap} at x = {self.right_support_x} has no construction ({self.status})")
            directions = self.construction
        return replay(self.gap, directions, self.settings, right_support_x=self.right_support_x)

    def to_dict(self) -> dict:
        """JSON-ready form (the settings as their own dict)."""
        return {**dataclasses.asdict(self), "settings": self.settings.to_dict(),
                "construction": list(self.construction), "optimum_directions": list(self.optimum_directions),
                "theta": None if self.theta is None else list(self.theta)}


# ---------------------------------------------------------------------------------------------- layouts
def report_layout(settings: TaskSettings | None = None) -> int:
    """The report's layout: the right support in the last column (``gap_position="right"``)."""
    return (TaskSettings() if settings is None else settings).grid_size - 1


def layouts_of(gap: int, settings: TaskSettings | None = None, which: str = ALL_LAYOUTS) -> tuple[int, ...]:
    """The layouts of ``gap``: every column the right support fits in (``"all"``) or the report's (``"report"``).

    Raises:
        ValueError: for a gap that does not fit or an unknown ``which``.
    """
    settings = TaskSettings() if settings is None else settings
    gap = settings.check_gap(gap)
    if which == ALL_LAYOUTS:
        return tuple(range(gap + 1, settings.grid_size))
    if which == REPORT_LAYOUT:
        return (report_layout(settings),)
    raise ValueError(f"layouts must be one of {', '.join(LAYOUT_CHOICES)}; got {which!r}")


# ---------------------------------------------------------------------------------------------- search
class _OutOfBudget(Exception):
    """The node budget ran out."""


class _Walk:
    """One search of one task: the incumbents, the counters and the two phases."""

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
                raise _OutOfBudget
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
        except _OutOfBudget:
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


def solve_layout(
    gap: int,
    settings: TaskSettings | None = None,
    right_support_x: int | None = None,
    *,
    friction: float | None = None,
    theta: Sequence[float] | None = THETA_STAR,
    gamma: float = 1.0,
    node_budget: int = DEFAULT_NODE_BUDGET,
    best_first_nodes: int = BEST_FIRST_NODES,
    allowed: Callable[[BridgeSim, int], bool] | None = None,
) -> LayoutSolution:
    """Search one task for its fewest-block construction and, with ``theta``, its optimum return.

    Args:
        gap: the gap.
        settings: grid, block cap, μ and solver path (the report's task by default); its gap position and
            gaps are ignored.
        right_support_x: the layout, ``gap + 1 .. grid_size − 1``; default the report's (the last column).
        friction: the task's μ instead of ``settings.friction``.
        theta: a linear reward whose best return to find (θ* by default); ``None`` skips it, which is
            faster (only the fewest blocks, or the proof of none).
        gamma: the return's discount, in (0, 1] (1: undiscounted).
        node_budget: the most simulator steps before the answer is ``"undecided"``.
        best_first_nodes: steps of the best-first phase at most (then depth-first).
        allowed: ``allowed(state, direction)``: a rule the constructions keep to (e.g.
            :func:`bridge.sim.towers.no_starting_tower`); the answers are then exact among those.

    Returns:
        The :class:`LayoutSolution` (see the module docstring for what is exact).

    Raises:
        ValueError: for a gap or layout that does not fit, a bad θ, γ or budget.
    """
    task = _fixed_task(settings, friction)
    theta = _check_reward(theta, gamma)
    node_budget = _check_count("node_budget", node_budget)
    best_first_nodes = _check_count("best_first_nodes", best_first_nodes, minimum=0)
    x = report_layout(task) if right_support_x is None else right_support_x
    start = time.perf_counter()
    root = BridgeSim(gap, task, cache=StabilityCache(), right_support_x=x)
    walk = _Walk(root, theta, gamma, node_budget, allowed=allowed)
    finished = walk.run(best_first_nodes)
    if finished:
        status = SOLVED if walk.fewest is not None else NONE
    else:
        status = UNDECIDED
    return LayoutSolution(
        gap=root.gap, right_support_x=root.right_support_x, status=status,
        fewest_blocks=None if walk.fewest is None else len(walk.fewest), construction=walk.fewest or (),
        optimum=None if theta is None or not walk.best_directions else walk.best_return,
        optimum_directions=walk.best_directions,
        theta=None if theta is None else tuple(float(t) for t in theta), gamma=float(gamma),
        nodes=walk.nodes, seconds=time.perf_counter() - start, settings=task,
    )


def solve_layouts(
    settings: TaskSettings | None = None,
    gaps: Sequence[int] | None = None,
    layouts: str = ALL_LAYOUTS,
    *,
    theta: Sequence[float] | None = THETA_STAR,
    gamma: float = 1.0,
    node_budget: int = DEFAULT_NODE_BUDGET,
    progress: Callable[[LayoutSolution], None] | None = None,
) -> list[LayoutSolution]:
    """:func:`solve_layout` on every layout (or the report's) of every gap, gap by gap, left to right.

    Args:
        settings: the task; ``settings.gap_position`` is ignored (every layout is enumerated).
        gaps: the gaps (default ``settings.gaps``).
        layouts: ``"all"`` (``x = gap + 1 .. grid_size − 1``) or ``"report"`` (the last column only).
        theta, gamma, node_budget: as in :func:`solve_layout`.
        progress: called with each solution as soon as it is found (e.g. to advance a progress bar).

    Raises:
        ValueError: for a bad gap, ``layouts`` value, θ, γ or budget.
    """
    settings = TaskSettings() if settings is None else settings
    solutions = []
    for gap, x in layout_tasks(settings, gaps, layouts):
        solutions.append(solve_layout(gap, settings, x, theta=theta, gamma=gamma, node_budget=node_budget))
        if progress is not None:
            progress(solutions[-1])
    return solutions


def layout_tasks(settings: TaskSettings, gaps: Sequence[int] | None = None,
                 layouts: str = ALL_LAYOUTS) -> list[tuple[int, int]]:
    """The ``(gap, x)`` pairs :func:`solve_layouts` visits, in that order (default gaps: ``settings.gaps``).

    Raises:
        ValueError: for a bad gap or ``layouts`` value.
    """
    gaps = settings.gaps if gaps is None else tuple(gaps)
    if not gaps:
        raise ValueError("gaps must name at least one gap, got an empty list")
    return [(settings.check_gap(g), x) for g in gaps for x in layouts_of(g, settings, layouts)]


def solvable_layouts(settings: TaskSettings | None = None,
                     node_budget: int = DEFAULT_NODE_BUDGET) -> dict[int, tuple[int, ...]]:
    """The layouts of each of ``settings.gaps`` that some construction bridges, at ``settings.friction``.

    Computed once per task and gap in a process: cached on the settings the answer depends on (grid size,
    μ, block cap, solver path), not on the gap position or the other settings. Only a success is needed, so
    the walk stops at the first one; a layout with none is walked to the end (about 3 s each in the default
    task). A layout bridged at some μ is bridged at every larger μ (a larger friction cone keeps every
    stable structure stable, and an episode that succeeds earlier still succeeds), so for a range of μ
    ask at its lowest.

    Raises:
        RuntimeError: if a layout stays undecided within ``node_budget`` steps (it cannot be certified).
        ValueError: for bad settings.
    """
    settings = TaskSettings() if settings is None else settings
    key = (settings.grid_size, settings.friction, settings.max_blocks, settings.backend, settings.solver)
    return {gap: _solvable_layouts_of_gap(*key, gap, node_budget) for gap in settings.gaps}


@functools.lru_cache(maxsize=256)
def _solvable_layouts_of_gap(grid_size: int, friction: float, max_blocks: int, backend: str, solver: str,
                             gap: int, node_budget: int) -> tuple[int, ...]:
    task = TaskSettings(grid_size=grid_size, friction=friction, max_blocks=max_blocks, backend=backend,
                        solver=solver, gaps=(gap,))
    solvable = []
    for x in layouts_of(gap, task):
        walk = _Walk(BridgeSim(gap, task, cache=StabilityCache(), right_support_x=x), None, 1.0, node_budget,
                     first_success_only=True)
        if not walk.run(BEST_FIRST_NODES) and walk.fewest is None:
            raise RuntimeError(f"gap {gap} at x = {x} is undecided after {node_budget} steps; "
                               "raise node_budget to certify the layouts")
        if walk.fewest is not None:
            solvable.append(x)
    return tuple(solvable)


def _closeness(sim: BridgeSim) -> tuple[float, float]:
    """How near a state is to bridging: the regions' distance, then the last block's centre to the left
    support's inner corner (the distance alone ties for long stretches, e.g. along the top of a small gap)."""
    if not sim.offsets:
        return sim.min_dist, math.inf
    x, y = L.hexagon_centre(*sim.offsets[-1])
    return sim.min_dist, math.hypot(x - (sim.right_support_x - sim.gap), y)


# ---------------------------------------------------------------------------------------------- pictures
def construction_picture(sim: BridgeSim) -> str:
    """A text picture of a structure: each hexagon's number at its centre, the supports' tops as ``=``.

    One character is half an edge across and one line is half a hexagon's height, so neighbouring blocks
    sit 3 characters and 1 line apart (diagonal) or 2 lines apart (above). Blocks are numbered 1–9, then
    A, B, … in placement order.
    """
    p, gap = sim.right_support_x, sim.gap
    # Centre of the hexagon at offset (a, b): x = a + b/2 + 3/2, y = (b + 1)·√3/2.
    centres = [(2 * a + b + 3, b + 1) for a, b in sim.offsets]
    left_end, right_start = 2 * (p - gap), 2 * p
    low = max(0, min([left_end - 6] + [c - 2 for c, _ in centres]))
    high = max([2 * p + 3] + [c + 2 for c, _ in centres])
    top = max([1] + [r for _, r in centres])
    rows = [[" "] * (high - low + 1) for _ in range(top + 1)]
    for number, (col, row) in enumerate(centres, start=1):
        label = "(" + "123456789ABCDEFGHIJKLMNOPQRSTUVWXYZ"[(number - 1) % 35] + ")"
        for i, ch in enumerate(label):
            rows[row][col - low - 1 + i] = ch
    for col in range(low, high + 1):
        if col <= left_end or right_start <= col <= 2 * p + 2:
            rows[0][col - low] = "="
    return "\n".join("".join(line).rstrip() for line in reversed(rows))


# ---------------------------------------------------------------------------------------------- checks
def _fixed_task(settings: TaskSettings | None, friction: float | None) -> TaskSettings:
    """The settings with μ fixed to the task's (and no random draw left for the simulator to make)."""
    settings = TaskSettings() if settings is None else settings
    if not isinstance(settings, TaskSettings):
        raise ValueError(f"settings must be a TaskSettings, got {type(settings).__name__}")
    changes = {"gap_position": "right"}
    if friction is not None:
        changes["friction"] = friction
    if getattr(settings, "friction_range", None) is not None:  # a drawn μ: the search needs one fixed μ
        changes["friction_range"] = None
    return settings.replace(**changes)


def _check_reward(theta: Sequence[float] | None, gamma: float) -> np.ndarray | None:
    if isinstance(gamma, bool) or not isinstance(gamma, (int, float)) or not 0.0 < gamma <= 1.0:
        raise ValueError(f"gamma must be a number in (0, 1], got {gamma!r}")
    if theta is None:
        return None
    array = np.asarray(theta, dtype=float)
    if array.shape != (NUM_FEATURES,) or not np.all(np.isfinite(array)):
        raise ValueError(f"theta must be {NUM_FEATURES} finite numbers (one per feature), got {theta!r}")
    return array


def _check_count(name: str, value: int, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer ≥ {minimum}, got {value!r}")
    return int(value)
