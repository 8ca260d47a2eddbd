"""The triangular lattice, the hexagon block and the directions of the bridge task.

Everything here follows docs/task-and-physics.md#lattice. A *cell* is a triangle ``(x, y, t)`` with
``t = 0`` for an up-pointing ▲ and ``t = 1`` for a down-pointing ▼; a *side* is ``(x, y, t, s)``.
Units: triangle edge 1.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

SQRT3 = math.sqrt(3.0)

UP, DOWN = 0, 1

# Outward normal of each side orientation o = 3t + s, in degrees (docs/task-and-physics.md#sides-and-orientations).
OUTWARD_NORMAL_DEG = (270.0, 30.0, 150.0, 90.0, 210.0, 330.0)

# The hexagon's six triangles relative to its reference position (docs/task-and-physics.md#hexagon).
HEXAGON_CELLS = ((1, 0, UP), (1, 1, DOWN), (1, 1, UP), (0, 2, DOWN), (0, 1, UP), (0, 1, DOWN))
HEXAGON_MASS = 6.0
HEXAGON_REFERENCE_CENTRE = (1.5, SQRT3 / 2.0)

# Lattice offset of the new hexagon for direction d: its centre lies at distance √3 at 30° + 60°·d.
DIRECTION_OFFSETS = ((1, 1), (-1, 2), (-2, 1), (-1, -1), (1, -2), (2, -1))
DIRECTION_NAMES = ("upper-right", "above", "upper-left", "lower-left", "below", "lower-right")
FIRST_DIRECTION = 1  # the first block goes above the right support


def lattice_point(x: float, y: float) -> tuple[float, float]:
    """World coordinates of lattice point ``P(x, y) = (x + y/2, (√3/2)·y)``."""
    return (x + 0.5 * y, 0.5 * SQRT3 * y)


def triangle_vertices(x: int, y: int, t: int) -> tuple[tuple[float, float], ...]:
    """The three world-space vertices of cell ``(x, y, t)``."""
    if t == UP:
        return lattice_point(x, y), lattice_point(x + 1, y), lattice_point(x, y + 1)
    return lattice_point(x, y), lattice_point(x + 1, y), lattice_point(x + 1, y - 1)


def triangle_centroid(x: int, y: int, t: int) -> tuple[float, float]:
    """Centroid of cell ``(x, y, t)``."""
    px, py = lattice_point(x, y)
    return (px + 0.5, py + (SQRT3 / 6.0 if t == UP else -SQRT3 / 6.0))


def side_vertices(x: int, y: int, t: int, s: int) -> tuple[tuple[float, float], tuple[float, float]]:
    """End points ``(A, B)`` of side ``(x, y, t, s)`` as in the table of sides in docs/task-and-physics.md."""
    if t == UP:
        ends = (((x, y), (x + 1, y)), ((x + 1, y), (x, y + 1)), ((x, y + 1), (x, y)))[s]
    else:
        ends = (((x, y), (x + 1, y)), ((x, y), (x + 1, y - 1)), ((x + 1, y), (x + 1, y - 1)))[s]
    return lattice_point(*ends[0]), lattice_point(*ends[1])


def twin(x: int, y: int, t: int, s: int) -> tuple[int, int, int, int]:
    """The same edge seen from the neighbouring triangle."""
    return (x + (s == 2) * (2 * t - 1), y + (s >= 1) * (1 - 2 * t), 1 - t, s)


def orientation(t: int, s: int) -> int:
    """Orientation ``o = 3t + s`` of a side; ``o`` and ``(o + 3) mod 6`` face each other."""
    return 3 * t + s


def unit_vector(angle_deg: float) -> np.ndarray:
    """Unit vector at ``angle_deg`` degrees from the x axis."""
    a = math.radians(angle_deg)
    return np.array([math.cos(a), math.sin(a)])


def _hexagon_outer_sides() -> tuple[tuple[int, int, int, int], ...]:
    """The six sides of the reference hexagon whose twin lies outside it."""
    cells = set(HEXAGON_CELLS)
    outer = []
    for x, y, t in HEXAGON_CELLS:
        for s in range(3):
            tx, ty, tt, _ = twin(x, y, t, s)
            if (tx, ty, tt) not in cells:
                outer.append((x, y, t, s))
    assert len(outer) == 6, outer
    return tuple(outer)


HEXAGON_OUTER_SIDES = _hexagon_outer_sides()


def hexagon_cells(a: int, b: int) -> list[tuple[int, int, int]]:
    """Cells of the hexagon translated by lattice offset ``(a, b)``."""
    return [(x + a, y + b, t) for x, y, t in HEXAGON_CELLS]


def hexagon_centre(a: int, b: int) -> tuple[float, float]:
    """World centre (= centroid) of the hexagon at lattice offset ``(a, b)``."""
    px, py = lattice_point(a, b)
    return (px + HEXAGON_REFERENCE_CENTRE[0], py + HEXAGON_REFERENCE_CENTRE[1])


def hexagon_vertices(a: int, b: int) -> np.ndarray:
    """The six corners of the hexagon at offset ``(a, b)``, counter-clockwise from the right one."""
    cx, cy = hexagon_centre(a, b)
    angles = np.radians(np.arange(6) * 60.0)
    return np.stack([cx + np.cos(angles), cy + np.sin(angles)], axis=1)


def support_vertices(first: int, end: int) -> np.ndarray:
    """The distinct vertices of the support row ▼(i, 0), ``first <= i < end``.

    Top corners ``P(i, 0)`` for ``first <= i <= end``, bottom corners ``P(i + 1, −1)``.
    """
    top = np.stack([np.arange(first, end + 1, dtype=float), np.zeros(end + 1 - first)], axis=1)
    bottom = np.stack([np.arange(first, end, dtype=float) + 0.5, np.full(end - first, -SQRT3 / 2)], axis=1)
    return np.concatenate([top, bottom])


@dataclasses.dataclass(frozen=True)
class ContactFace:
    """An outer side of the reference hexagon, as a contact it may make (precomputed once)."""

    cell: tuple[int, int, int]
    twin_cell: tuple[int, int, int]
    orientation: int
    points: np.ndarray  # the two contact points (inner 80 % of the face), relative to the hexagon's offset
    normal: np.ndarray  # unit normal of the face it would rest on, pointing into the hexagon
    tangent: np.ndarray


def _contact_faces() -> tuple[ContactFace, ...]:
    sides = []
    for x, y, t, s in HEXAGON_OUTER_SIDES:
        tx, ty, tt, _ = twin(x, y, t, s)
        a, b = (np.array(v) for v in side_vertices(x, y, t, s))
        o = orientation(t, s)
        points = np.stack([a + 0.1 * (b - a), b + 0.1 * (a - b)])
        normal = unit_vector(OUTWARD_NORMAL_DEG[o] + 180.0)
        sides.append(ContactFace((x, y, t), (tx, ty, tt), o, points, normal, (b - a) / np.linalg.norm(b - a)))
    return tuple(sides)


HEXAGON_CONTACT_FACES = _contact_faces()
