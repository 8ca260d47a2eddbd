"""The exact search over constructions (bridge/sim/search.py): fewest blocks, none, optimum, budget, errors."""

import copy
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bridge.sim import THETA_STAR, BridgeSim, StabilityCache, TaskSettings, play_random_episode, replay
from bridge.sim.episode import Episode
from bridge.sim.layout_solution import NONE, SOLVED, UNDECIDED, construction_picture
from bridge.sim.layouts import layouts_of
from bridge.sim.search import solve_layout, solve_layouts
from bridge.sim.solvable_layouts import solvable_layouts

ROOT = Path(__file__).resolve().parents[1]
# The optimum under θ* on the report's layout, gaps 1–7 (mean 6.157).
OPTIMUM = {1: 5.0, 2: 5.8, 3: 5.9, 4: 6.3, 5: 6.4, 6: 6.8, 7: 6.9}
# A task small enough to walk every episode by brute force in a test.
SMALL = TaskSettings(grid_size=9, max_blocks=6, gaps=(1, 2, 3))


def brute_force(gap, settings, x, theta, gamma):
    """Every episode of the task by plain recursion on deep copies: (fewest blocks or None, best return)."""
    theta = np.asarray(theta, dtype=float)
    fewest, best = None, -math.inf

    def walk(sim, value):
        nonlocal fewest, best
        for d in np.flatnonzero(sim.valid_directions()):
            child = copy.deepcopy(sim)
            step = child.step(int(d))
            child_value = value + gamma ** sim.num_actions * float(theta @ step.features)
            if not child.done:
                walk(child, child_value)
                continue
            best = max(best, child_value)
            if child.success and (fewest is None or child.num_blocks < fewest):
                fewest = child.num_blocks

    walk(BridgeSim(gap, settings, right_support_x=x), 0.0)
    return fewest, best


def episode_return(solution, directions):
    return Episode.from_sim(solution.replay(directions)).discounted_return(np.array(solution.theta), solution.gamma)


def test_the_arch_is_the_fewest_block_construction_of_gap_one():
    solution = solve_layout(1, theta=None)
    assert solution.status == SOLVED and solution.solvable and solution.is_report_layout
    assert solution.fewest_blocks == 3 and solution.construction == (1, 2, 3)
    assert solution.replay().success and solution.optimum is None


@pytest.mark.parametrize("gap", sorted(OPTIMUM))
def test_optimum_under_theta_star_on_the_report_layout(gap):
    solution = solve_layout(gap)
    assert solution.status == SOLVED
    assert solution.optimum == pytest.approx(OPTIMUM[gap], abs=1e-9)
    # The episode that reaches it replays to the same return, and ends in success.
    assert episode_return(solution, solution.optimum_directions) == pytest.approx(solution.optimum, abs=1e-12)
    assert solution.replay(solution.optimum_directions).success
    assert solution.replay().num_blocks == solution.fewest_blocks <= len(solution.optimum_directions)


@pytest.mark.parametrize("gap, x", [(1, 6), (2, 9)])
def test_a_layout_where_random_play_succeeds_is_solved_with_no_more_blocks(gap, x, rng):
    settings = TaskSettings()
    for _ in range(300):
        sim = BridgeSim(gap, settings, right_support_x=x)
        play_random_episode(sim, rng)
        if sim.success:
            break
    assert sim.success, "random play should succeed here about a quarter of the time"
    solution = solve_layout(gap, settings, x, theta=None)
    assert solution.status == SOLVED and solution.fewest_blocks <= sim.num_blocks


@pytest.mark.parametrize("x", [2, 3])
def test_gap_one_next_to_the_left_edge_has_no_construction(x):
    solution = solve_layout(1, right_support_x=x, theta=None)
    assert solution.status == NONE and not solution.solvable
    assert solution.fewest_blocks is None and solution.construction == ()
    with pytest.raises(ValueError, match="has no construction"):
        solution.replay()


def test_a_copy_of_a_state_steps_on_its_own_and_shares_the_verdicts():
    sim = BridgeSim(1, cache=StabilityCache())
    sim.step(1)
    branch = sim.copy()
    branch.step(2), branch.step(3)
    assert branch.success and branch.cache is sim.cache
    fresh = replay(1, [1])
    assert sim.directions == [1] and not sim.done and sim.holding == fresh.holding
    np.testing.assert_array_equal(sim.body_grid, fresh.body_grid)
    np.testing.assert_array_equal(sim.structure().points, fresh.structure().points)


def test_the_task_friction_is_the_one_asked_for():
    solution = solve_layout(2, friction=0.5, theta=None)
    assert solution.settings.friction == 0.5 and solution.replay().friction == 0.5


