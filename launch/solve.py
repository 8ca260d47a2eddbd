"""The exact search over constructions: fewest blocks, the optimum under θ*, and the layouts with none.

    python launch/solve.py                            # every gap of the task, every layout
    python launch/solve.py layouts=report gaps=[1,7]  # the report's layout only
    python launch/solve.py sim.friction=0.5 pictures=false

Prints one row per gap and layout (status, fewest blocks and one such construction, the optimum under θ*,
nodes, seconds), the report's layout per gap with the mean optimum, the layouts that no construction
bridges, and a text picture of each gap's fewest-block construction on the report's layout. Writes the
table (``solve.txt``), every solution (``solutions.json``) and a PNG per gap into the Hydra run directory.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig
from tqdm import tqdm

from bridge.checks import check_before_work, refusing_bad_settings
import bridge.configs  # noqa: F401  (first: registers the sim schema that conf/sim checks against)
from bridge.sim import THETA_STAR
from bridge.sim.layout_solution import NONE, UNDECIDED, LayoutSolution, construction_picture
from bridge.sim.layouts import layout_tasks, report_layout
from bridge.sim.search import solve_layout

log = logging.getLogger("solve")


def format_table(solutions: list[LayoutSolution]) -> str:
    """One fixed-width row per gap and layout."""
    lines = [f"{'gap':>3} {'x':>3}  {'status':<9} {'fewest':>6}  {'construction':<28} {'optimum θ*':>10}"
             f" {'nodes':>7} {'seconds':>7}"]
    for s in solutions:
        fewest = "-" if s.fewest_blocks is None else str(s.fewest_blocks)
        construction = " ".join(map(str, s.construction)) or "-"
        optimum = "-" if s.optimum is None else f"{s.optimum:.2f}"
        lines.append(f"{s.gap:>3} {s.right_support_x:>3}  {s.status:<9} {fewest:>6}  {construction:<28}"
                     f" {optimum:>10} {s.nodes:>7} {s.seconds:>7.2f}")
    return "\n".join(lines)


def format_summary(solutions: list[LayoutSolution], seconds: float) -> str:
    """The report's layout per gap, the layouts each gap has without a construction, and the totals."""
    gaps = sorted({s.gap for s in solutions})
    lines = []
    report = [s for s in solutions if s.is_report_layout]
    if report:
        fewest = ", ".join("-" if s.fewest_blocks is None else str(s.fewest_blocks) for s in report)
        lines.append(f"Report's layout (x = {report_layout(report[0].settings)}), gaps {', '.join(map(str, gaps))}:")
        lines.append(f"  fewest blocks       {fewest}")
        optima = [s.optimum for s in report if s.optimum is not None]
        if optima:
            values = ", ".join(f"{v:.1f}" for v in optima)
            lines.append(f"  optimum under θ*    {values}  (mean {sum(optima) / len(optima):.3f})")
    lines.append("Layouts per gap (solvable of all; those with none):")
    for gap in gaps:
        rows = [s for s in solutions if s.gap == gap]
        none = [s.right_support_x for s in rows if s.status == NONE]
        undecided = [s.right_support_x for s in rows if s.status == UNDECIDED]
        solvable = sum(s.solvable for s in rows)
        line = f"  gap {gap}: {solvable:>2} of {len(rows):>2} solvable; none at x = {', '.join(map(str, none)) or '-'}"
        if undecided:
            line += f"; undecided at x = {', '.join(map(str, undecided))}"
        lines.append(line)
    undecided = sum(s.status == UNDECIDED for s in solutions)
    lines.append(f"{len(solutions)} layouts, {sum(s.nodes for s in solutions)} nodes, {undecided} undecided, "
                 f"{seconds:.1f} s")
    return "\n".join(lines)


@hydra.main(version_base="1.3", config_path="../conf", config_name="solve")
@refusing_bad_settings
def main(cfg: DictConfig) -> None:
    """Solve every layout asked for; print and write the table, the summary and the pictures."""
    settings = check_before_work(cfg, "solve")
    out = Path(HydraConfig.get().runtime.output_dir)
    tasks = layout_tasks(settings, list(cfg.gaps), cfg.layouts)
    start = time.perf_counter()
    solutions = []
    with tqdm(tasks, desc="layouts", unit="layout") as bar:
        for gap, x in bar:
            bar.set_postfix_str(f"gap {gap}, x = {x}")
            solutions.append(solve_layout(gap, settings, x, theta=THETA_STAR, gamma=cfg.gamma,
                                          node_budget=cfg.node_budget))
    seconds = time.perf_counter() - start
    table, summary = format_table(solutions), format_summary(solutions, seconds)
    print(f"\nConstructions, μ = {settings.friction}, at most {settings.max_blocks - 1} blocks, grid "
          f"{settings.grid_size}, γ = {cfg.gamma}:\n{table}\n\n{summary}")
    (out / "solve.txt").write_text(f"{table}\n\n{summary}\n")
    (out / "solutions.json").write_text(json.dumps([s.to_dict() for s in solutions], indent=1))
    if cfg.pictures:
        _pictures(solutions, out)
    print(f"\nTable, solutions and pictures in {out}")


def _pictures(solutions: list[LayoutSolution], out: Path) -> None:
    """A text picture and a PNG of each gap's fewest-block construction on the report's layout."""
    from bridge.sim.render import render_structure  # matplotlib only when pictures are asked for

    for s in solutions:
        if not (s.is_report_layout and s.construction):
            continue
        sim = s.replay()
        print(f"\ngap {s.gap}, x = {s.right_support_x}: {s.fewest_blocks} blocks, directions "
              f"{' '.join(map(str, s.construction))}\n{construction_picture(sim)}")
        render_structure(sim, out / f"fewest_gap{s.gap}.png", title=f"gap {s.gap}: fewest blocks")


if __name__ == "__main__":
    main()
