"""The tasks an episode is drawn from, split into a training part and a held-out part.

An episode's task is its gap, its layout (the column of the right support) and its friction μ
(:class:`TaskDraw`). :class:`TaskDistribution` derives from :class:`~bridge.sim.TaskSettings`:

- layouts: the report's single layout (``gap_position="right"``), or every layout of the gap that can be
  bridged at the lowest μ the settings allow (``"random"``; the exact search decides, in
  :mod:`bridge.sim.solvable_layouts`, so no episode is drawn on a layout that has no bridge at all);
- friction: ``settings.friction``, or uniform over ``settings.friction_range``, cut into
  :data:`FRICTION_BANDS` equal bands;
- the split: with ``settings.heldout_fraction`` = f > 0, a seeded share f of each gap's layouts (at least one
  where a gap has two or more, never all) and f of the friction bands (chosen among the inner bands, so that
  held-out μ lie between training ones) are held out. Training draws only from the rest.

Randomness is explicit: the split depends on ``settings.split_seed`` alone, draws on the generator passed in.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from bridge.sim.certificates import LAYOUTS, layouts_key, search_layouts
from bridge.sim.settings import TaskSettings

log = logging.getLogger(__name__)
TRAIN, HELDOUT = "train", "heldout"
PARTS = (TRAIN, HELDOUT)
FRICTION_BANDS = 8


@dataclasses.dataclass(frozen=True)
class TaskDraw:
    """The task of one episode.

    Attributes:
        gap: the gap. right_support_x: the right support's column. friction: μ of every block placed.
    """

    gap: int
    right_support_x: int
    friction: float


class TaskDistribution:
    """Which gaps, layouts and frictions training and evaluation episodes are drawn from.

    Args:
        settings: the task.
        layouts: the layouts of each gap to draw from (default: those the settings allow, see the module
            docstring); given explicitly in tests and by callers that computed them already.

    Raises:
        ValueError: on first use of a gap of ``settings.gaps`` that has no layout to draw from.
    """

    def __init__(self, settings: TaskSettings, layouts: Mapping[int, Sequence[int]] | None = None):
        self.settings = settings
        self._given = None if layouts is None else {g: tuple(sorted(int(x) for x in layouts.get(g, ())))
                                                    for g in settings.gaps}
        self._layouts: dict[int, tuple[int, ...]] = {}
        self._heldout_layouts: dict[int, tuple[int, ...]] = {}
        self._bands = _friction_bands(settings)

    def _layouts_of(self, gap: int) -> tuple[int, ...]:
        """``gap``'s layouts, certified on first use (the search takes seconds per gap, so only when asked)."""
        if gap not in self.settings.gaps:
            raise ValueError(f"gap {gap} is not one of the task's gaps {list(self.settings.gaps)}")
        if gap not in self._layouts:
            layouts = self._given[gap] if self._given is not None else candidate_layouts(
                self.settings.replace(gaps=(gap,)))[gap]
            if not layouts:
                raise ValueError(
                    f"no layout of gap {gap} can be bridged at μ = {self.settings.lowest_friction} with at most "
                    f"{self.settings.max_blocks - 1} blocks; remove it from sim.gaps or allow more friction or blocks")
            self._layouts[gap] = tuple(sorted(layouts))
            self._heldout_layouts[gap] = _held_out(self._layouts[gap], self.settings.heldout_fraction,
                                                   [self.settings.split_seed, gap])
        return self._layouts[gap]

    # ------------------------------------------------------------------ the parts
    def layouts(self, gap: int, part: str = TRAIN) -> tuple[int, ...]:
        """The layouts of ``gap`` in ``part`` (``"train"`` or ``"heldout"``)."""
        layouts = self._layouts_of(gap)
        held = self._heldout_layouts[gap]
        if _check_part(part) == HELDOUT:
            return held
        return tuple(x for x in layouts if x not in held)

    def all_layouts(self, gap: int) -> tuple[int, ...]:
        """Every layout of ``gap`` that episodes may use, training and held out."""
        return self._layouts_of(gap)

    def friction_bands(self, part: str = TRAIN) -> tuple[tuple[float, float], ...]:
        """The μ intervals of ``part`` (one degenerate interval for a fixed μ; none held out then)."""
        return self._bands[_check_part(part)]

    def holds_out_anything(self) -> bool:
        """True when some layout or friction is kept from training."""
        return bool(self._bands[HELDOUT]) or any(self.layouts(g, HELDOUT) for g in self.settings.gaps)

    def excluded_layouts(self, gap: int) -> int:
        """How many layouts of ``gap`` exist but cannot be bridged (so are never drawn)."""
        if self.settings.gap_position == "right":
            return 0
        return len(range(gap + 1, self.settings.grid_size)) - len(self._layouts_of(gap))

    # ------------------------------------------------------------------ draws
    def draw(self, rng: np.random.Generator, part: str = TRAIN, gap: int | None = None) -> TaskDraw:
        """One episode's task: the gap uniformly from ``settings.gaps`` (unless given), then a layout and a μ.

        A training task has a training layout and a training μ. A held-out task has a held-out layout (any μ)
        or a held-out μ (any layout), each kind half the time where both exist.

        Raises:
            ValueError: for a held-out draw where nothing of that gap is held out.
        """
        gap = int(rng.choice(self.settings.gaps)) if gap is None else int(gap)
        layouts, bands = self.layouts(gap, TRAIN), self.friction_bands(TRAIN)
        if _check_part(part) == HELDOUT:
            held_layouts, held_bands = self.layouts(gap, HELDOUT), self.friction_bands(HELDOUT)
            if not held_layouts and not held_bands:
                raise ValueError(f"nothing of gap {gap} is held out: set sim.heldout_fraction > 0 with "
                                 f"sim.gap_position=random or a sim.friction_range")
            if held_layouts and (not held_bands or rng.random() < 0.5):
                layouts, bands = held_layouts, bands + held_bands
            else:
                layouts, bands = self.all_layouts(gap), held_bands
        return TaskDraw(gap, int(_pick(layouts, rng)), _uniform_over(bands, rng))


