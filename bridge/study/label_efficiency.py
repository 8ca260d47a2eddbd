"""Label efficiency: what a run reaches against the number of labels it had, per query strategy, mean ± SE over
seeds (``conf/experiment/label_efficiency.yaml``, docs/label-efficiency.md).

A *study* is a set of RLHF runs that differ only in their query strategy, their number of labels
(``schedule.total_queries``) and their seed, with at least one strategy run at two or more numbers of labels.
Its runs are found among any selection (:func:`split_studies`); each strategy is one :class:`Line` with a
:class:`Point` per number of labels, and each point an :class:`~bridge.study.estimates.Estimate` of every
:data:`MEASURES` over the seeds.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Mapping, NamedTuple, Sequence

from bridge.study.estimates import Estimate, estimate
from bridge.study.tables import COSINE, HELDOUT_SUCCESS
from bridge.tracking.runs import RunRecord, configuration_tags, group_by_configuration

LABELS_KEY = "schedule.total_queries"  # the parameter (and, when set on the command line, the tag) of the budget
QUERY_TAG = "choice.query"
HELDOUT_RETURN, HELDOUT_OPTIMUM = "final/heldout/return_mean", "final/heldout/optimum_mean"
STRATEGY_ORDER = ("random", "disagreement", "entropy", "info_gain")  # the baseline first; others after, by name


class Measure(NamedTuple):
    """What a panel of the figure and a column of the table show: a value of one run's final metrics."""

    key: str
    title: str
    metrics: tuple[str, ...]  # the metrics it needs (named in the notes when a run lacks one)
    value: Callable[[Mapping[str, float]], float]


def _return_share(metrics: Mapping[str, float]) -> float:
    """The mean return under θ* over gaps as a share of the mean exact optimum of the same tasks (NaN for an
    optimum ≤ 0, which no bridgeable task has)."""
    optimum = metrics[HELDOUT_OPTIMUM]
    return metrics[HELDOUT_RETURN] / optimum if optimum > 0 else math.nan


MEASURES: tuple[Measure, ...] = (
    Measure("success", "held-out success (mean over gaps)", (HELDOUT_SUCCESS,), lambda m: m[HELDOUT_SUCCESS]),
    Measure("return_share", "held-out return / exact optimum", (HELDOUT_RETURN, HELDOUT_OPTIMUM), _return_share),
    Measure("cosine", "cos(w, θ*)", (COSINE,), lambda m: m[COSINE]),
)


@dataclasses.dataclass
class Point:
    """One strategy at one number of labels: an estimate of each measure (by key) over ``seeds``."""

    labels: int
    seeds: list[str]
    values: dict[str, Estimate]


@dataclasses.dataclass
class Line:
    """One query strategy of a study: its points in increasing number of labels."""

    label: str
    strategy: str
    points: list[Point]


def labels_of(run: RunRecord, params: Mapping[str, str]) -> int | None:
    """A run's number of labels: its logged ``schedule.total_queries``, else its tag of that name (``None``
    for a run with neither, e.g. one of launch/train.py)."""
    value = params.get(LABELS_KEY, run.tags.get(LABELS_KEY))
    try:
        return int(value) if value is not None else None
    except ValueError:
        return None


def _family(tags: Mapping[str, str]) -> tuple:
    """What a study's runs share: their configuration less the query strategy and the number of labels."""
    kept = {k: v for k, v in configuration_tags(tags).items() if k not in (QUERY_TAG, LABELS_KEY)}
    if "overrides" in kept:
        kept["overrides"] = " ".join(o for o in kept["overrides"].split() if not o.startswith(f"{LABELS_KEY}="))
    return tuple(sorted(kept.items()))


