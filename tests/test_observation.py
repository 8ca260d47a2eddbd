"""The observation planes (docs/task-and-physics.md#observation) on hand-built states and against a cell-by-cell reference."""

import subprocess
import sys
import timeit

import numpy as np
import pytest

from bridge.sim import BridgeSim, TaskSettings, play_random_episode
from bridge.sim import lattice as L
from bridge.sim.distribution import draw_episode
from bridge.sim.observation import NUM_PLANES, PLANE_NAMES, observation_planes

N = 15


def reference_planes(sim: BridgeSim) -> np.ndarray:
    """The planes computed cell by cell from public attributes (slow, obviously right)."""
    size = sim.grid_size + 1
    out = np.zeros((NUM_PLANES, size, size), dtype=np.float32)
    last = sim.num_blocks + 1 if sim.num_blocks else None
    held = {block + 2: 0.5 * robot for robot, block in enumerate(sim.holding) if block is not None}
    regions = [0, 1, *sim.regions()]
    for x in range(size):
        for y in range(size):
            for t in (0, 1):
                body = sim.body_at(x, y, t)
                for s in range(3):
                    tx, ty, tt, _ = L.twin(x, y, t, s)
                    inside = 0 <= tx < size and 0 <= ty < size
                    other = sim.body_at(tx, ty, tt) if inside else -1
                    out[3 * t + s, x, y] = body != -1 and other != body
                out[6 + t, x, y] = body == last
                out[8 + t, x, y] = body in (0, 1)
                out[10 + t, x, y] = held.get(body, -0.5)
                out[12 + t, x, y] = -0.5 if body == -1 else 0.5 * regions[body]
    out[14] = sim.robot_to_act
    out[15] = sim.friction
    return out


def cells_mask(cells, size=N + 1):
    mask = np.zeros((2, size, size), dtype=bool)
    for x, y, t in cells:
        mask[t, x, y] = True
    return mask


@pytest.fixture
def sim():
    return BridgeSim(gap=1)


def test_shape_dtype_and_names(sim):
    planes = observation_planes(sim)
    assert planes.shape == (NUM_PLANES, N + 1, N + 1) == (16, 16, 16)
    assert planes.dtype == np.float32
    assert len(PLANE_NAMES) == NUM_PLANES and len(set(PLANE_NAMES)) == NUM_PLANES


def test_initial_state(sim):
    planes = observation_planes(sim)
    support = cells_mask(sim.left_support_cells + sim.right_support_cells)
    assert support[1].sum() == 14 and not support[0].any()  # ▼(0..12, 0) and ▼(14, 0)
    np.testing.assert_array_equal(planes[8:10], support)
    # Every side of a support ▼ at y = 0 is outer: its top twin is empty, the other two lie outside.
    assert not planes[0:3].any()
    for o in (3, 4, 5):
        np.testing.assert_array_equal(planes[o], support[1])
    assert not planes[6:8].any()  # no block yet
    assert (planes[10:12] == -0.5).all()  # nothing held
    assert (planes[12] == -0.5).all()
    left, right = cells_mask(sim.left_support_cells)[1], cells_mask(sim.right_support_cells)[1]
    np.testing.assert_array_equal(planes[13][left], 0.0)
    np.testing.assert_array_equal(planes[13][right], 0.5)
    assert (planes[13][~support[1]] == -0.5).all()
    assert (planes[14] == 0).all()


def test_after_first_block(sim):
    sim.step(1)
    planes = observation_planes(sim)
    (a, b), = sim.offsets
    block = cells_mask(L.hexagon_cells(a, b))
    assert block.sum() == 6
    np.testing.assert_array_equal(planes[6:8], block)  # "last block": exactly its 6 cells
    np.testing.assert_array_equal(planes[10:12][block], 0.0)  # held by robot 0
    assert (planes[10:12][~block] == -0.5).all()
    np.testing.assert_array_equal(planes[12:14][block], 0.5)  # joined the right support's region
    assert (planes[14] == 1).all()  # robot 1 acts next
    # The hexagon has six outer sides; the support's top face stays an outer side of the support.
    assert sum(planes[o][block[o // 3]].sum() for o in range(6)) == 6
    assert planes[0:6].sum() == 6 + 3 * 14


def test_held_by_both_robots_and_last_block(sim):
    sim.step(1)
    sim.step(2)
    planes = observation_planes(sim)
    first, second = (cells_mask(L.hexagon_cells(a, b)) for a, b in sim.offsets)
    np.testing.assert_array_equal(planes[10:12][first], 0.0)
    np.testing.assert_array_equal(planes[10:12][second], 0.5)
    np.testing.assert_array_equal(planes[6:8], second)
    assert (planes[14] == 0).all()


def test_success_state_matches_reference(sim):
    for d in (1, 2, 3):
        result = sim.step(d)
    assert result.success
    planes = observation_planes(sim)
    np.testing.assert_array_equal(planes, reference_planes(sim))
    np.testing.assert_array_equal(planes[6:8], cells_mask(L.hexagon_cells(*sim.offsets[-1])))


@pytest.mark.parametrize("gap_position", ["right", "random"])
def test_random_episodes_match_reference(gap_position):
    rng = np.random.default_rng(0)
    for _ in range(6):
        sim = draw_episode(int(rng.integers(1, 8)), TaskSettings(gap_position=gap_position), rng)
        np.testing.assert_array_equal(observation_planes(sim), reference_planes(sim))
        while not sim.done:
            sim.step(int(rng.choice(np.flatnonzero(sim.valid_directions()))))
            np.testing.assert_array_equal(observation_planes(sim), reference_planes(sim))


def test_small_grid_and_out_argument():
    sim = BridgeSim(1, TaskSettings(grid_size=5, gaps=(1,)))
    play_random_episode(sim, np.random.default_rng(1))
    out = np.full((NUM_PLANES, 6, 6), 7.0, dtype=np.float32)
    assert observation_planes(sim, out=out) is out
    np.testing.assert_array_equal(out, reference_planes(sim))


def test_fast_enough(sim):
    for d in (1, 2):
        sim.step(d)
    seconds = min(timeit.repeat(lambda: observation_planes(sim), number=200, repeat=3)) / 200
    assert seconds < 500e-6, f"observation_planes took {seconds * 1e6:.0f} µs (target < 50 µs)"


def test_does_not_import_torch():
    code = "import sys, bridge.sim.observation; assert 'torch' not in sys.modules, 'torch was imported'"
    subprocess.run([sys.executable, "-c", code], check=True)
