"""The tables and figures of :mod:`bridge.benchmarks.scaling`'s measurements: text with growth exponents, and PNGs
(``benchmarks/bench_scale.py`` draws them in ``docs/results/scaling/``; ``docs/results/scaling.md`` explains them).
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from bridge.benchmarks.scaling import LARGE_STRUCTURE, ForwardRow, SACRow, StabilityRow, growth_exponent, outcome


def stability_table(rows: Sequence[StabilityRow]) -> str:
    """The stability rows as text, with each grid's growth exponents (all bins, and large structures only)."""
    lines = ["Stability check (Clarabel direct, no cache) of structures reached by random play",
             f"{'grid':>4} {'blocks':>7} {'states':>6} {'mean blocks':>11} {'contact pts':>11} {'pts/block':>9} "
             f"{'LP vars':>7} {'ms/solve':>8}"]
    for r in rows:
        lines.append(f"{r.grid:>4} {f'{r.low}-{r.high}':>7} {r.states:>6} {r.mean_blocks:>11.1f} "
                     f"{r.mean_points:>11.1f} {r.mean_points / r.mean_blocks:>9.2f} {r.mean_variables:>7.0f} "
                     f"{r.median_ms:>8.3f}")
    for grid in sorted({r.grid for r in rows}):
        mine = [r for r in rows if r.grid == grid]
        large = [r for r in mine if r.mean_blocks >= LARGE_STRUCTURE]
        lines.append(f"grid {grid}: ms/solve grows as {_stability_growth(mine)}" + (
            f"; from {LARGE_STRUCTURE} blocks on as {_stability_growth(large)}" if len(large) > 1 else ""))
    return "\n".join(lines)


def _stability_growth(rows: Sequence[StabilityRow]) -> str:
    ms = [r.median_ms for r in rows]
    return (f"blocks^{growth_exponent([r.mean_blocks for r in rows], ms):.2f}, "
            f"contact points^{growth_exponent([r.mean_points for r in rows], ms):.2f}")


def plot_stability(rows: Sequence[StabilityRow], path: Path) -> None:
    """ms per solve against mean blocks of each bin, a line per grid."""
    fig, ax = _figure()
    for grid in sorted({r.grid for r in rows}):
        mine = [r for r in rows if r.grid == grid]
        ax.plot([r.mean_blocks for r in mine], [r.median_ms for r in mine], marker="o", label=f"grid {grid}")
    ax.set(xlabel="blocks in the structure (bin mean)", ylabel="ms per stability solve (median)",
           title="Stability check against structure size")
    _finish(fig, ax, path)


def sac_table(rows: Sequence[SACRow], agent: str = "fast") -> str:
    """The SAC rows as text, with the growth exponents against grid and against the encoder's output size."""
    lines = [f"SAC update, agent={agent}, {torch.get_num_threads()} torch threads",
             f"{'grid':>4} {'encoder out':>11} {'parameters':>10} {'ms/update':>9} {'env steps/s':>11}"]
    for r in rows:
        lines.append(f"{r.grid:>4} {r.encoder_features:>11} {r.parameters:>10} {r.ms_per_update:>9.1f} "
                     f"{r.env_steps_per_s:>11.0f}")
    ms = [r.ms_per_update for r in rows]
    lines.append(f"ms/update grows as grid^{growth_exponent([r.grid for r in rows], ms):.2f}, "
                 f"encoder out^{growth_exponent([r.encoder_features for r in rows], ms):.2f}; "
                 f"parameters as grid^{growth_exponent([r.grid for r in rows], [r.parameters for r in rows]):.2f}")
    return "\n".join(lines)


def plot_sac(rows: Sequence[SACRow], path: Path) -> None:
    """ms per update against grid size."""
    fig, ax = _figure()
    grids = np.array([r.grid for r in rows], dtype=float)
    ax.plot(grids, [r.ms_per_update for r in rows], marker="o", label="measured")
    ax.plot(grids, rows[0].ms_per_update * (grids / grids[0]) ** 2, linestyle="--", color="grey",
            label=f"∝ N², through grid {rows[0].grid}")
    for r in rows:
        ax.annotate(f"{r.parameters / 1e3:.0f}k params", (r.grid, r.ms_per_update), textcoords="offset points",
                    xytext=(6, -4), fontsize=8)
    ax.set(xlabel="grid size N", ylabel="ms per SAC update (median)",
           title="SAC update (agent=fast) against grid size")
    _finish(fig, ax, path)


def forward_table(rows: Sequence[ForwardRow]) -> str:
    """The forward-RL rows as text."""
    lines = ["Forward RL (agent=fast, reward θ*) on one gap: transitions until the greedy probe succeeds",
             f"{'grid':>4} {'gap':>3} {'seed':>4} {'transitions to solve':>26} {'updates':>7} {'minutes':>7} "
             f"{'ms/transition':>13}"]
    for r in rows:
        lines.append(f"{r.grid:>4} {r.gap:>3} {r.seed:>4} {outcome(r):>26} {r.updates:>7} {r.minutes:>7.1f} "
                     f"{r.ms_per_transition:>13.1f}")
    return "\n".join(lines)


def plot_forward(rows: Sequence[ForwardRow], path: Path) -> None:
    """Transitions to solve against gap, a line per grid; an open marker at the budget where unsolved."""
    fig, ax = _figure()
    for grid in sorted({r.grid for r in rows}):
        mine = [r for r in rows if r.grid == grid]
        line, = ax.plot([r.gap for r in mine], [r.transitions for r in mine], marker="o", label=f"grid {grid}")
        unsolved = [r for r in mine if not r.solved]
        if unsolved:
            ax.plot([r.gap for r in unsolved], [r.transitions for r in unsolved], linestyle="none", marker="o",
                    markersize=11, markerfacecolor="none", color=line.get_color(),
                    label=f"grid {grid}: not solved within budget")
    ax.set(xlabel="gap", ylabel="transitions until the greedy probe succeeds",
           title="Forward RL: transitions to solve against gap")
    _finish(fig, ax, path)


def _figure():
    fig = Figure(figsize=(6.4, 4.2), layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots()


def _finish(fig: Figure, ax, path: Path, legend: bool = True) -> None:
    ax.grid(alpha=0.3)
    if legend:
        ax.legend(fontsize=8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
