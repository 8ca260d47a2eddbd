"""The layouts of a gap: the columns the right support can stand in, which the exact search enumerates.

A *layout* is the column ``x`` of the right support, ``gap + 1 .. grid_size − 1``; the report's layout is the
last column (``gap_position="right"``). :func:`layout_tasks` lists the ``(gap, x)`` tasks that
:func:`bridge.sim.search.solve_layouts` visits, in its order.
"""

from __future__ import annotations

from typing import Sequence

from bridge.sim.settings import TaskSettings

ALL_LAYOUTS, REPORT_LAYOUT = "all", "report"
LAYOUT_CHOICES = (ALL_LAYOUTS, REPORT_LAYOUT)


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


def layout_tasks(settings: TaskSettings, gaps: Sequence[int] | None = None,
                 layouts: str = ALL_LAYOUTS) -> list[tuple[int, int]]:
    """The ``(gap, x)`` pairs :func:`~bridge.sim.search.solve_layouts` visits, in that order.

    Default gaps: ``settings.gaps``.

    Raises:
        ValueError: for a bad gap or ``layouts`` value.
    """
    gaps = settings.gaps if gaps is None else tuple(gaps)
    if not gaps:
        raise ValueError("gaps must name at least one gap, got an empty list")
    return [(settings.check_gap(g), x) for g in gaps for x in layouts_of(g, settings, layouts)]
