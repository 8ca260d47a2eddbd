"""Label efficiency: what a run reaches against the number of labels it had, per query strategy, mean ± SE over
seeds (``conf/experiment/label_efficiency.yaml``, docs/results/label-efficiency.md).

A *study* is a set of RLHF runs that differ only in their query strategy, their number of labels
(``schedule.total_queries``) and their seed, with at least one strategy run at two or more numbers of labels.
Its runs are found among any selection (:func:`split_studies`); each strategy is one :class:`Line` with a
:class:`Point` per number of labels, and each point an :class:`~bridge.study.estimates.Estimate` of every
:data:`MEASURES` over the seeds.

A report also writes its points as CSV (:func:`write_points`, ``label_efficiency.csv``), so that a study run
at several times (one budget today, another next week, on another machine) is drawn as one: an earlier file's
points are read back (:func:`read_points`) and joined to the runs' own (:func:`merge_points`).
"""

from __future__ import annotations

import csv
import dataclasses
import datetime
import math
from pathlib import Path
from typing import Callable, Mapping, NamedTuple, Sequence

from bridge.study.estimates import Estimate, estimate
from bridge.study.tables import COSINE, HELDOUT_SUCCESS
from bridge.tracking.runs import ReportError, RunRecord, configuration_tags, group_by_configuration

LABELS_KEY = "schedule.total_queries"  # the parameter (and, when set on the command line, the tag) of the budget
QUERY_TAG = "choice.query"
HELDOUT_RETURN, HELDOUT_OPTIMUM = "final/heldout/return_mean", "final/heldout/optimum_mean"
STRATEGY_ORDER = ("random", "disagreement", "entropy", "info_gain")  # the baseline first; others after, by name
POINTS_FILE = "label_efficiency.csv"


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
    """One strategy at one number of labels: an estimate of each measure (by key) over ``seeds``, and where it
    was measured (``source``: the dates of its MLflow runs, or what an earlier file says) with its ``runs``' ids."""

    labels: int
    seeds: list[str]
    values: dict[str, Estimate]
    source: str = ""
    runs: list[str] = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class Line:
    """One query strategy of a study: its points in increasing number of labels. ``label`` is the strategy, and
    the study's name after it where a report draws several studies."""

    label: str
    strategy: str
    points: list[Point]
    study: str = ""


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