def test_a_tiny_node_budget_leaves_the_layout_undecided():
    solution = solve_layout(7, node_budget=5)
    assert solution.status == UNDECIDED and solution.nodes == 5 and not solution.solvable


@pytest.mark.parametrize("gamma", [1.0, 0.9])
def test_the_search_agrees_with_brute_force_on_a_small_task(gamma):
    theta = THETA_STAR if gamma == 1.0 else (0.3, -0.7, 2.0, -1.0, 0.2, 0.1)  # a reward that likes long episodes
    statuses = set()
    for gap in SMALL.gaps:
        for x in layouts_of(gap, SMALL):
            solution = solve_layout(gap, SMALL, x, theta=theta, gamma=gamma)
            fewest, best = brute_force(gap, SMALL, x, theta, gamma)
            assert solution.fewest_blocks == fewest, (gap, x)
            assert solution.optimum == pytest.approx(best, abs=1e-9), (gap, x)
            assert episode_return(solution, solution.optimum_directions) == pytest.approx(best, abs=1e-9)
            statuses.add(solution.status)
    assert statuses == {SOLVED, NONE}  # the small task has layouts of both kinds


def test_solvable_layouts_are_those_the_search_solves_and_are_computed_once():
    from bridge.sim.solvable_layouts import _solvable_layouts_of_gap

    solutions = solve_layouts(SMALL, theta=None)
    expected = {g: tuple(s.right_support_x for s in solutions if s.gap == g and s.status == SOLVED)
                for g in SMALL.gaps}
    assert solvable_layouts(SMALL) == expected
    hits = _solvable_layouts_of_gap.cache_info().hits
    # The gap position and the other settings do not change the answer, so they share the cached one.
    assert solvable_layouts(SMALL.replace(gap_position="random", cache=False)) == expected
    assert _solvable_layouts_of_gap.cache_info().hits == hits + len(SMALL.gaps)


def test_solve_layouts_visits_every_layout_or_the_report_one_in_order():
    seen = []
    solutions = solve_layouts(SMALL, gaps=[2], layouts="report", theta=None, progress=seen.append)
    assert [(s.gap, s.right_support_x) for s in solutions] == [(2, 8)] and seen == solutions
    assert layouts_of(2, SMALL) == (3, 4, 5, 6, 7, 8)


def test_the_text_picture_of_the_arch():
    assert construction_picture(solve_layout(1, theta=None).replay()) == "\n".join([
        "     (2)",
        "  (3)   (1)",
        "======= ===",  # the tops of the left and the right support, 1 edge (2 characters) apart
    ])


@pytest.mark.parametrize("call, match", [
    (lambda: solve_layout(0), r"gap must be an integer in 1\.\.13.*got 0"),
    (lambda: solve_layout(3, right_support_x=3), r"right_support_x must be in 4\.\.14.*got 3"),
    (lambda: solve_layout(1, theta=(1.0, 2.0)), r"theta must be 6 finite numbers.*\(1\.0, 2\.0\)"),
    (lambda: solve_layout(1, gamma=0.0), r"gamma must be a number in \(0, 1\], got 0\.0"),
    (lambda: solve_layout(1, gamma=1.5), r"gamma must be a number in \(0, 1\], got 1\.5"),
    (lambda: solve_layout(1, node_budget=0), r"node_budget must be an integer ≥ 1, got 0"),
    (lambda: solve_layout(1, settings={"grid_size": 15}), r"settings must be a TaskSettings, got dict"),
    (lambda: solve_layouts(layouts="left"), r"layouts must be one of all, report; got 'left'"),
    (lambda: solve_layouts(gaps=[]), r"gaps must name at least one gap"),
])
def test_bad_input_names_the_value_and_what_is_allowed(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_the_launcher_prints_the_table_and_writes_the_pictures(tmp_path):
    out = subprocess.run(
        [sys.executable, str(ROOT / "launch" / "solve.py"), "sim.grid_size=9", "sim.max_blocks=6", "gaps=[1,2]",
         f"hydra.run.dir={tmp_path}"],
        capture_output=True, text=True, timeout=300, cwd=ROOT,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert "gap 1: " in out.stdout and "none at x = " in out.stdout and "0 undecided" in out.stdout
    assert (tmp_path / "fewest_gap1.png").stat().st_size > 0 and (tmp_path / "solve.txt").exists()
    rows = json.loads((tmp_path / "solutions.json").read_text())
    assert {(r["gap"], r["right_support_x"]) for r in rows} == {(g, x) for g in (1, 2) for x in range(g + 1, 9)}
