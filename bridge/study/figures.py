"""Figures 8 and 9 drawn as PNGs: mean curves over seeds with a shaded ±SE band; and the label-efficiency
figure, each measure against the number of labels with ±SE error bars.

Drawn with matplotlib's object API (:class:`~matplotlib.figure.Figure` on an Agg canvas), as
``bridge.sim.render`` does, so that it never touches pyplot's global state or needs a display.
"""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import Sequence

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator, NullLocator

from bridge.study.curves import ROUND_METRIC, Curve
from bridge.study.label_efficiency import MEASURES, Line

GAP_PANELS = ((1, 2, 3, 4, 5), (6, 7))  # Figure 9's two panels: the report's easy and hard gaps


def _band(ax, curve: Curve, **style) -> None:
    line, = ax.plot(curve.x, curve.mean, label=f"{curve.label} (n = {int(curve.n.max())})", **style)
    ok = np.isfinite(curve.se)
    ax.fill_between(curve.x, curve.mean - curve.se, curve.mean + curve.se, where=ok, color=line.get_color(),
                    alpha=0.25, linewidth=0)


def plot_figure8(curves: Sequence[Curve], path: Path, metric: str = ROUND_METRIC) -> None:
    """Mean ``metric`` per round, one line per configuration, with a shaded ±SE band."""
    fig = Figure(figsize=(7, 4.2), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    for curve in curves:
        _band(ax, curve, marker="o", markersize=3)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set(xlabel="round", ylabel=f"{metric} (mean over gaps)",
           title="Figure 8: average return under θ* per round (mean ± SE over seeds)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=120)


def _gap_names(gaps: Sequence[int]) -> str:
    if len(gaps) == 1:
        return f"gap {gaps[0]}"
    if list(gaps) == list(range(gaps[0], gaps[-1] + 1)):
        return f"gaps {gaps[0]}–{gaps[-1]}"
    return "gaps " + ", ".join(map(str, gaps))


def plot_figure9(panels: Sequence[tuple[str, list[Curve]]], path: Path) -> None:
    """Training success per gap over episodes: a row per configuration, gaps 1–5 and 6–7 side by side.

    Args:
        panels: each configuration's label and its curves, one per gap.
        path: the PNG to write.
    """
    present = {c.gap for _, curves in panels for c in curves}
    others = tuple(sorted(present.difference(*GAP_PANELS)))
    columns = [shown for shown in [tuple(g for g in gaps if g in present) for gaps in GAP_PANELS] + [others] if shown]
    fig = Figure(figsize=(max(8.0, 5.5 * len(columns)), 3.2 * len(panels)), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(panels), len(columns), squeeze=False, sharey=True)
    colours = colormaps["tab10"]
    for row, (label, curves) in zip(axes, panels):
        for ax, gaps in zip(row, columns):
            for curve in curves:
                if curve.gap in gaps:
                    _band(ax, curve, color=colours(curve.gap - 1))
            ax.set(title=f"{label}: {_gap_names(gaps)}", xlabel="training episodes", ylim=(-0.02, 1.02))
            ax.grid(alpha=0.3)
            if ax.lines:
                ax.legend(fontsize=7, loc="lower right")
        row[0].set_ylabel("training success (last 100 episodes)")
    fig.suptitle("Figure 9: training success rate per gap, sampled actions (mean ± SE over seeds)")
    fig.savefig(path, dpi=110)


def plot_label_efficiency(lines: Sequence[Line], path: Path) -> None:
    """Each measure (a panel) against the number of labels on a log scale: a line per query strategy with
    ±SE error bars over seeds, the strategies nudged apart sideways so that their bars stay readable."""
    fig = Figure(figsize=(5.0 * len(MEASURES), 4.2), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(MEASURES), squeeze=False)[0]
    budgets = sorted({p.labels for line in lines for p in line.points})
    for ax, measure in zip(axes, MEASURES):
        for i, line in enumerate(lines):
            nudge = 1.04 ** (i - (len(lines) - 1) / 2)
            x = np.array([p.labels for p in line.points], dtype=float) * nudge
            y = np.array([p.values[measure.key].mean for p in line.points])
            err = np.nan_to_num([p.values[measure.key].se for p in line.points])  # a single seed: no bar
            seeds = max(len(p.seeds) for p in line.points)
            ax.errorbar(x, y, yerr=err, marker="o", markersize=4, capsize=3, label=f"{line.label} (n = {seeds})")
        ax.set_xscale("log")
        ax.set_xticks(budgets, [str(b) for b in budgets])
        ax.xaxis.set_minor_locator(NullLocator())
        ax.set(xlabel="labels (schedule.total_queries)", title=measure.title)
        if measure.key == "success":
            ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("Label efficiency: mean ± SE over seeds, per query strategy")
    fig.savefig(path, dpi=110)


def plot_reward_study(studies: dict[str, Sequence], path: Path) -> None:
    """The reward study (:mod:`bridge.study.reward_study`): held-out exact success and regret against the number
    of labels on a log scale, a line per strategy with ±SE error bars over seeds, a row of panels per study."""
    from bridge.study.reward_study import MEASURES as STUDY_MEASURES
    from bridge.study.reward_study import rests_on

    shown = ("success", "regret")
    fig = Figure(figsize=(5.2 * len(shown), 4.2 * len(studies)), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(studies), len(shown), squeeze=False)
    for i, (row, (name, curves)) in enumerate(zip(axes, studies.items())):
        budgets = sorted({b for c in curves for b in c.budgets})
        for ax, measure in zip(row, shown):
            for k, curve in enumerate(curves):
                nudge = 1.03 ** (k - (len(curves) - 1) / 2)
                points = [(b, curve.estimate(measure, b)) for b in budgets if curve.values.get(measure, {}).get(b)]
                if not points:
                    continue
                x = np.array([b for b, _ in points], dtype=float) * nudge
                ax.errorbar(x, [e.mean for _, e in points], yerr=np.nan_to_num([e.se for _, e in points]), marker="o",
                            markersize=4, capsize=3, label=f"{curve.strategy} (n = {len(curve.seeds)})")
            ax.set_xscale("log")
            ax.set_xticks(budgets, [str(b) for b in budgets])
            ax.xaxis.set_minor_locator(NullLocator())
            ax.set(xlabel="labels", title=STUDY_MEASURES[measure][1] + (f" ({i + 1})" if len(studies) > 1 else ""))
            if measure == "success":
                ax.set_ylim(-0.02, 1.02)
            ax.grid(alpha=0.3)
        row[0].legend(fontsize=8)
    names = [(f"({i + 1}) {name}" if len(studies) > 1 else name) + f" — {rests_on(curves)}"
             for i, (name, curves) in enumerate(studies.items())]
    fig.suptitle("The reward alone, judged exactly: mean ± SE over seeds, per query strategy\n"
                 + "\n".join(textwrap.wrap("; ".join(names), 110)), fontsize=10)
    fig.savefig(path, dpi=110)


def plot_leaderboard(board, path: Path) -> None:
    """The suite's leaderboard (:mod:`bridge.study.leaderboard`): held-out success per tier, a bar per method with
    ±SE over seeds and the seeds under each bar."""
    from bridge.study.leaderboard import success_matrix

    means, ses = success_matrix(board)
    methods, tiers = list(board.cells), board.tiers
    fig = Figure(figsize=(max(6.0, 1.6 * len(tiers) * max(1, len(methods)) / 2 + 2), 4.4), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    width = 0.8 / max(1, len(methods))
    colours = colormaps["tab10"]
    for i, method in enumerate(methods):
        x = np.arange(len(tiers)) + (i - (len(methods) - 1) / 2) * width
        ax.bar(x, np.nan_to_num(means[i]), width, yerr=np.nan_to_num(ses[i]), capsize=3, color=colours(i % 10),
               label=method)
        for xi, tier in zip(x, tiers):
            if tier in board.cells[method]:
                ax.text(xi, 0.01, f"n={board.cells[method][tier].seeds}", ha="center", va="bottom", fontsize=7,
                        rotation=90)
    ax.set_xticks(np.arange(len(tiers)), tiers)
    ax.set_ylim(0, 1.05)
    ax.set(ylabel="held-out success (mean over gap groups)")
    ax.set_title("The suite's leaderboard: held-out success, mean ± SE over seeds\n"
                 "(the report's tier holds nothing out: its training task)", fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.savefig(path, dpi=110)
