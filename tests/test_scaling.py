"""bridge.benchmarks.scaling: its measuring functions on tiny grids, its argument parsing; its tables; and
benchmarks/bench_scale.py, the script that runs them."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bridge.benchmarks.scaling import (ForwardTask, growth_exponent, parse_forward, release_holding, scaled_task,
                                       surviving_states, time_sac, time_stability, transitions_to_solve)
from bridge.benchmarks.scaling_report import forward_table, stability_table
from bridge.sim import BridgeSim

ROOT = Path(__file__).resolve().parents[1]


def test_the_walk_reaches_only_states_that_survive_their_next_release():
    sim = BridgeSim(3, scaled_task(11))
    states = surviving_states(sim, np.random.default_rng(0), nodes=60)
    assert max(s.num_blocks for s in states) >= 6  # deeper than plain random play's typical end
    for state in states:
        assert not state.done and state.check_stability(release_holding(state)).stable


def test_stability_rows_cover_each_grid_and_larger_structures_cost_more():
    rows = time_stability([9, 11], walks=3, nodes=60, seed=0)
    assert {r.grid for r in rows} == {9, 11}
    for grid in (9, 11):
        mine = [r for r in rows if r.grid == grid]
        assert [r.low for r in mine] == sorted(r.low for r in mine) and all(r.median_ms > 0 for r in mine)
        assert all(r.low <= r.mean_blocks <= r.high for r in mine)
        assert [r.mean_points for r in mine] == sorted(r.mean_points for r in mine)
    biggest = [r for r in rows if r.grid == 11]
    assert len(biggest) >= 2 and biggest[-1].median_ms > biggest[0].median_ms
    assert "grid 11: ms/solve grows as blocks^" in stability_table(rows)


def test_sac_rows_have_a_row_per_grid_and_the_network_grows_with_the_grid():
    rows = time_sac([7, 9], updates=2)
    assert [r.grid for r in rows] == [7, 9]
    assert all(r.ms_per_update > 0 and r.env_steps_per_s > 0 for r in rows)
    # agent=fast: one 3×3 convolution of 8 channels, so 8·(N + 1 − 2)² features reach the first linear layer.
    assert [r.encoder_features for r in rows] == [8 * 6 * 6, 8 * 8 * 8]
    assert rows[1].parameters > rows[0].parameters


def test_forward_rl_reports_transitions_or_not_solved_within_its_budget():
    rows = transitions_to_solve([ForwardTask(7, 1, 1152)], eval_every=256, threads=1)
    (row,) = rows
    assert row.updates > 0  # past the preset's 1000-transition warm-up
    if row.solved:
        assert row.transitions <= 1152 + 64
    else:
        assert row.transitions >= 1152 and "not solved within 1152" in forward_table(rows)


def test_forward_specs_parse_ranges_lists_and_budgets():
    tasks = parse_forward(["15:1-3", "25:4,8@10000"], budget=500)
    assert [(t.grid, t.gap, t.budget) for t in tasks] == [
        (15, 1, 500), (15, 2, 500), (15, 3, 500), (25, 4, 10000), (25, 8, 10000)]
    with pytest.raises(ValueError, match=r"--forward takes GRID:GAPS\[@BUDGET\]"):
        parse_forward(["15-1"], budget=500)
    with pytest.raises(ValueError, match="gap must be an integer in 1..13 for grid_size=15"):
        parse_forward(["15:14"], budget=500)


def test_growth_exponent_is_one_for_linear_and_two_for_quadratic_growth():
    x = [1.0, 2.0, 4.0]
    assert growth_exponent(x, x) == pytest.approx(1.0)
    assert growth_exponent(x, [v * v for v in x]) == pytest.approx(2.0)


@pytest.mark.timeout(240)
def test_the_script_prints_its_tables_and_draws_its_figures(tmp_path):
    out = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "bench_scale.py"), "--grids", "7", "--walks", "1", "--nodes", "20",
         "--updates", "1", "--forward", "7:1@128", "--eval-every", "64", "--threads", "1", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=200, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    for title in ("Stability check", "SAC update, agent=fast", "Forward RL"):
        assert title in out.stdout
    assert sorted(p.name for p in tmp_path.glob("*.png")) == ["forward.png", "sac.png", "stability.png"]
