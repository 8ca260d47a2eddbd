"""The map of low friction: which gaps can be bridged at each μ, with how few blocks, and where a tower is needed.

    python launch/towers_map.py                                   # μ 0.7 … 0.3, caps 14 and 20, gaps 1–7
    python launch/towers_map.py frictions=[0.4] block_caps=[14] out=docs/towers

For every friction, block cap and gap on the report's layout, the exact search gives: whether a bridge exists,
its fewest blocks, the best return under θ*, and whether every fewest-block construction starts with a
tower (a second search that forbids one needs more blocks, or finds none). Prints the table, draws one
figure (gap across, μ down, colour = fewest blocks, hatched = a tower is needed, grey = no bridge) and a
picture of each tower-first construction, into the Hydra run directory (and ``out``).
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from pathlib import Path

import hydra
import numpy as np
from hydra.core.hydra_config import HydraConfig
from matplotlib import colormaps
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle
from omegaconf import DictConfig
from tqdm import tqdm

from bridge.configs import task_settings  # first: registers the sim schema that conf/sim checks against
from bridge.sim.search import solve_layout
from bridge.sim.towers import no_starting_tower, starts_with_a_tower


@dataclasses.dataclass(frozen=True)
class Cell:
    """One friction, block cap and gap on the report's layout."""

    friction: float
    cap: int
    gap: int
    fewest: int | None
    optimum: float | None
    tower_needed: bool | None
    construction: tuple[int, ...]


def solve_cell(settings, friction: float, cap: int, gap: int) -> Cell:
    """The exact answers for one cell (three searches at most)."""
    task = settings.replace(friction=friction, max_blocks=cap + 1, gaps=(gap,), friction_range=None)
    best = solve_layout(gap, task)
    if best.fewest_blocks is None:
        return Cell(friction, cap, gap, None, best.optimum, None, ())
    without = solve_layout(gap, task, theta=None, allowed=no_starting_tower).fewest_blocks
    needed = without is None or without > best.fewest_blocks
    return Cell(friction, cap, gap, best.fewest_blocks, best.optimum, needed, best.construction)


def format_table(cells: list[Cell]) -> str:
    """Fewest blocks per gap (``T`` where a tower is needed, ``-`` where no bridge exists), a row per μ and cap."""
    gaps = sorted({c.gap for c in cells})
    lines = [f"{'cap':>4} {'μ':>5}  " + "  ".join(f"gap {g:<2}" for g in gaps)]
    for cap in sorted({c.cap for c in cells}):
        for friction in sorted({c.friction for c in cells}, reverse=True):
            row = {c.gap: c for c in cells if c.cap == cap and c.friction == friction}
            marks = ["-" if row[g].fewest is None else f"{row[g].fewest}{'T' if row[g].tower_needed else ''}"
                     for g in gaps]
            lines.append(f"{cap:>4} {friction:>5.2f}  " + "  ".join(f"{m:<6}" for m in marks))
    return "\n".join(lines)


def draw_map(cells: list[Cell], path: Path) -> None:
    """One panel per block cap: gap across, μ down; colour = fewest blocks, hatch = tower needed, grey = none."""
    caps, gaps = sorted({c.cap for c in cells}), sorted({c.gap for c in cells})
    frictions = sorted({c.friction for c in cells}, reverse=True)
    fig = Figure(figsize=(4.2 * len(caps) + 1.0, 0.45 * len(frictions) + 1.6), dpi=110)
    axes = fig.subplots(1, len(caps), squeeze=False)[0]
    fewest_all = [c.fewest for c in cells if c.fewest is not None] or [1]
    norm_low, norm_high = min(fewest_all), max(fewest_all)
    cmap = colormaps["YlGnBu"]
    for ax, cap in zip(axes, caps):
        for i, friction in enumerate(frictions):
            for j, gap in enumerate(gaps):
                cell = next(c for c in cells if c.cap == cap and c.friction == friction and c.gap == gap)
                share = 0.0
                if cell.fewest is None:
                    colour, text = "#bdbdbd", "–"
                else:
                    share = (cell.fewest - norm_low) / max(norm_high - norm_low, 1)
                    colour, text = cmap(0.2 + 0.7 * share), str(cell.fewest)
                ax.add_patch(Rectangle(
                    (j, i), 1, 1, facecolor=colour, edgecolor="white", hatch="///" if cell.tower_needed else None))
                ax.text(j + 0.5, i + 0.5, text, ha="center", va="center", fontsize=9,
                        color="white" if cell.fewest and share > 0.6 else "black")
        ax.set_xlim(0, len(gaps)), ax.set_ylim(len(frictions), 0)
        ax.set_xticks(np.arange(len(gaps)) + 0.5, [str(g) for g in gaps])
        ax.set_yticks(np.arange(len(frictions)) + 0.5, [f"{m:g}" for m in frictions])
        ax.set_xlabel("gap"), ax.set_ylabel("friction μ")
        ax.set_title(f"at most {cap} blocks", fontsize=10)
    fig.suptitle("Fewest blocks of a bridge on the report's layout (hatched: a tower first; grey: none)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)


@hydra.main(version_base="1.3", config_path="../conf", config_name="towers_map")
def main(cfg: DictConfig) -> None:
    """Solve every cell, print the table, draw the map and the tower-first constructions."""
    from bridge.sim.render import render_structure
    from bridge.sim.simulator import replay

    settings = task_settings(cfg.sim)
    out = Path(HydraConfig.get().runtime.output_dir)
    jobs = [(float(m), int(c), int(g)) for c in cfg.block_caps for m in cfg.frictions for g in cfg.gaps]
    start, cells = time.perf_counter(), []
    for friction, cap, gap in tqdm(jobs, desc="cells", unit="cell"):
        cells.append(solve_cell(settings, friction, cap, gap))
    table = format_table(cells)
    print(f"\nFewest blocks on the report's layout (T: every fewest-block construction starts with a tower; "
          f"-: no bridge), {time.perf_counter() - start:.0f} s:\n{table}")
    (out / "towers_map.txt").write_text(table + "\n")
    (out / "towers_map.json").write_text(json.dumps([dataclasses.asdict(c) for c in cells], indent=1))
    draw_map(cells, out / "towers_map.png")
    for c in cells:
        if c.tower_needed and c.cap == min(cfg.block_caps):
            task = settings.replace(friction=c.friction, max_blocks=c.cap + 1, gaps=(c.gap,), friction_range=None)
            sim = replay(c.gap, c.construction, task, friction=c.friction)
            assert starts_with_a_tower(sim)
            render_structure(sim, out / f"tower_mu{c.friction:g}_gap{c.gap}.png",
                             title=f"gap {c.gap}, μ = {c.friction:g}: a tower first")
    if cfg.out:
        target = Path(cfg.out)
        target.mkdir(parents=True, exist_ok=True)
        for path in out.glob("towers_map.*"):
            shutil.copy(path, target / path.name)
        for path in out.glob("tower_mu*.png"):
            shutil.copy(path, target / path.name)
    print(f"\nTable, figure and pictures in {out}")


if __name__ == "__main__":
    main()