def _pick(options: Sequence, rng: np.random.Generator):
    """One of ``options`` uniformly; no draw when there is only one (the report's task consumes no randomness)."""
    return options[0] if len(options) == 1 else options[rng.integers(len(options))]


def _uniform_over(bands: Sequence[tuple[float, float]], rng: np.random.Generator) -> float:
    """A μ uniform over equal-width ``bands`` (or the one fixed μ, without a draw)."""
    low, high = _pick(bands, rng)
    return float(low) if low == high else float(rng.uniform(low, high))


def draw_episode(gap: int, settings: TaskSettings, rng: np.random.Generator, cache=None):
    """A new episode of ``gap`` whose task is drawn from the training part of the settings' distribution where the
    settings leave it open (the layout for ``gap_position="random"``, μ for a ``friction_range``); the fixed task
    otherwise, drawing nothing from ``rng``."""
    from bridge.sim.simulator import BridgeSim

    if settings.gap_position == "random" or settings.friction_range is not None:
        draw = task_distribution(settings).draw(rng, gap=gap)
        return BridgeSim(gap, settings, cache=cache, right_support_x=draw.right_support_x, friction=draw.friction)
    return BridgeSim(gap, settings, cache=cache)


@functools.lru_cache(maxsize=64)
def task_distribution(settings: TaskSettings) -> TaskDistribution:
    """The distribution of ``settings`` (built once per task in a process: the split and the layouts)."""
    return TaskDistribution(settings)


def _check_part(part: str) -> str:
    if part not in PARTS:
        raise ValueError(f"part must be one of {', '.join(PARTS)}; got {part!r}")
    return part


def candidate_layouts(settings: TaskSettings) -> dict[int, tuple[int, ...]]:
    """The layouts each gap's episodes may use: the report's one, or every layout that can be bridged."""
    if settings.gap_position == "right":
        return {g: (settings.grid_size - 1,) for g in settings.gaps}
    return {g: _solvable_layouts(settings.grid_size, settings.lowest_friction, settings.max_blocks, g)
            for g in settings.gaps}


# Certified by `python launch/solve.py` and `launch/certify.py` for the tasks the presets use; tests/test_search.py
# checks entries of it against the search.
SHIPPED_LAYOUTS = LAYOUTS.shipped


def layout_cache_path() -> Path:
    """Where certified layouts are kept between processes: ``$BRIDGE_CACHE_DIR`` or the user's cache folder."""
    return LAYOUTS.machine


@functools.lru_cache(maxsize=256)
def _solvable_layouts(grid_size: int, friction: float, max_blocks: int, gap: int) -> tuple[int, ...]:
    """The layouts of ``gap`` that the exact search bridges (a verdict depends on these settings only).

    Certifying a layout without a bridge walks its whole tree (seconds), so answers are kept on disk, keyed
    by the settings (:mod:`bridge.sim.certificates`), and computed once per machine rather than once per process.
    """
    def search() -> list[int]:
        log.info("certifying the layouts of gap %d on a grid of %d at μ %g with the exact search (once per machine: "
                 "a layout without a bridge walks its whole tree)", gap, grid_size, friction)
        return search_layouts(grid_size, friction, max_blocks, gap)

    return tuple(int(x) for x in LAYOUTS.answer(layouts_key(grid_size, friction, max_blocks, gap), search))


def _held_out(layouts: tuple[int, ...], fraction: float, seed) -> tuple[int, ...]:
    """A seeded share ``fraction`` of ``layouts``: at least one of two or more, never all."""
    if fraction <= 0 or len(layouts) < 2:
        return ()
    count = min(max(1, round(fraction * len(layouts))), len(layouts) - 1)
    rng = np.random.default_rng(seed)
    return tuple(sorted(int(x) for x in rng.choice(layouts, size=count, replace=False)))


def _friction_bands(settings: TaskSettings) -> dict[str, tuple[tuple[float, float], ...]]:
    if settings.friction_range is None:
        return {TRAIN: ((settings.friction, settings.friction),), HELDOUT: ()}
    low, high = settings.friction_range
    if low == high:
        return {TRAIN: ((low, high),), HELDOUT: ()}
    edges = np.linspace(low, high, FRICTION_BANDS + 1)
    bands = [(float(a), float(b)) for a, b in zip(edges[:-1], edges[1:])]
    held: set[int] = set()
    if settings.heldout_fraction > 0:
        inner = np.arange(1, FRICTION_BANDS - 1)  # the outer bands stay in training: held-out μ lie between
        count = max(1, round(settings.heldout_fraction * FRICTION_BANDS))
        rng = np.random.default_rng([settings.split_seed, 7_919])
        held = {int(i) for i in rng.choice(inner, size=min(count, len(inner)), replace=False)}
    return {TRAIN: tuple(b for i, b in enumerate(bands) if i not in held),
            HELDOUT: tuple(b for i, b in enumerate(bands) if i in held)}
