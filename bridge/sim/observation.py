"""The policy's and reward model's view of a state: 16 planes on the (N+1) × (N+1) index lattice (docs/task-and-physics.md#observation).

Plane ``p`` is indexed ``[p, x, y]``; a plane "of orientation t" describes the cells ``(x, y, t)``.

| planes | meaning | values |
|---|---|---|
| 0–5   | side ``o = 3t + s`` of cell ``(x, y, t = o // 3)`` is an outer side of some body | 0 / 1 |
| 6–7   | the cell (t = 0, 1) belongs to the last placed block | 0 / 1 |
| 8–9   | the cell is a support cell | 0 / 1 |
| 10–11 | held by robot: −½ empty or not held, 0 held by robot 0, +½ held by robot 1 | −½ / 0 / ½ |
| 12–13 | region: −½ empty, 0 region 0 (incl. the left support), +½ region 1 | −½ / 0 / ½ |
| 14    | the acting robot (``sim.robot_to_act``), constant over the plane | 0 / 1 |
| 15    | the episode's friction μ, constant over the plane (it varies with ``sim.friction_range``) | μ |

The original Q-networks divided the hold plane by 30 (a defect of the original code); it is ±½ here. The acting robot,
implicit in the original, is plane 14; μ, which the original never varied, is plane 15.

Built in a few vectorised numpy operations from the simulator's body-id grid: it runs at every environment step.
This reads ``sim.body_grid`` (body id per cell, shape ``(N+1, N+1, 2)``: −1 empty, 0 / 1 the supports, ``k + 2``
hexagon ``k``) and ``sim.body_regions`` (region per body id); everything else comes from public
attributes. Pure numpy: importing it does not import torch.
"""

from __future__ import annotations

import functools

import numpy as np

from bridge.sim import lattice as L
from bridge.sim.construction import EMPTY, FIRST_BLOCK, LEFT_SUPPORT, RIGHT_SUPPORT
from bridge.sim.simulator import BridgeSim

NUM_PLANES = 16
PLANE_NAMES = (
    *(f"outer side o={o}" for o in range(6)),
    "last block t=0", "last block t=1",
    "support t=0", "support t=1",
    "held t=0", "held t=1",
    "region t=0", "region t=1",
    "robot to act",
    "friction",
)
assert len(PLANE_NAMES) == NUM_PLANES

OUTER_SIDE_PLANES = slice(0, 6)
LAST_BLOCK_PLANES = slice(6, 8)
SUPPORT_PLANES = slice(8, 10)
HELD_PLANES = slice(10, 12)
REGION_PLANES = slice(12, 14)
# The last-block, support, held and region planes come from one lookup table over body ids, in this order.
BODY_TABLE_PLANES = slice(LAST_BLOCK_PLANES.start, REGION_PLANES.stop)
ROBOT_PLANE = 14
FRICTION_PLANE = 15

# Per-body plane values (last block, support, held, region) for an empty cell and for an unheld body.
_EMPTY_VALUE, _NOT_HELD = -0.5, -0.5


@functools.lru_cache(maxsize=8)
def _side_indices(size: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat indices into the padded ``(2, size+2, size+2)`` owner grid: each side's own cell and its twin's.

    Padding by one cell on every side makes twins that fall outside the ``size × size`` array read as empty.

    Returns:
        ``(own, twin)``, each of shape ``(6, size, size)``, for side orientation ``o = 3t + s``.
    """
    padded = size + 2
    x, y = np.meshgrid(np.arange(size), np.arange(size), indexing="ij")
    own, twin = [], []
    for o in range(6):
        t, s = divmod(o, 3)
        tx, ty, tt, _ = L.twin(x, y, t, s)  # works elementwise on arrays
        own.append((t * padded + x + 1) * padded + y + 1)
        twin.append((tt * padded + tx + 1) * padded + ty + 1)
    return np.stack(own), np.stack(twin)


def observation_planes(sim: BridgeSim, out: np.ndarray | None = None) -> np.ndarray:
    """The 16 observation planes of the simulator's current state.

    Args:
        sim: the episode to look at (not modified).
        out: optional float32 array of shape ``(16, N+1, N+1)`` to write into (saves an allocation).

    Returns:
        float32 array of shape ``(16, N+1, N+1)``, indexed ``[plane, x, y]`` (see the module docstring).
    """
    owner = sim.body_grid  # (N+1, N+1, 2)
    size = owner.shape[0]
    if out is None:
        out = np.empty((NUM_PLANES, size, size), dtype=np.float32)
    grid = np.moveaxis(owner, 2, 0)  # (2, N+1, N+1): [t, x, y]

    # Outer sides: an occupied cell whose twin across that side is another body (or empty / outside).
    padded = np.full((2, size + 2, size + 2), EMPTY, dtype=owner.dtype)
    padded[:, 1:-1, 1:-1] = grid
    flat = padded.ravel()
    own_idx, twin_idx = _side_indices(size)
    own = flat[own_idx]
    out[OUTER_SIDE_PLANES] = (own != EMPTY) & (own != flat[twin_idx])

    # The body-table planes from one lookup over body ids (row 0: an empty cell, row b + 1: body b).
    regions = sim.body_regions
    table = np.empty((len(regions) + 1, 4), dtype=np.float32)
    table[0] = (0.0, 0.0, _EMPTY_VALUE, _EMPTY_VALUE)
    table[1:, 0] = 0.0
    if sim.num_blocks:
        table[1 + FIRST_BLOCK + sim.num_blocks - 1, 0] = 1.0
    table[1:, 1] = 0.0
    table[1 + LEFT_SUPPORT, 1] = table[1 + RIGHT_SUPPORT, 1] = 1.0
    table[1:, 2] = _NOT_HELD
    for robot, block in enumerate(sim.holding):
        if block is not None:
            table[1 + FIRST_BLOCK + block, 2] = 0.5 * robot
    table[1:, 3] = 0.5 * np.asarray(regions, dtype=np.float32)
    # table.T[:, grid + 1] has shape (4, 2, N+1, N+1): feature-major, then t, exactly the body-table planes.
    out[BODY_TABLE_PLANES] = table.T[:, grid + 1].reshape(8, size, size)

    out[ROBOT_PLANE] = sim.robot_to_act
    out[FRICTION_PLANE] = sim.friction
    return out
