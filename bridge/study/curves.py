"""The data of Figures 8 and 9: metric histories averaged over seeds, point by point, with their standard errors.

Figure 8 is a metric per RLHF round (the MLflow step of a round's metrics); Figure 9 is each gap's training
success against the episodes trained so far, the seeds interpolated onto one episode axis.
"""

from __future__ import annotations

import dataclasses
from typing import Iterable, Sequence

import numpy as np

from bridge.study.estimates import mean_and_se
from bridge.study.rows import ReportConfiguration
from bridge.tracking.runs import RunRecord, metric_history

ROUND_METRIC = "policy/sampled_return"
TRAINING_SUCCESS, TRAINING_EPISODES = "train/success_gap", "train/episodes"


@dataclasses.dataclass
class Curve:
    """A mean curve with its standard error and the number of runs at each point (Figure 9's: of one gap)."""

    label: str
    x: np.ndarray
    mean: np.ndarray
    se: np.ndarray
    n: np.ndarray
    gap: int | None = None


def _stack(label: str, x: np.ndarray, columns: Sequence[np.ndarray]) -> Curve:
    """Mean and SE across runs (one column each), point by point, ignoring runs without a value there (NaN)."""
    mean, se, n = mean_and_se(np.vstack(columns))
    return Curve(label, x, mean, se, n)


def round_curves(client, configs: Sequence[ReportConfiguration], metric: str = ROUND_METRIC) -> list[Curve]:
    """Figure 8: ``metric`` per RLHF round (MLflow step = round), for configurations that logged it."""
    curves = []
    for c in configs:
        histories = [dict(metric_history(client, r.run_id, metric)) for r in c.runs if metric in r.metrics]
        if not histories:
            continue
        rounds = np.array(sorted(set().union(*histories)), dtype=float)
        columns = [np.array([h.get(int(k), np.nan) for k in rounds]) for h in histories]
        curves.append(_stack(c.label, rounds, columns))
    return curves


def cumulative_episodes(counts: Sequence[float]) -> np.ndarray:
    """Episode counts made cumulative where they restart (the RLHF loop's per-round trainer starts at 0)."""
    out, offset, previous = [], 0.0, None
    for count in counts:
        if previous is not None and count < previous:
            offset += previous
        out.append(count + offset)
        previous = count
    return np.asarray(out, dtype=float)


def training_success(client, run: RunRecord, gap: int) -> tuple[np.ndarray, np.ndarray]:
    """One run's training success on ``gap`` (moving average) against the episodes trained so far."""
    if TRAINING_EPISODES not in run.metrics:
        return np.empty(0), np.empty(0)
    steps, counts = zip(*metric_history(client, run.run_id, TRAINING_EPISODES))
    episodes = dict(zip(steps, cumulative_episodes(counts)))
    points = [(episodes[s], v) for s, v in metric_history(client, run.run_id, f"{TRAINING_SUCCESS}{gap}")
              if s in episodes]
    if not points:
        return np.empty(0), np.empty(0)
    x, y = map(np.asarray, zip(*points))
    return x, y


def training_curves(client, config: ReportConfiguration, gaps: Iterable[int], points: int = 200) -> list[Curve]:
    """Figure 9 for one configuration: per gap, training success over episodes, runs interpolated onto a grid
    (a run contributes up to its last episode only, so ``n`` drops where shorter runs have stopped)."""
    curves = []
    for gap in gaps:
        series = [training_success(client, r, gap) for r in config.runs if f"{TRAINING_SUCCESS}{gap}" in r.metrics]
        series = [(x, y) for x, y in series if x.size]
        if not series:
            continue
        grid = np.linspace(0.0, max(float(x[-1]) for x, _ in series), points)
        columns = [np.interp(grid, x, y, left=np.nan, right=np.nan) for x, y in series]
        curves.append(dataclasses.replace(_stack(f"gap {gap}", grid, columns), gap=gap))
    return curves


def logged_gaps(runs: Iterable[RunRecord]) -> list[int]:
    """The gaps whose training success any of ``runs`` logged."""
    return sorted({int(k[len(TRAINING_SUCCESS):]) for r in runs for k in r.metrics if k.startswith(TRAINING_SUCCESS)})
