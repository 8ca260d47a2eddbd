"""The layouts of each gap that some construction bridges: the exact search's answer, computed once per task.

:func:`bridge.sim.distribution.candidate_layouts` draws random-position episodes only on these layouts (and
keeps the answers on disk; ``solvable_layouts.json`` beside this module ships those of the presets' tasks).
"""

from __future__ import annotations

import functools

from bridge.sim.layouts import layouts_of
from bridge.sim.settings import TaskSettings
from bridge.sim.simulator import BridgeSim
from bridge.sim.stability_cache import StabilityCache
from bridge.sim.tree_walk import BEST_FIRST_NODES, DEFAULT_NODE_BUDGET, TreeWalk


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
        walk = TreeWalk(BridgeSim(gap, task, cache=StabilityCache(), right_support_x=x), None, 1.0, node_budget,
                        first_success_only=True)
        if not walk.run(BEST_FIRST_NODES) and walk.fewest is None:
            raise RuntimeError(f"gap {gap} at x = {x} is undecided after {node_budget} steps; "
                               "raise node_budget to certify the layouts")
        if walk.fewest is not None:
            solvable.append(x)
    return tuple(solvable)
