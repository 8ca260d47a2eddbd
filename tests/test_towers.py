"""The tower detector on hand-built constructions."""

import math

import pytest

from bridge.sim import BridgeSim
from bridge.sim.towers import Tower, starts_with_a_tower, towers


def built(gap, directions):
    sim = BridgeSim(gap)
    for d in directions:
        sim.step(d)
    return sim


def test_an_arch_has_no_tower():
    sim = built(1, [1, 2, 3])
    assert sim.success and towers(sim) == [] and not starts_with_a_tower(sim)


def test_up_up_then_span_starts_with_a_tower_on_the_right_support():
    sim = built(5, [1, 1, 2, 2, 3])
    assert towers(sim) == [Tower("right", 0, 2)] and starts_with_a_tower(sim)
    assert towers(built(5, [1, 1, 1])) == [Tower("right", 0, 3)]


def test_blocks_stacked_up_away_from_any_support_are_no_tower():
    sim = built(6, [1, 2, 1, 1])  # the second block hangs beside the first; the stack on it touches no support
    assert towers(sim) == [] and not starts_with_a_tower(sim)


@pytest.mark.parametrize("directions", [[1], [1, 2], [1, 2, 2]])
def test_one_block_on_a_support_is_not_a_tower(directions):
    assert towers(built(4, directions)) == []


def test_a_tower_is_needed_exactly_where_friction_is_low():
    from bridge.sim import TaskSettings
    from bridge.sim.search import solve_layout
    from bridge.sim.towers import no_starting_tower, tower_needed

    assert tower_needed(3) is False  # μ 0.7: 5 blocks, no tower
    low = TaskSettings(friction=0.4)
    assert tower_needed(3, low) is True  # μ 0.4: up, up, then span (7 blocks)
    best = solve_layout(3, low, theta=None)
    assert best.fewest_blocks == 7 and starts_with_a_tower(best.replay())
    assert solve_layout(3, TaskSettings(), theta=None, allowed=no_starting_tower).fewest_blocks == 5


def test_the_map_at_low_friction(tmp_path):
    """launch/towers_map.py at μ 0.4: gaps 1–5 bridge with 3 3 7 7 7 blocks, a tower first on 3–5; 6–7 none."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "launch/towers_map.py", "frictions=[0.4]", "block_caps=[14]",
                          f"hydra.run.dir={tmp_path}", f"out={tmp_path / 'copy'}"],
                         cwd=root, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    row = next(line for line in out.stdout.splitlines() if line.strip().startswith("14  0.40"))
    assert row.split()[2:] == ["3", "3", "7T", "7T", "7T", "-", "-"]
    assert (tmp_path / "copy" / "towers_map.png").exists() and (tmp_path / "tower_mu0.4_gap3.png").exists()


def test_towers_on_both_supports():
    """The fewest-block bridge over gap 3 at μ 0.35 stands on a tower at each support."""
    from bridge.sim import TaskSettings
    from bridge.sim.simulator import replay

    sim = replay(3, [1, 1, 1, 3, 4, 2, 3, 3, 1, 1], TaskSettings(friction=0.35))
    assert sim.success and towers(sim) == [Tower("right", 0, 3), Tower("left", 7, 3)]



def run_map(tmp_path, *overrides):
    """launch/towers_map.py with Hydra overrides, its run directory ``tmp_path``; the finished process."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    return subprocess.run([sys.executable, "launch/towers_map.py", *overrides, f"hydra.run.dir={tmp_path}"],
                          cwd=root, capture_output=True, text=True, timeout=300)


def test_the_map_on_every_layout_has_a_row_per_layout_and_agrees_on_the_report_layout(tmp_path):
    """layouts=all on μ 0.4, gap 3, at most 7 blocks: one cell per layout x = 4 … 14, and the report's one
    (x = 14) is the cell of the report-layout map (7 blocks, a tower first)."""
    import json

    from bridge.sim import TaskSettings
    from bridge.sim.layouts import layouts_of

    tiny = ["frictions=[0.4]", "block_caps=[7]", "gaps=[3]"]
    every, report = run_map(tmp_path / "all", *tiny, "layouts=all"), run_map(tmp_path / "report", *tiny)
    assert every.returncode == 0 and report.returncode == 0, (every.stderr + report.stderr)[-2000:]
    cells = json.loads((tmp_path / "all" / "towers_map_all.json").read_text())
    assert [c["right_support_x"] for c in cells] == list(layouts_of(3, TaskSettings())) == list(range(4, 15))
    [on_report] = json.loads((tmp_path / "report" / "towers_map.json").read_text())
    assert cells[-1] == on_report and on_report["fewest"] == 7 and on_report["tower_needed"]
    assert "| 7 | 0.4 | 3 |" in (tmp_path / "all" / "towers_map_all.md").read_text()
    assert (tmp_path / "all" / "towers_map_all.png").exists()


def test_the_map_refuses_an_unknown_layouts_setting(tmp_path):
    out = run_map(tmp_path, "frictions=[0.4]", "block_caps=[7]", "gaps=[3]", "layouts=random")
    assert out.returncode != 0 and out.stderr.strip() == "error: layouts=random: allowed: one of all, report"


def test_an_evaluation_counts_the_successes_that_begin_with_a_tower():
    from bridge.agents.evaluate import summarize

    tower, arch, unfinished = built(1, [1, 1, 3, 3]), built(1, [1, 2, 3]), built(2, [1, 1])
    assert tower.success and arch.success and starts_with_a_tower(tower) and not starts_with_a_tower(arch)
    results = summarize([tower, arch, tower, unfinished], greedy=False)
    assert results[1].tower_first == pytest.approx(2 / 3)
    assert math.isnan(results[2].tower_first)  # no success on gap 2: no share
    from bridge.tracking.results import evaluation_table

    table = evaluation_table({"": results})
    assert table["tower first"][0] == pytest.approx(2 / 3, abs=1e-3) and table["tower first"].isna()[1]
    assert summarize([arch], greedy=True)[1].tower_first == 0.0
