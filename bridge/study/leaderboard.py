"""The benchmark suite's leaderboard: methods against tiers, from the MLflow runs of a sweep over ``+suite=…``.

A run belongs to a tier by its ``choice.suite`` tag; runs that differ only in their seed and their tier are one
*method* (:func:`method_tags`: the configuration's tags less the tier and its protocols), named by its entry point, its preset and
whatever else sets it apart from the other methods. Each cell, over the method's seeds on the tier:

- held-out success: each run's mean over the tier's gap groups (``final/heldout/success_groups_mean``; the
  report's tier, which holds nothing out: ``final/success_groups_mean``), mean ± SE over seeds, and the 95 % Wilson
  interval of every seed's held-out episodes pooled;
- the return under θ* as a share of the exact optimum of the same tasks (``…/return_mean`` / ``…/optimum_mean``);
- the labels the run used (``final/queries``; forward RL is taught by θ* itself, with none);
- the wall-clock per seed, from the run's start to its end (pauses between resumes included).

:func:`tier_differences` says, tier by tier, which pairs of methods differ by more than their intervals.
"""

from __future__ import annotations

import dataclasses
import math
import re
from typing import Mapping, Sequence

import numpy as np

from bridge.agents.evaluate import wilson_interval
from bridge.study.estimates import Estimate, estimate
from bridge.tracking.runs import RunRecord, configuration_tags

SUITE_TAG = "choice.suite"
TIER_ORDER = ("report", "layouts", "friction", "wide")  # the suite's own tiers first, in this order
Z = 1.959964


@dataclasses.dataclass(frozen=True)
class Cell:
    """One method on one tier (see the module docstring)."""

    runs: tuple[RunRecord, ...]
    success: Estimate
    pooled: tuple[float, float]
    episodes: int
    return_share: Estimate
    labels: Estimate
    minutes: Estimate

    @property
    def seeds(self) -> int:
        return len(self.runs)


@dataclasses.dataclass
class Leaderboard:
    """Methods (rows) × tiers (columns); ``cells[method][tier]``; ``methods`` maps a method's label to its tags."""

    methods: dict[str, dict[str, str]]
    tiers: list[str]
    cells: dict[str, dict[str, Cell]]


def _prefix(tier: str) -> str:
    return "final/" if tier == "report" else "final/heldout/"


def _cell(tier: str, runs: Sequence[RunRecord]) -> Cell:
    prefix = _prefix(tier)
    successes, episodes = 0.0, 0
    for run in runs:
        for key, count in run.metrics.items():
            found = re.fullmatch(re.escape(prefix) + r"independent_gaps(\d+(?:-\d+)?)", key)
            if found and f"{prefix}success_gaps{found[1]}" in run.metrics:
                successes += run.metrics[f"{prefix}success_gaps{found[1]}"] * count
                episodes += int(count)
    shares = [run.metrics[f"{prefix}return_mean"] / run.metrics[f"{prefix}optimum_mean"] for run in runs
              if run.metrics.get(f"{prefix}optimum_mean") and f"{prefix}return_mean" in run.metrics]
    return Cell(
        runs=tuple(runs),
        success=estimate(run.metrics.get(f"{prefix}success_groups_mean", math.nan) for run in runs),
        pooled=wilson_interval(round(successes, 6), episodes), episodes=episodes,
        return_share=estimate(shares),
        labels=estimate(run.metrics.get("final/queries", 0.0) for run in runs),
        minutes=estimate((run.end_time - run.start_time) / 60_000 for run in runs if run.end_time))


def method_labels(keys: Sequence[Mapping[str, str]]) -> list[str]:
    """A readable name per method: its entry point and preset, then the tags in which the methods differ."""
    varying = sorted({k for key in keys for k in key if k not in ("entry_point", "choice.experiment", "overrides")
                      and len({key.get(k) for key in keys}) > 1})
    labels = []
    for key in keys:
        parts = [key.get("entry_point", "?"), key.get("choice.experiment", "")]
        parts += [f"{k.removeprefix('choice.')}={key[k]}" for k in varying if k in key]
        labels.append(" ".join(p for p in parts if p))
    return labels


def method_tags(tags: Mapping[str, str]) -> dict[str, str]:
    """The tags that make a run's method: its configuration's, less its tier and the protocols that judge it
    (a tier chooses those)."""
    return {k: v for k, v in configuration_tags(tags).items()
            if k != SUITE_TAG and not k.startswith("choice.final_eval.")}


