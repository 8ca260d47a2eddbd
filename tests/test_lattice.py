"""Geometry of the triangular lattice and the hexagon (docs/task-and-physics.md#lattice)."""

import itertools
import math

import numpy as np
import pytest

from bridge.sim import BridgeSim
from bridge.sim import lattice as L


@pytest.mark.parametrize("x,y,t,s", list(itertools.product(range(3), range(3), range(2), range(3))))
def test_twin_is_an_involution_onto_the_same_edge_of_the_other_orientation(x, y, t, s):
    tw = L.twin(x, y, t, s)
    assert L.twin(*tw) == (x, y, t, s)
    assert tw[2] == 1 - t
    a, b = L.side_vertices(x, y, t, s)
    c, d = L.side_vertices(*tw)
    assert {tuple(np.round(a, 9)), tuple(np.round(b, 9))} == {tuple(np.round(c, 9)), tuple(np.round(d, 9))}


@pytest.mark.parametrize("t,s", list(itertools.product(range(2), range(3))))
def test_outward_normals_point_away_from_the_triangle(t, s):
    a, b = (np.array(v) for v in L.side_vertices(4, 4, t, s))
    midpoint = (a + b) / 2
    normal = L.unit_vector(L.OUTWARD_NORMAL_DEG[L.orientation(t, s)])
    assert np.dot(midpoint - np.array(L.triangle_centroid(4, 4, t)), normal) > 0
    assert abs(np.dot(b - a, normal)) < 1e-12


def test_facing_orientations_are_opposite():
    for o in range(6):
        assert (L.OUTWARD_NORMAL_DEG[o] - L.OUTWARD_NORMAL_DEG[(o + 3) % 6]) % 360 == 180


def test_hexagon_is_a_regular_hexagon_of_mass_six_centred_at_reference():
    cells = L.hexagon_cells(0, 0)
    assert len(set(cells)) == 6
    centroid = np.mean([L.triangle_centroid(*c) for c in cells], axis=0)
    np.testing.assert_allclose(centroid, L.HEXAGON_REFERENCE_CENTRE, atol=1e-12)
    np.testing.assert_allclose(centroid, (1.5, math.sqrt(3) / 2))
    corners = L.hexagon_vertices(0, 0)
    np.testing.assert_allclose(np.linalg.norm(corners - centroid, axis=1), 1.0)
    # Every triangle vertex is either the centre or a corner.
    for c in cells:
        for v in L.triangle_vertices(*c):
            d = np.linalg.norm(corners - v, axis=1).min()
            assert d < 1e-12 or np.linalg.norm(np.array(v) - centroid) < 1e-12
    assert len(L.HEXAGON_OUTER_SIDES) == 6
    assert sorted(L.orientation(t, s) for _, _, t, s in L.HEXAGON_OUTER_SIDES) == list(range(6))


@pytest.mark.parametrize("d", range(6))
def test_direction_offsets_put_the_new_centre_at_sqrt3_and_30_plus_60d_degrees(d):
    delta = np.subtract(L.hexagon_centre(*L.DIRECTION_OFFSETS[d]), L.hexagon_centre(0, 0))
    np.testing.assert_allclose(delta, math.sqrt(3) * L.unit_vector(30 + 60 * d), atol=1e-12)


def test_first_block_sits_above_the_right_support():
    sim = BridgeSim(gap=3)
    assert sim.valid_directions().tolist() == [False, True, False, False, False, False]
    result = sim.step(1)
    np.testing.assert_allclose(result.centre, (14.5, math.sqrt(3) / 2))
    np.testing.assert_allclose(sim.centres(), [(14.5, math.sqrt(3) / 2)])
    assert sim.holding == [0, None]


def test_supports_leave_a_gap_of_g_edges():
    for g in range(1, 14):
        sim = BridgeSim(gap=g)
        left_right_edge = max(L.side_vertices(x, y, t, 0)[1][0] for x, y, t in sim.left_support_cells)
        right_left_edge = min(L.side_vertices(x, y, t, 0)[0][0] for x, y, t in sim.right_support_cells)
        assert right_left_edge - left_right_edge == pytest.approx(g)
        assert right_left_edge == 14 and sim.right_support_cells == [(14, 0, 1)]
