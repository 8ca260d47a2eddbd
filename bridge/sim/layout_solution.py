"""What the exact search reports for one task: its status, :class:`LayoutSolution`, and a text picture.

A search ends ``"solved"`` (a successful construction exists; the fewest blocks and, if asked, the optimum are
proved), ``"none"`` (no episode within the block cap succeeds) or ``"undecided"`` (the node budget ran out
first: ``fewest_blocks`` is then an upper bound and ``optimum`` a lower bound). :func:`construction_picture`
draws a construction as text, for logs and terminals.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

from bridge.sim.layouts import report_layout
from bridge.sim.settings import TaskSettings
from bridge.sim.simulator import BridgeSim, replay

SOLVED, NONE, UNDECIDED = "solved", "none", "undecided"
STATUSES = (SOLVED, NONE, UNDECIDED)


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