def leaderboard(runs: Sequence[RunRecord], notes: list[str]) -> Leaderboard:
    """The methods × tiers of ``runs`` (those without a tier are left out, and said so in ``notes``).

    Raises:
        ValueError: when no run has a tier.
    """
    tiered = [r for r in runs if SUITE_TAG in r.tags]
    if len(tiered) < len(runs):
        notes.append(f"{len(runs) - len(tiered)} run(s) without a suite tier (+suite=…) left out of the leaderboard.")
    if not tiered:
        raise ValueError("no run of a suite tier: run the methods with +suite=<tier> (docs/suite.md)")
    grouped: dict[tuple, dict[str, dict[str, RunRecord]]] = {}
    for run in sorted(tiered, key=lambda r: r.start_time):
        key = method_tags(run.tags)
        by_tier = grouped.setdefault(tuple(sorted(key.items())), {})
        by_tier.setdefault(run.tags[SUITE_TAG], {})[run.seed] = run  # the latest run of a seed counts
    keys = [dict(k) for k in grouped]
    labels = method_labels(keys)
    tiers = sorted({t for by_tier in grouped.values() for t in by_tier},
                   key=lambda t: (TIER_ORDER.index(t) if t in TIER_ORDER else len(TIER_ORDER), t))
    cells = {label: {tier: _cell(tier, list(by_seed.values())) for tier, by_seed in by_tier.items()}
             for label, by_tier in zip(labels, grouped.values())}
    return Leaderboard(dict(zip(labels, keys)), tiers, cells)


@dataclasses.dataclass(frozen=True)
class Difference:
    """Two methods on one tier: the difference of their held-out success and whether it exceeds the intervals
    (|Δ| > 1.96 × √(SE₁² + SE₂²); needs two seeds or more on each side)."""

    tier: str
    first: str
    second: str
    delta: float
    bound: float

    @property
    def shown(self) -> bool:
        return math.isfinite(self.bound) and abs(self.delta) > self.bound


def tier_differences(board: Leaderboard) -> list[Difference]:
    """Every pair of methods on every tier both ran."""
    found = []
    methods = list(board.cells)
    for tier in board.tiers:
        for i, a in enumerate(methods):
            for b in methods[i + 1:]:
                if tier in board.cells[a] and tier in board.cells[b]:
                    x, y = board.cells[a][tier].success, board.cells[b][tier].success
                    found.append(Difference(tier, a, b, x.mean - y.mean, Z * math.hypot(x.se, y.se)))
    return found


def _success(cell: Cell) -> str:
    low, high = cell.pooled
    return f"{cell.success} [{low:.2f}, {high:.2f}] (n = {cell.seeds})"


def markdown_leaderboard(board: Leaderboard) -> str:
    """The success table (methods × tiers), then the return share, labels and wall-clock per cell."""
    head = "| method | " + " | ".join(board.tiers) + " |\n|---|" + "---|" * len(board.tiers)
    rows = [head]
    for method, by_tier in board.cells.items():
        rows.append(f"| {method} | " + " | ".join(_success(by_tier[t]) if t in by_tier else "–"
                                                 for t in board.tiers) + " |")
    detail = ["| method | tier | seeds | held-out episodes pooled | return / exact optimum | labels | minutes a seed |",
              "|---|---|---|---|---|---|---|"]
    for method, by_tier in board.cells.items():
        for tier in board.tiers:
            if tier in by_tier:
                c = by_tier[tier]
                detail.append(f"| {method} | {tier} | {c.seeds} | {c.episodes} | {c.return_share} | "
                              f"{c.labels.mean:.0f} | {c.minutes} |")
    return "\n".join(rows) + "\n\n" + "\n".join(detail)


def markdown_differences(differences: Sequence[Difference]) -> str:
    """Per tier, each pair: the difference and whether it exceeds the intervals ("no difference shown" if not)."""
    if not differences:
        return "No tier was run by two methods."
    lines = []
    for d in differences:
        verdict = "differs" if d.shown else "no difference shown"
        bound = f"{d.bound:.2f}" if math.isfinite(d.bound) else "– (one seed)"
        lines.append(f"- {d.tier}: {d.first} − {d.second} = {d.delta:+.2f} (interval ± {bound}): {verdict}")
    return "\n".join(lines)


def success_matrix(board: Leaderboard) -> tuple[np.ndarray, np.ndarray]:
    """``(means, ses)``, methods × tiers, NaN where a method did not run a tier (for the figure)."""
    means = np.full((len(board.cells), len(board.tiers)), math.nan)
    ses = np.full_like(means, math.nan)
    for i, by_tier in enumerate(board.cells.values()):
        for j, tier in enumerate(board.tiers):
            if tier in by_tier:
                means[i, j], ses[i, j] = by_tier[tier].success.mean, by_tier[tier].success.se
    return means, ses