def split_studies(runs: Sequence[RunRecord], params: Mapping[str, Mapping[str, str]]
                  ) -> tuple[list[list[RunRecord]], list[RunRecord]]:
    """The runs of each label-efficiency study, and the other runs.

    Each study's runs come back with their number of labels as the tag ``schedule.total_queries`` (whether or
    not the command line set it), so that grouping them by configuration tells the numbers apart.

    Args:
        runs: the selected runs.
        params: run id → its logged parameters (where the number of labels is read first).
    """
    families: dict[tuple, list[RunRecord]] = {}
    for run in runs:
        n = labels_of(run, params.get(run.run_id, {}))
        if n is not None and run.tags.get("entry_point") == "rlhf" and QUERY_TAG in run.tags:
            tagged = dataclasses.replace(run, tags={**run.tags, LABELS_KEY: str(n)})
            families.setdefault(_family(run.tags), []).append(tagged)
    studies = []
    for members in families.values():
        budgets: dict[str, set[str]] = {}
        for run in members:
            budgets.setdefault(run.tags[QUERY_TAG], set()).add(run.tags[LABELS_KEY])
        if any(len(b) > 1 for b in budgets.values()):
            studies.append(members)
    in_studies = {r.run_id for study in studies for r in study}
    return studies, [r for r in runs if r.run_id not in in_studies]


def _estimates(runs: Sequence[RunRecord], missing: dict[tuple[str, ...], list[str]]) -> dict[str, Estimate]:
    """Each measure's estimate over the runs that have its metrics; the others are added to ``missing``, under
    what they lack."""
    for r in runs:
        if lacking := tuple(m for measure in MEASURES for m in measure.metrics if m not in r.metrics):
            missing.setdefault(lacking, []).append(f"{r.name} (seed {r.seed})")
    return {measure.key: estimate(measure.value(r.metrics) for r in runs
                                  if all(m in r.metrics for m in measure.metrics)) for measure in MEASURES}


def label_efficiency(studies: Sequence[Sequence[RunRecord]], notes: list[str]) -> list[Line]:
    """Each study's strategies as lines of points, mean ± SE over seeds (the latest run of each seed).

    Args:
        studies: the runs of each study (:func:`split_studies`).
        notes: where to say which runs were left out of a point, and why.
    """
    lines, missing = [], {}
    several = len(studies) > 1
    for study in studies:
        by_strategy: dict[str, list[Point]] = {}
        for config in group_by_configuration(study, notes):
            point = Point(int(config.tags[LABELS_KEY]), config.seeds, _estimates(config.runs, missing))
            by_strategy.setdefault(config.tags[QUERY_TAG], []).append(point)
        suffix = f" ({_study_name(study)})" if several else ""
        for strategy, points in by_strategy.items():
            lines.append(Line(strategy + suffix, strategy, sorted(points, key=lambda p: p.labels)))
    for metrics, runs in missing.items():
        listed = ", ".join(runs[:8]) + (f" and {len(runs) - 8} more" if len(runs) > 8 else "")
        notes.append(f"left out of the label-efficiency figure where needed: {len(runs)} run(s) without "
                     f"{', '.join(metrics)}: {listed}.")
    rank = {s: i for i, s in enumerate(STRATEGY_ORDER)}
    return sorted(lines, key=lambda line: (rank.get(line.strategy, len(rank)), line.strategy, line.label))


def _study_name(study: Sequence[RunRecord]) -> str:
    """A study by its preset, or by its first run's other defining tags."""
    tags = dict(_family(study[0].tags))
    if preset := tags.get("choice.experiment"):
        return f"experiment={preset}" + (f", {tags['overrides']}" if tags.get("overrides") else "")
    return ", ".join(f"{k.removeprefix('choice.')}={v}" for k, v in tags.items() if k.startswith("choice.") and v)


def markdown_label_efficiency(lines: Sequence[Line]) -> str:
    """The figure's numbers as a Markdown table: a row per strategy and number of labels."""
    header = ["query strategy", "labels", "seeds", *(m.title for m in MEASURES)]
    rows = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for line in lines:
        for p in line.points:
            cells = [line.label, str(p.labels), str(len(p.seeds)), *(str(p.values[m.key]) for m in MEASURES)]
            rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows)
