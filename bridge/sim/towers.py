"""Towers: blocks stacked straight up on a support, which low friction needs before a bridge can span.

With less friction a bridge slips on its supports unless small vertical towers stand on them first (the
report's outlook, its Figure 12). A *tower* here is a run of at least :data:`MIN_HEIGHT` consecutive
placements, each directly above the one before (direction "above"), whose bottom block rests on a support.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from bridge.sim import lattice as L
from bridge.sim.simulator import BridgeSim

MIN_HEIGHT = 2  # one block on a support is just the start of any construction
ABOVE = L.DIRECTION_NAMES.index("above")
SUPPORT_NAMES = ("left", "right")


@dataclasses.dataclass(frozen=True)
class Tower:
    """A tower of a construction.

    Attributes:
        support: ``"left"`` or ``"right"``: what its bottom block rests on.
        first_block: placement index of its bottom block. height: its number of blocks.
    """

    support: str
    first_block: int
    height: int


def towers(sim: BridgeSim) -> list[Tower]:
    """Every tower of ``sim``'s construction, in placement order."""
    offsets, found = sim.offsets, []
    dx, dy = L.DIRECTION_OFFSETS[ABOVE]
    k = 0
    while k < len(offsets):
        support = _support_under(sim, k)
        end = k + 1
        while end < len(offsets) and offsets[end] == (offsets[end - 1][0] + dx, offsets[end - 1][1] + dy):
            end += 1
        if support is not None and end - k >= MIN_HEIGHT:
            found.append(Tower(support, k, end - k))
        k = end if support is not None and end - k >= MIN_HEIGHT else k + 1
    return found


def starts_with_a_tower(sim: BridgeSim) -> bool:
    """True when the construction begins by stacking blocks straight up on the right support."""
    found = towers(sim)
    return bool(found) and found[0].first_block == 0


def no_starting_tower(sim: BridgeSim, direction: int) -> bool:
    """A search rule (:func:`bridge.sim.search.solve_layout`'s ``allowed``): never stack the second block
    straight on the first, so no construction starts with a tower."""
    return not (sim.num_actions == 1 and direction == ABOVE)


def tower_needed(gap: int, settings=None, right_support_x: int | None = None) -> bool | None:
    """Whether every fewest-block construction of the task starts with a tower (``None``: no bridge at all).

    Exact: the fewest blocks without a starting tower (a second search that forbids one) against the
    fewest blocks of all.
    """
    from bridge.sim.search import solve_layout

    fewest = solve_layout(gap, settings, right_support_x, theta=None).fewest_blocks
    if fewest is None:
        return None
    without = solve_layout(gap, settings, right_support_x, theta=None, allowed=no_starting_tower).fewest_blocks
    return without is None or without > fewest


def _support_under(sim: BridgeSim, block: int) -> str | None:
    """The support the block rests on by a face, if any (its own contacts are the ones it made)."""
    structure = sim.structure()
    mine = structure.owner == block
    resting = structure.support[mine] == -1
    if not resting.any():
        return None
    # A support contact's points lie on y = 0; the right support's top face is the last column.
    x = float(np.mean(structure.points[mine][resting][:, 0]))
    return SUPPORT_NAMES[int(x >= sim.right_support_x)]
