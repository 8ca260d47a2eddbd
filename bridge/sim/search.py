"""Exact search over constructions: which layouts can be bridged, with how few blocks, and the best return.

A *task* is a gap, a layout (the column ``x`` of the right support, ``gap + 1 .. grid_size − 1``; see
:mod:`bridge.sim.layouts`), μ and the block cap. Every episode of a task is a path in one finite tree: the
root is the empty layout, a node is the state after an action, its children are the valid directions, and
the block cap ends every path (at most ``max_blocks`` actions). :func:`solve_layout` walks that tree
(:class:`~bridge.sim.tree_walk.TreeWalk`) with the simulator's own :meth:`BridgeSim.step` and stability
verdicts and answers three questions:

- **fewest blocks**: the fewest hexagons of a successful construction (a success places one block per
  action, so it is also the fewest actions), with the directions of one such construction;
- **none**: a proof that no episode within the block cap succeeds;
- **optimum**: the best return ``Σ_t γ^t θ·φ_t`` of any episode under a linear reward θ (θ* by default,
  undiscounted), with the directions of one episode that reaches it.

The answer is a :class:`~bridge.sim.layout_solution.LayoutSolution`. When ``node_budget`` steps are spent
before the tree is walked, it is ``"undecided"`` and carries the best found so far.

What is exact, and why:

- *Verdicts* are the simulator's: every state is reached by ``step`` on a :meth:`BridgeSim.copy` of its
  parent, and one :class:`StabilityCache` serves the whole walk. The cache is keyed by
  :meth:`BridgeSim.verdict_key` (the blocks in placement order and the holding), so it only returns the
  verdict of an identical problem; it saves the release check that all children of a state share. A
  construction reported here therefore replays to success in a fresh simulator, and ``"none"`` means that
  the simulator lets no episode of the task succeed.
- *Pruning* never hides a better answer. A state is expanded only if one of its descendants could still
  (a) succeed with fewer blocks than the best success so far (blocks only grow along a path), or (b) beat
  the best return so far by more than :data:`~bridge.sim.tree_walk.OPTIMUM_TOLERANCE`, by an upper bound on
  the return of any continuation (:class:`~bridge.sim.return_bound.ReturnBound`). That bound follows from
  the task's rules alone: the features of an action take values in a known finite range, at most
  ``max_blocks − n`` actions follow a state of ``n`` blocks, and "closer = +1" needs the regions' distance
  to drop strictly, which it can only do through the finitely many corner-to-corner distances below the
  current one (corners are lattice points, so every squared distance is an integer ``a² + ab + b²``).
- *Returns* are sums of floats in episode order; the optimum is exact up to that rounding.

Not exact: nothing else. The search assumes, as the simulator is, a deterministic task; ``"undecided"``
results are bounds, not answers (``fewest_blocks`` is then an upper bound and ``optimum`` a lower bound).
"""

from __future__ import annotations

import time
from typing import Callable, Sequence

import numpy as np

from bridge.sim.features import NUM_FEATURES, THETA_STAR
from bridge.sim.layout_solution import NONE, SOLVED, UNDECIDED, LayoutSolution
from bridge.sim.layouts import ALL_LAYOUTS, layout_tasks, report_layout
from bridge.sim.settings import TaskSettings
from bridge.sim.simulator import BridgeSim
from bridge.sim.stability_cache import StabilityCache
from bridge.sim.tree_walk import BEST_FIRST_NODES, DEFAULT_NODE_BUDGET, TreeWalk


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
    walk = TreeWalk(root, theta, gamma, node_budget, allowed=allowed)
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
