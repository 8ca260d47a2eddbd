"""The task's settings: one frozen object that every part of the project builds episodes from.

``TaskSettings`` is the structured config of the ``sim`` group (``conf/sim/``): Hydra checks key names and
types when it composes, and the object checks values when it is built. The simulator, the torchrl
environment, evaluation, the episode records and the stability cache all take or derive from it, so a new
task setting is a field here and a line in ``conf/sim/default.yaml``.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from typing import Any, Mapping, Optional, Tuple

from bridge.sim.stability_solvers import BACKENDS

GAP_POSITIONS = ("right", "random")
ALL_GAPS = (1, 2, 3, 4, 5, 6, 7)  # the report's gaps


@dataclasses.dataclass(frozen=True)
class TaskSettings:
    """The bridge task, as the report ran it by default (its annex A.2).

    Attributes:
        grid_size: the lattice is ``grid_size × grid_size`` cells of each orientation (observation planes are
            ``(grid_size + 1)²``).
        friction: friction coefficient μ of every block placed (0.7 ≈ blocks set in mortar), when
            ``friction_range`` is not set.
        friction_range: ``[low, high]``: each episode draws its μ uniformly from the training part of this
            range instead (``None``: always ``friction``).
        max_blocks: the action that would place the ``max_blocks``-th hexagon fails (so at most
            ``max_blocks − 1`` hexagons and ``max_blocks`` actions).
        gaps: the gaps an episode's gap is drawn from, uniformly; also the gaps evaluated.
        gap_position: ``"right"`` (the report's layout: the right support in the last column) or ``"random"``
            (the right support anywhere it fits, drawn per episode).
        backend: stability solver path, ``"clarabel"`` (fast, direct) or ``"cvxpy"`` (the reference).
        solver: the cvxpy solver when ``backend="cvxpy"`` (e.g. ``"CLARABEL"``, ``"HIGHS"``).
        cache: reuse the verdicts of identical configurations (exact; a large speed-up).
        heldout_fraction: the share of each gap's layouts and of the friction range that training never sees
            (0: nothing is held out, the report's setting). See :mod:`bridge.sim.distribution`.
        split_seed: seed of that split.

    Raises:
        ValueError: for any value outside its allowed range, naming the key and what it allows.
    """

    grid_size: int = 15
    friction: float = 0.7
    max_blocks: int = 15
    gaps: tuple[int, ...] = ALL_GAPS
    gap_position: str = "right"
    backend: str = "clarabel"
    solver: str = "CLARABEL"
    cache: bool = True
    friction_range: Optional[Tuple[float, ...]] = None
    heldout_fraction: float = 0.0
    split_seed: int = 0

    def __post_init__(self):
        if not _is_int(self.grid_size) or self.grid_size < 3:
            raise ValueError(f"sim.grid_size must be an integer ≥ 3 (a hexagon needs 3 rows), got {self.grid_size!r}")
        # Hydra hands over lists and OmegaConf containers; keep the object hashable and plain.
        object.__setattr__(self, "gaps", _gap_tuple(self.gaps, self.grid_size))
        if isinstance(self.friction, bool) or not isinstance(self.friction, (int, float)) or \
                not math.isfinite(self.friction) or self.friction < 0:
            raise ValueError(f"sim.friction must be a finite number ≥ 0, got {self.friction!r}")
        if not _is_int(self.max_blocks) or self.max_blocks < 2:
            raise ValueError(f"sim.max_blocks must be an integer ≥ 2, got {self.max_blocks!r}")
        if self.gap_position not in GAP_POSITIONS:
            raise ValueError(f"sim.gap_position must be one of {', '.join(GAP_POSITIONS)}; got {self.gap_position!r}")
        if self.backend not in BACKENDS:
            raise ValueError(f"sim.backend must be one of {', '.join(BACKENDS)}; got {self.backend!r}")
        if self.friction_range is not None:
            object.__setattr__(self, "friction_range", _friction_range(self.friction_range))
        if isinstance(self.heldout_fraction, bool) or not isinstance(self.heldout_fraction, (int, float)) or \
                not 0.0 <= self.heldout_fraction < 1.0:
            raise ValueError(f"sim.heldout_fraction must be in [0, 1), got {self.heldout_fraction!r}")
        if not _is_int(self.split_seed):
            raise ValueError(f"sim.split_seed must be an integer, got {self.split_seed!r}")
        object.__setattr__(self, "grid_size", int(self.grid_size))
        object.__setattr__(self, "friction", float(self.friction))
        object.__setattr__(self, "max_blocks", int(self.max_blocks))

    def check_gap(self, gap: int) -> int:
        """``gap`` as an int, if both supports fit in the grid with it.

        Raises:
            ValueError: if they do not.
        """
        if not _is_int(gap) or not 1 <= gap <= self.grid_size - 2:
            raise ValueError(
                f"gap must be an integer in 1..{self.grid_size - 2} for grid_size={self.grid_size} "
                f"(both supports must fit in the grid), got {gap!r}"
            )
        return int(gap)

    def stability_key(self) -> tuple:
        """The settings that a stability problem depends on besides the episode's μ (with the episode's μ, its
        blocks and the holding: a cache key)."""
        return self.backend, self.solver

    @property
    def lowest_friction(self) -> float:
        """The least μ an episode can have (what a layout must be solvable at)."""
        return self.friction if self.friction_range is None else self.friction_range[0]

    @property
    def highest_friction(self) -> float:
        """The greatest μ an episode can have."""
        return self.friction if self.friction_range is None else self.friction_range[1]

    def replace(self, **changes: Any) -> "TaskSettings":
        """A copy with some settings changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (tuples as lists)."""
        out = {**dataclasses.asdict(self), "gaps": list(self.gaps)}
        if self.friction_range is not None:
            out["friction_range"] = list(self.friction_range)
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "TaskSettings":
        """Inverse of :meth:`to_dict`; keys it does not know are an error.

        Raises:
            ValueError: naming the unknown keys and the known ones.
        """
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown task settings {unknown}; known: {', '.join(sorted(known))}")
        return cls(**dict(data))


def _is_int(value) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _gap_tuple(gaps, grid_size) -> tuple[int, ...]:
    try:
        gaps = list(gaps)
    except TypeError:
        raise ValueError(f"sim.gaps must be a non-empty list of integers, got {gaps!r}") from None
    limit = grid_size - 2
    bad = [g for g in gaps if not _is_int(g) or not 1 <= g <= limit]
    if not gaps or bad:
        raise ValueError(
            f"sim.gaps must be a non-empty list of integers in 1..{limit} for grid_size={grid_size}; got {gaps!r}"
            + (f" (bad entries: {bad})" if bad else "")
        )
    return tuple(int(g) for g in gaps)


def _friction_range(values) -> tuple[float, float]:
    try:
        low, high = (float(v) for v in values)
    except (TypeError, ValueError):
        raise ValueError(f"sim.friction_range must be [low, high], two numbers, got {values!r}") from None
    if not (math.isfinite(low) and math.isfinite(high)) or low <= 0 or low > high:
        raise ValueError(f"sim.friction_range must be [low, high] with 0 < low ≤ high, got {[low, high]}")
    return low, high