def split_studies(runs: Sequence[RunRecord], params: Mapping[str, Mapping[str, str]],
                  earlier: Sequence[Line] = ()) -> tuple[list[list[RunRecord]], list[RunRecord]]:
    """The runs of each label-efficiency study, and the other runs.

    Each study's runs come back with their number of labels as the tag ``schedule.total_queries`` (whether or
    not the command line set it), so that grouping them by configuration tells the numbers apart.

    Args:
        runs: the selected runs.
        params: run id → its logged parameters (where the number of labels is read first).
        earlier: an earlier study's lines (:func:`read_points`): their numbers of labels count for runs of the
            same study, so that a sweep of one number of labels joined to them is a study too.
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
        name = _study_name(members)
        for line in earlier:  # only a strategy the runs have, of the same study
            if line.study == name and line.strategy in budgets:
                budgets[line.strategy].update(str(p.labels) for p in line.points)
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
    for study in studies:
        by_strategy: dict[str, list[Point]] = {}
        for config in group_by_configuration(study, notes):
            point = Point(int(config.tags[LABELS_KEY]), config.seeds, _estimates(config.runs, missing),
                          _runs_source(config.runs), sorted(r.run_id for r in config.runs))
            by_strategy.setdefault(config.tags[QUERY_TAG], []).append(point)
        for strategy, points in by_strategy.items():
            lines.append(Line(strategy, strategy, points, _study_name(study)))
    for metrics, runs in missing.items():
        listed = ", ".join(runs[:8]) + (f" and {len(runs) - 8} more" if len(runs) > 8 else "")
        notes.append(f"left out of the label-efficiency figure where needed: {len(runs)} run(s) without "
                     f"{', '.join(metrics)}: {listed}.")
    return _ordered(lines)


def _ordered(lines: Sequence[Line]) -> list[Line]:
    """The lines labelled (the study's name after the strategy where there are several studies) and ordered:
    the baseline strategy first, the report's others after it, then any other by name; each line's points in
    increasing number of labels."""
    several = len({line.study for line in lines}) > 1
    for line in lines:
        line.label = line.strategy + (f" ({line.study})" if several else "")
        line.points.sort(key=lambda p: p.labels)
    rank = {s: i for i, s in enumerate(STRATEGY_ORDER)}
    return sorted(lines, key=lambda line: (rank.get(line.strategy, len(rank)), line.strategy, line.label))


def _runs_source(runs: Sequence[RunRecord]) -> str:
    """``MLflow runs of <first day>[ to <last day>]`` (UTC) of the runs' starts."""
    days = sorted({datetime.datetime.fromtimestamp(r.start_time / 1000, datetime.timezone.utc).date().isoformat()
                   for r in runs})
    return f"MLflow runs of {days[0]}" + (f" to {days[-1]}" if len(days) > 1 else "")


def _study_name(study: Sequence[RunRecord]) -> str:
    """A study by its preset, or by its first run's other defining tags; then its command-line overrides."""
    tags = dict(_family(study[0].tags))
    overrides = f", {tags['overrides']}" if tags.get("overrides") else ""
    if preset := tags.get("choice.experiment"):
        return f"experiment={preset}{overrides}"
    return ", ".join(f"{k.removeprefix('choice.')}={v}" for k, v in tags.items()
                     if k.startswith("choice.") and v) + overrides


def markdown_label_efficiency(lines: Sequence[Line]) -> str:
    """The figure's numbers as a Markdown table: a row per strategy and number of labels, with where each point
    was measured when the points come from more than one source."""
    sourced = len({p.source for line in lines for p in line.points}) > 1
    header = ["query strategy", "labels", "seeds", *(m.title for m in MEASURES)] + (["measured"] if sourced else [])
    rows = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for line in lines:
        for p in line.points:
            cells = [line.label, str(p.labels), str(len(p.seeds)), *(str(p.values[m.key]) for m in MEASURES)]
            rows.append("| " + " | ".join(cells + ([p.source] if sourced else [])) + " |")
    return "\n".join(rows)


_POINT_COLUMNS = ("study", "strategy", "labels", "seeds", "source", "runs")
_ESTIMATE_COLUMNS = tuple(f"{m.key}_{part}" for m in MEASURES for part in ("mean", "se", "n"))


def write_points(lines: Sequence[Line], path: Path) -> None:
    """Every point as a CSV row: its study and strategy, number of labels, seeds (space-separated), source, runs'
    ids (space-separated), and the mean, standard error and count of each measure (empty for none)."""
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(_POINT_COLUMNS + _ESTIMATE_COLUMNS)
        for line in lines:
            for p in line.points:
                numbers = []
                for m in MEASURES:
                    e = p.values[m.key]
                    numbers += ["" if math.isnan(e.mean) else repr(e.mean), "" if math.isnan(e.se) else repr(e.se), e.n]
                writer.writerow([line.study, line.strategy, p.labels, " ".join(p.seeds), p.source, " ".join(p.runs),
                                 *numbers])


def read_points(path: Path) -> list[Line]:
    """The lines of a file :func:`write_points` wrote (or one written by hand in its columns).

    Raises:
        ReportError: for a missing file, a missing column, a short row or one whose numbers do not read,
            naming the file, the row and the column; and for a point given twice.
    """
    path = Path(path)
    if not path.is_file():
        raise ReportError(f"{path}: no such file of label-efficiency points (a report's {POINTS_FILE})")
    with open(path, newline="", encoding="utf-8-sig") as f:  # a spreadsheet's byte-order mark is not a column
        reader = csv.DictReader(f)
        if lacking := [c for c in _POINT_COLUMNS + _ESTIMATE_COLUMNS if c not in (reader.fieldnames or [])]:
            raise ReportError(f"{path}: not a file of label-efficiency points: no column {', '.join(lacking)} "
                              f"(expected {', '.join(_POINT_COLUMNS + _ESTIMATE_COLUMNS)})")
        lines: dict[tuple[str, str], Line] = {}
        for row_number, row in enumerate(reader, start=2):
            if empty := [c for c in _POINT_COLUMNS + _ESTIMATE_COLUMNS if row.get(c) is None]:
                raise ReportError(f"{path}, row {row_number}: too short, no {', '.join(empty)}")
            column = ""
            try:
                values = {}
                for m in MEASURES:
                    numbers = []
                    for part, read in (("mean", _number), ("se", _number), ("n", int)):
                        column = f"{m.key}_{part}"
                        numbers.append(read(row[column]))
                    values[m.key] = Estimate(*numbers)
                column = "labels"
                labels = int(row[column])
            except ValueError as error:
                raise ReportError(f"{path}, row {row_number}, column {column}: {error}") from None
            key = (row["study"], row["strategy"])
            line = lines.setdefault(key, Line(row["strategy"], row["strategy"], [], row["study"]))
            if any(p.labels == labels for p in line.points):
                raise ReportError(f"{path}, row {row_number}: {row['strategy']} at {labels} labels of "
                                  f"{row['study'] or 'its study'} is given twice")
            line.points.append(Point(labels, row["seeds"].split(), values, row["source"], row["runs"].split()))
    return _ordered(lines.values())


def _number(text: str) -> float:
    return float(text) if text.strip() else math.nan


def read_all_points(paths: Sequence[Path]) -> list[Line]:
    """The points of several files as one set of lines (:func:`read_points` each).

    Raises:
        ReportError: as :func:`read_points`, and for a point (study, strategy, number of labels) in two files,
            naming both.
    """
    joined: dict[tuple[str, str], Line] = {}
    origin: dict[tuple[str, str, int], Path] = {}
    for path in paths:
        for line in read_points(path):
            into = joined.setdefault((line.study, line.strategy), Line(line.label, line.strategy, [], line.study))
            for point in line.points:
                if (key := (line.study, line.strategy, point.labels)) in origin:
                    raise ReportError(f"{line.strategy} at {point.labels} labels of {line.study or 'its study'} is "
                                      f"in both {origin[key]} and {path}: give one of them")
                origin[key] = Path(path)
                into.points.append(point)
    return _ordered(joined.values())


def merge_points(lines: Sequence[Line], earlier: Sequence[Line], notes: list[str], name: str = "") -> list[Line]:
    """The runs' lines with an earlier study's points joined to them, by study, strategy and number of labels;
    where both have a point, the runs' point is kept and ``notes`` says so.

    Args:
        lines: the lines of the runs (:func:`label_efficiency`).
        earlier: the lines of a file (:func:`read_points`).
        notes: where to say which earlier points were replaced.
        name: the file's name, for the notes.
    """
    merged = {(line.study, line.strategy): Line(line.label, line.strategy, list(line.points), line.study)
              for line in lines}
    if alone := sorted({old.study or "(no study named)" for old in earlier} - {line.study for line in lines}):
        notes.append(f"no run of this report is of the study {', '.join(alone)} of {name or 'the earlier file'}: "
                     "its points are drawn as they are.")
    replaced = []
    for old in earlier:
        line = merged.setdefault((old.study, old.strategy), Line(old.label, old.strategy, [], old.study))
        have = {p.labels for p in line.points}
        replaced += [f"{old.label} at {p.labels}" for p in old.points if p.labels in have]
        line.points += [p for p in old.points if p.labels not in have]
    if replaced:
        notes.append(f"the runs' points replace those of {name or 'the earlier file'} for {', '.join(replaced)} "
                     "labels.")
    return _ordered(merged.values())
