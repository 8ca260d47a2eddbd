"""The map of low friction: which gaps can be bridged at each μ, with how few blocks, and where a tower is needed.

    python launch/towers_map.py                                   # μ 0.7 … 0.3, caps 14 and 20, gaps 1–7
    python launch/towers_map.py frictions=[0.4] block_caps=[14] out=docs/results/towers
    python launch/towers_map.py layouts=all block_caps=[14] out=docs/results/towers   # every layout of each gap

For every friction, block cap and gap, on the report's layout (``layouts=report``, the default) or on every
layout of the gap (``layouts=all``: each column the right support fits in, as :func:`bridge.sim.layouts.layouts_of`
enumerates them), the exact search gives: whether a bridge exists, its fewest blocks, the best return under
θ*, and whether every fewest-block construction starts with a tower (a second search that forbids one needs
more blocks, or finds none).

``layouts=report`` prints the table, draws one figure (gap across, μ down, colour = fewest blocks, hatched =
a tower is needed, grey = no bridge) and a picture of each tower-first construction: ``towers_map.*`` and
``tower_mu*.png``. ``layouts=all`` writes ``towers_map_all.*``: a row per μ, cap, gap and layout (JSON and
markdown), a summary per μ, cap and gap, and one figure (how many of the gap's layouts can be bridged, colour =
the median fewest blocks over those, hatching = the share of them that need a tower). Both go into the Hydra
run directory (and ``out``).
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import statistics
import time
from pathlib import Path

import hydra
import numpy as np
from hydra.core.hydra_config import HydraConfig
from matplotlib import colormaps
from matplotlib.figure import Figure
from matplotlib.patches import Patch, Rectangle
from omegaconf import DictConfig
from tqdm import tqdm

from bridge.checks import check_before_work, refusing_bad_settings
import bridge.configs  # noqa: F401  (first: registers the sim schema that conf/sim checks against)
from bridge.sim.layouts import ALL_LAYOUTS, REPORT_LAYOUT, layouts_of, report_layout
from bridge.sim.search import solve_layout
from bridge.sim.towers import no_starting_tower, starts_with_a_tower

NO_BRIDGE = "#bdbdbd"


@dataclasses.dataclass(frozen=True)
class Cell:
    """One friction, block cap, gap and layout (the right support's column)."""

    friction: float
    cap: int
    gap: int
    fewest: int | None
    optimum: float | None
    tower_needed: bool | None
    construction: tuple[int, ...]
    right_support_x: int


def cell_task(settings, friction: float, cap: int, gap: int):
    """The settings of one cell: μ fixed (no drawn range), at most ``cap`` blocks, the one gap."""
    return settings.replace(friction=friction, max_blocks=cap + 1, gaps=(gap,), friction_range=None)


def solve_cell(settings, friction: float, cap: int, gap: int, right_support_x: int | None = None) -> Cell:
    """The exact answers for one cell (three searches at most); the report's layout by default."""
    task = cell_task(settings, friction, cap, gap)
    x = report_layout(task) if right_support_x is None else right_support_x
    best = solve_layout(gap, task, x)
    if best.fewest_blocks is None:
        return Cell(friction, cap, gap, None, best.optimum, None, (), x)
    without = solve_layout(gap, task, x, theta=None, allowed=no_starting_tower).fewest_blocks
    needed = without is None or without > best.fewest_blocks
    return Cell(friction, cap, gap, best.fewest_blocks, best.optimum, needed, best.construction, x)


def map_jobs(cfg: DictConfig, settings) -> list[tuple[float, int, int, int]]:
    """``(μ, cap, gap, layout)`` of every cell, cap by cap, μ by μ, gap by gap, layout by layout.

    Raises:
        ValueError: for a ``layouts`` setting other than ``report`` or ``all``, or a gap that does not fit.
    """
    return [(float(m), int(c), int(g), x) for c in cfg.block_caps for m in cfg.frictions for g in cfg.gaps
            for x in layouts_of(int(g), settings, cfg.layouts)]


def _mark(cell: Cell) -> str:
    """Fewest blocks, ``T`` appended where a tower is needed, ``-`` where no bridge exists."""
    return "-" if cell.fewest is None else f"{cell.fewest}{'T' if cell.tower_needed else ''}"


def format_table(cells: list[Cell]) -> str:
    """Fewest blocks per gap (``T`` where a tower is needed, ``-`` where no bridge exists), a row per μ and cap."""
    gaps = sorted({c.gap for c in cells})
    lines = [f"{'cap':>4} {'μ':>5}  " + "  ".join(f"gap {g:<2}" for g in gaps)]
    for cap in sorted({c.cap for c in cells}):
        for friction in sorted({c.friction for c in cells}, reverse=True):
            row = {c.gap: c for c in cells if c.cap == cap and c.friction == friction}
            lines.append(f"{cap:>4} {friction:>5.2f}  " + "  ".join(f"{_mark(row[g]):<6}" for g in gaps))
    return "\n".join(lines)


# ------------------------------------------------------------------------------------- every layout
@dataclasses.dataclass(frozen=True)
class GapSummary:
    """One friction, cap and gap over all its layouts.

    Attributes:
        layouts: how many layouts the gap has. bridgeable: how many of them have a bridge.
        fewest: the fewest blocks of each bridgeable layout. towers: how many of those need a tower.
    """

    friction: float
    cap: int
    gap: int
    layouts: int
    bridgeable: int
    fewest: tuple[int, ...]
    towers: int

    @property
    def tower_share(self) -> float:
        """Share of the bridgeable layouts whose every fewest-block construction starts with a tower."""
        return self.towers / self.bridgeable if self.bridgeable else 0.0


def summarise(cells: list[Cell]) -> list[GapSummary]:
    """Group the cells by μ, cap and gap (in the order they first appear)."""
    groups: dict[tuple[float, int, int], list[Cell]] = {}
    for c in cells:
        groups.setdefault((c.friction, c.cap, c.gap), []).append(c)
    summaries = []
    for (friction, cap, gap), group in groups.items():
        bridged = [c for c in group if c.fewest is not None]
        summaries.append(GapSummary(friction, cap, gap, len(group), len(bridged), tuple(c.fewest for c in bridged),
                                    sum(bool(c.tower_needed) for c in bridged)))
    return summaries


def format_layout_tables(cells: list[Cell], report_x: int) -> str:
    """Markdown: a summary per μ, cap and gap, then the fewest blocks of every layout (a column per layout)."""
    summaries = summarise(cells)
    gaps = sorted({s.gap for s in summaries})
    lines = ["Bridgeable layouts / layouts, the fewest blocks over them (min–max), and on how many of them every "
             "fewest-block construction starts with a tower (T on n):",
             "", "| cap | μ | " + " | ".join(f"gap {g}" for g in gaps) + " |", "|---|---|" + "---|" * len(gaps)]
    for cap in sorted({s.cap for s in summaries}):
        for friction in sorted({s.friction for s in summaries}, reverse=True):
            row = {s.gap: s for s in summaries if s.cap == cap and s.friction == friction}
            lines.append(f"| {cap} | {friction:g} | " + " | ".join(_summary_mark(row[g]) for g in gaps) + " |")
    xs = sorted({c.right_support_x for c in cells})
    lines += ["", "Fewest blocks on every layout x (the right support's column; T: a tower first; -: no bridge; "
              f"x = {report_x} is the report's layout):", "",
              "| cap | μ | gap | " + " | ".join(f"x={x}" for x in xs) + " |", "|---|---|---|" + "---|" * len(xs)]
    for cap in sorted({c.cap for c in cells}):
        for friction in sorted({c.friction for c in cells}, reverse=True):
            for gap in gaps:
                row = {c.right_support_x: c for c in cells if (c.cap, c.friction, c.gap) == (cap, friction, gap)}
                lines.append(f"| {cap} | {friction:g} | {gap} | "
                             + " | ".join(_mark(row[x]) if x in row else "" for x in xs) + " |")
    return "\n".join(lines)


def _summary_mark(s: GapSummary) -> str:
    if not s.bridgeable:
        return f"0/{s.layouts}"
    span = f"{min(s.fewest)}" if min(s.fewest) == max(s.fewest) else f"{min(s.fewest)}–{max(s.fewest)}"
    return f"{s.bridgeable}/{s.layouts}: {span}" + (f" (T on {s.towers})" if s.towers else "")


def tower_hatch(share: float) -> str | None:
    """The hatching of a summary cell: none, sparse where some (under half) need a tower, dense from half up."""
    if share <= 0:
        return None
    return "//" if share < 0.5 else "////"


# ------------------------------------------------------------------------------------- figures
def _draw_panels(panels: dict[int, dict], frictions: list[float], gaps: list[int], values: list[int],
                 path: Path, title: str, legend: list[Patch] | None = None) -> None:
    """One panel per block cap, gap across, μ down. ``panels[cap][(μ, gap)] = (value, text, hatch)``, where a
    ``None`` value is drawn grey (no bridge) and the others on one colour scale over ``values``. With a
    ``legend`` (the every-layout map), a hatched cell's text sits on a patch of its colour, to stay legible;
    without one the figure is drawn as the report-layout map always was."""
    fig = Figure(figsize=(4.2 * len(panels) + 1.0, 0.45 * len(frictions) + 1.6 + (0.9 if legend else 0)), dpi=110)
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    low, high = (min(values), max(values)) if values else (1, 1)
    cmap = colormaps["YlGnBu"]
    for ax, (cap, cells) in zip(axes, sorted(panels.items())):
        for i, friction in enumerate(frictions):
            for j, gap in enumerate(gaps):
                value, text, hatch = cells[(friction, gap)]
                share = 0.0 if value is None else (value - low) / max(high - low, 1)
                colour = NO_BRIDGE if value is None else cmap(0.2 + 0.7 * share)
                ax.add_patch(Rectangle((j, i), 1, 1, facecolor=colour, edgecolor="white", hatch=hatch))
                ax.text(j + 0.5, i + 0.5, text, ha="center", va="center", fontsize=9 if len(text) < 4 else 8,
                        color="white" if value is not None and share > 0.6 else "black",
                        bbox=dict(facecolor=colour, edgecolor="none", pad=1.0) if hatch and legend else None)
        ax.set_xlim(0, len(gaps)), ax.set_ylim(len(frictions), 0)
        ax.set_xticks(np.arange(len(gaps)) + 0.5, [str(g) for g in gaps])
        ax.set_yticks(np.arange(len(frictions)) + 0.5, [f"{m:g}" for m in frictions])
        ax.set_xlabel("gap"), ax.set_ylabel("friction μ")
        ax.set_title(f"at most {cap} blocks", fontsize=10)
    fig.suptitle(title, fontsize=10)
    if legend:
        fig.legend(handles=legend, loc="lower center", ncol=len(legend) if len(panels) > 1 else 1, fontsize=8,
                   frameon=False)
        fig.tight_layout(rect=(0, 0.1 if len(panels) > 1 else 0.25, 1, 1))
    else:
        fig.tight_layout()
    fig.savefig(path)


def draw_map(cells: list[Cell], path: Path) -> None:
    """One panel per block cap: gap across, μ down; colour = fewest blocks, hatch = tower needed, grey = none."""
    panels: dict[int, dict] = {}
    for c in cells:
        text = "–" if c.fewest is None else str(c.fewest)
        panels.setdefault(c.cap, {})[(c.friction, c.gap)] = (c.fewest, text, "///" if c.tower_needed else None)
    _draw_panels(panels, sorted({c.friction for c in cells}, reverse=True), sorted({c.gap for c in cells}),
                 [c.fewest for c in cells if c.fewest is not None], path,
                 "Fewest blocks of a bridge on the report's layout (hatched: a tower first; grey: none)")


def draw_layouts_map(cells: list[Cell], path: Path) -> None:
    """Every layout: each cell shows bridgeable layouts / layouts; colour = the median fewest blocks over the
    bridgeable ones, hatching = the share of those that need a tower (:func:`tower_hatch`), grey = none."""
    summaries, panels = summarise(cells), {}
    for s in summaries:
        median = None if not s.bridgeable else statistics.median(s.fewest)
        text = f"{s.bridgeable}/{s.layouts}" + ("" if median is None else f"\n{median:g}")
        panels.setdefault(s.cap, {})[(s.friction, s.gap)] = (median, text, tower_hatch(s.tower_share))
    legend = [Patch(facecolor="white", edgecolor="black", hatch="//", label="some (< half) need a tower"),
              Patch(facecolor="white", edgecolor="black", hatch="////", label="half or more need a tower"),
              Patch(facecolor=NO_BRIDGE, label="no layout can be bridged")]
    _draw_panels(panels, sorted({s.friction for s in summaries}, reverse=True), sorted({s.gap for s in summaries}),
                 [v for p in panels.values() for v, _, _ in p.values() if v is not None], path,
                 "Every layout of each gap: bridgeable / all layouts;\nbelow, the median fewest blocks over the "
                 "bridgeable ones (colour)", legend)


# ------------------------------------------------------------------------------------- main
def write_report_map(cells: list[Cell], cfg: DictConfig, settings, out: Path, seconds: float) -> None:
    """The report's layout: the table, JSON, figure and a picture of each tower-first construction."""
    from bridge.sim.render import render_structure
    from bridge.sim.simulator import replay

    table = format_table(cells)
    print(f"\nFewest blocks on the report's layout (T: every fewest-block construction starts with a tower; "
          f"-: no bridge), {seconds:.0f} s:\n{table}")
    (out / "towers_map.txt").write_text(table + "\n")
    (out / "towers_map.json").write_text(json.dumps([dataclasses.asdict(c) for c in cells], indent=1))
    draw_map(cells, out / "towers_map.png")
    for c in cells:
        if c.tower_needed and c.cap == min(cfg.block_caps):
            task = cell_task(settings, c.friction, c.cap, c.gap)
            sim = replay(c.gap, c.construction, task, friction=c.friction)
            assert starts_with_a_tower(sim)
            render_structure(sim, out / f"tower_mu{c.friction:g}_gap{c.gap}.png",
                             title=f"gap {c.gap}, μ = {c.friction:g}: a tower first")


def write_layouts_map(cells: list[Cell], settings, out: Path, seconds: float) -> None:
    """Every layout: the markdown tables, JSON and figure."""
    tables = format_layout_tables(cells, report_layout(settings))
    print(f"\nEvery layout of each gap, {seconds:.0f} s:\n{tables}")
    (out / "towers_map_all.md").write_text(tables + "\n")
    (out / "towers_map_all.json").write_text(json.dumps([dataclasses.asdict(c) for c in cells], indent=1))
    draw_layouts_map(cells, out / "towers_map_all.png")


@hydra.main(version_base="1.3", config_path="../conf", config_name="towers_map")
@refusing_bad_settings
def main(cfg: DictConfig) -> None:
    """Solve every cell, print the tables, draw the map (and, on the report's layout, the tower-first constructions)."""
    settings = check_before_work(cfg, "towers_map")
    out = Path(HydraConfig.get().runtime.output_dir)
    jobs = map_jobs(cfg, settings)
    start, cells = time.perf_counter(), []
    for friction, cap, gap, x in tqdm(jobs, desc="cells", unit="cell"):
        cells.append(solve_cell(settings, friction, cap, gap, x))
    seconds = time.perf_counter() - start
    if cfg.layouts == REPORT_LAYOUT:
        write_report_map(cells, cfg, settings, out, seconds)
        copied = ["towers_map.*", "tower_mu*.png"]
    else:
        assert cfg.layouts == ALL_LAYOUTS  # map_jobs refused anything else
        write_layouts_map(cells, settings, out, seconds)
        copied = ["towers_map_all.*"]
    if cfg.out:
        target = Path(cfg.out)
        target.mkdir(parents=True, exist_ok=True)
        for pattern in copied:
            for path in out.glob(pattern):
                shutil.copy(path, target / path.name)
    print(f"\nTables and figure in {out}")


if __name__ == "__main__":
    main()
