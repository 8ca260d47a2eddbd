"""The structure an episode builds: supports and hexagons on the lattice, their contacts, regions and distance.

:class:`Construction` is the geometry of placing hexagons (docs/task-and-physics.md: supports, contacts,
regions): the body that fills each cell, the contact points each new hexagon makes with what it
touches, the region (left or right support) each hexagon joins, the regions' distance that "closer" compares,
and the directions whose hexagon fits. It knows nothing of robots, holding or the episode's end:
:class:`~bridge.sim.simulator.BridgeSim` adds those rules on top of it.
"""

from __future__ import annotations

import numpy as np

from bridge.sim import lattice as L
from bridge.sim.physics import Structure

NUM_DIRECTIONS = 6
DISTANCE_TOLERANCE = 1e-5

# Body ids in the occupancy grid: the two supports, then block k is body k + 2.
EMPTY, LEFT_SUPPORT, RIGHT_SUPPORT, FIRST_BLOCK = -1, 0, 1, 2


class Construction:
    """The two supports and the hexagons placed so far, with their contact points and regions.

    Args:
        grid_size: N, the lattice's size.
        gap: horizontal distance between the supports' top faces, in edges.
        right_support_x: the right support is ▼(right_support_x, 0); the left one ends ``gap`` edges before it.
        max_blocks: the block cap (the contact-point arrays are sized for it).
        friction: μ of every block, at every contact point it makes.

    Attributes:
        offsets: lattice offset of each hexagon, in placement order.
        min_dist: the smallest corner-to-corner distance between the two regions so far.
    """

    def __init__(self, grid_size: int, gap: int, right_support_x: int, max_blocks: int, friction: float):
        self.grid_size, self.gap, self.right_support_x = grid_size, gap, right_support_x
        self.max_blocks, self.friction = max_blocks, friction
        n = self.grid_size
        # The right support is ▼(p, 0); the left support is ▼(i, 0) for i = 0 .. p − 1 − gap.
        self.left_support_cells = [(i, 0, L.DOWN) for i in range(self.right_support_x - self.gap)]
        self.right_support_cells = [(self.right_support_x, 0, L.DOWN)]

        self._owner = np.full((n + 1, n + 1, 2), EMPTY, dtype=np.int16)
        for x, y, t in self.left_support_cells:
            self._owner[x, y, t] = LEFT_SUPPORT
        for x, y, t in self.right_support_cells:
            self._owner[x, y, t] = RIGHT_SUPPORT
        self._body_region = [0, 1]
        self._region_vertices = [
            L.support_vertices(0, self.right_support_x - self.gap),
            L.support_vertices(self.right_support_x, self.right_support_x + 1),
        ]
        self.offsets: list[tuple[int, int]] = []  # lattice offset of each hexagon, in placement order
        self._centres = np.zeros((self.max_blocks, 2))
        cap = 12 * self.max_blocks  # six faces, two points each
        self._c_owner = np.zeros(cap, dtype=np.int64)
        self._c_support = np.zeros(cap, dtype=np.int64)
        self._c_points = np.zeros((cap, 2))
        self._c_normals = np.zeros((cap, 2))
        self._c_tangents = np.zeros((cap, 2))
        self._c_orientation = np.zeros(cap, dtype=np.int64)
        self._num_points = 0
        # A virtual "last block" under the right support, so that direction 1 places the first block.
        dx, dy = L.DIRECTION_OFFSETS[L.FIRST_DIRECTION]
        self._last_offset = (self.right_support_x - 1 - dx, -dy)
        self.min_dist = float(self.gap)

    # ------------------------------------------------------------------ queries
    @property
    def num_blocks(self) -> int:
        """Hexagons placed so far."""
        return len(self.offsets)

    @property
    def connected(self) -> bool:
        """True once the two regions touch (a vertex touch counts)."""
        return self.min_dist < DISTANCE_TOLERANCE

    def centres(self) -> np.ndarray:
        """World centres of the hexagons in placement order, shape ``(B, 2)``."""
        return self._centres[: self.num_blocks].copy()

    def regions(self) -> list[int]:
        """Region of each hexagon (0: joined to the left support, 1: to the right)."""
        return self._body_region[FIRST_BLOCK:]

    @property
    def body_grid(self) -> np.ndarray:
        """Body id of every cell, shape ``(N+1, N+1, 2)`` indexed ``[x, y, t]`` (a read-only view).

        −1 empty, 0 / 1 the left / right support, ``k + 2`` hexagon ``k``.
        """
        view = self._owner.view()
        view.flags.writeable = False
        return view

    @property
    def body_regions(self) -> list[int]:
        """Region of every body id (the two supports first, then the hexagons)."""
        return list(self._body_region)

    def body_at(self, x: int, y: int, t: int) -> int:
        """Body id occupying cell ``(x, y, t)``: -1 empty, 0/1 a support, ``k + 2`` hexagon ``k``."""
        return int(self._owner[x, y, t])

    def structure(self) -> Structure:
        """The current structure, as the stability problem sees it."""
        k, b = self._num_points, self.num_blocks
        return Structure(
            masses=np.full(b, L.HEXAGON_MASS),
            centroids=self._centres[:b].copy(),
            owner=self._c_owner[:k].copy(),
            support=self._c_support[:k].copy(),
            points=self._c_points[:k].copy(),
            normals=self._c_normals[:k].copy(),
            tangents=self._c_tangents[:k].copy(),
            friction=np.full(k, self.friction),
        )

    # ------------------------------------------------------------------ placing
    def _place(self, d: int) -> tuple[float, np.ndarray]:
        """Add the hexagon in direction ``d`` of the last one, its contacts, region and distance.

        The caller has checked that ``d`` is free (:meth:`_free_directions`).

        Returns:
            ``closer`` (+1 if the regions' distance dropped, 0 if it stayed, −1 if this hexagon is farther) and
            the number of contact faces per side orientation, shape ``(6,)``.
        """
        dx, dy = L.DIRECTION_OFFSETS[d]
        a, b = self._last_offset[0] + dx, self._last_offset[1] + dy
        block = self.num_blocks
        body = FIRST_BLOCK + block
        shift = np.array(L.lattice_point(a, b))
        touched, faces_per_orientation = set(), np.zeros(6, dtype=np.int64)
        for side in L.HEXAGON_CONTACT_FACES:
            tx, ty, tt = side.twin_cell[0] + a, side.twin_cell[1] + b, side.twin_cell[2]
            if not (0 <= tx <= self.grid_size and 0 <= ty <= self.grid_size):
                continue
            other = int(self._owner[tx, ty, tt])
            if other == EMPTY:
                continue
            touched.add(other)
            faces_per_orientation[side.orientation] += 1
            k = self._num_points
            self._c_owner[k : k + 2] = block
            self._c_support[k : k + 2] = other - FIRST_BLOCK if other >= FIRST_BLOCK else -1
            self._c_points[k : k + 2] = side.points + shift
            self._c_normals[k : k + 2] = side.normal
            self._c_tangents[k : k + 2] = side.tangent
            self._c_orientation[k : k + 2] = side.orientation
            self._num_points += 2
        for x, y, t in L.hexagon_cells(a, b):
            self._owner[x, y, t] = body
        self.offsets.append((a, b))
        self._centres[block] = L.hexagon_centre(a, b)
        self._last_offset = (a, b)

        region = min(self._body_region[o] for o in touched)
        self._body_region.append(region)
        vertices = L.hexagon_vertices(a, b)
        other_vertices = self._region_vertices[1 - region]
        dist = float(np.sqrt(((vertices[:, None, :] - other_vertices[None, :, :]) ** 2).sum(-1).min()))
        self._region_vertices[region] = np.concatenate([self._region_vertices[region], vertices])
        if dist < self.min_dist - DISTANCE_TOLERANCE:
            closer, self.min_dist = 1.0, dist
        elif abs(dist - self.min_dist) <= DISTANCE_TOLERANCE:
            closer = 0.0
        else:
            closer = -1.0
        return closer, faces_per_orientation

    def _free_directions(self) -> np.ndarray:
        """Six bools: direction ``d`` puts a hexagon inside the grid, overlapping nothing (first block: ``d = 1``)."""
        mask = np.zeros(NUM_DIRECTIONS, dtype=bool)
        if self.num_blocks == 0:
            mask[L.FIRST_DIRECTION] = True
            return mask
        n, (la, lb) = self.grid_size, self._last_offset
        for d, (dx, dy) in enumerate(L.DIRECTION_OFFSETS):
            a, b = la + dx, lb + dy
            mask[d] = all(
                0 <= x < n and 0 <= y < n and self._owner[x, y, t] == EMPTY for x, y, t in L.hexagon_cells(a, b)
            )
        return mask
