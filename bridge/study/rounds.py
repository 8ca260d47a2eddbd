"""One RLHF run round by round, from its MLflow metrics: a Markdown table with a row per round (the MLflow step
of a round's metrics) for reading a run in a terminal, while it runs or after (``launch/rounds.py``), and per gap
the first round at which a per-gap metric rose above 0 (:func:`first_rounds`: when the policy first bridged it).

The scalar columns are the ones the run logged of :data:`COLUMNS` (a CNN reward logs no cosine, say); each
per-gap column is one cell per round with a value per gap, gap 1 first, as the final evaluation prints them.
"""

from __future__ import annotations

import re
from typing import NamedTuple, Sequence

from bridge.tracking.runs import ReportError, metric_history


class Column(NamedTuple):
    """A column of the table: its title and the metric it shows (per gap: the metric's prefix)."""

    title: str
    metric: str
    digits: int = 2


COLUMNS = (
    Column("labels", "queries/round", 0),
    Column("comparisons", "queries/total", 0),
    Column("cos(w, θ*)", "reward/cosine_theta"),
    Column("held-out pair accuracy", "reward/heldout_accuracy"),
    Column("sampled return", "policy/sampled_return"),
)
PER_GAP = (
    Column("greedy success per gap", "policy/greedy_success_gap"),
    Column("sampled success per gap", "policy/sampled_success_gap"),
    Column("labelled bridges per gap", "queries/chosen_bridges_gap", 0),
)


def find_run(client, run: str) -> str:
    """A run's id, given as itself or as a run name (the latest run of that name, in any experiment).

    Raises:
        ReportError: when no run has that id or name.
    """
    from mlflow.exceptions import MlflowException

    try:
        return client.get_run(run).info.run_id
    except MlflowException:
        pass
    if "'" in run and '"' in run:
        raise ReportError(f"a run name with both kinds of quote cannot be searched for: give the run's id ({run!r})")
    quote = '"' if "'" in run else "'"
    experiments = [e.experiment_id for e in client.search_experiments()]
    found = client.search_runs(experiments, filter_string=f"attributes.run_name = {quote}{run}{quote}",
                               order_by=["attributes.start_time DESC"], max_results=1) if experiments else []
    if not found:
        raise ReportError(f"no MLflow run with the id or name {run!r} at {client.tracking_uri}")
    return found[0].info.run_id


def _format(value: float | None, digits: int) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def round_table(client, run_id: str, extra: Sequence[str] = ()) -> str:
    """The run's rounds as a Markdown table: the :data:`COLUMNS` and :data:`PER_GAP` metrics it logged, then
    the ``extra`` metrics, in that order.

    Raises:
        ReportError: for an extra metric the run never logged, or a run with no round logged yet.
    """
    logged = set(client.get_run(run_id).data.metrics)
    if unknown := [m for m in extra if m not in logged]:
        raise ReportError(f"the run {run_id} logged no metric {', '.join(map(repr, unknown))}")
    columns = [c for c in COLUMNS if c.metric in logged] + [Column(m, m) for m in extra]
    gaps = sorted({int(m.group(1)) for key in logged for c in PER_GAP if (m := re.fullmatch(
        re.escape(c.metric) + r"(\d+)", key))})
    per_gap = [c for c in PER_GAP if any(f"{c.metric}{g}" in logged for g in gaps)]
    values: dict[str, dict[int, float]] = {}
    for key in [c.metric for c in columns] + [f"{c.metric}{g}" for c in per_gap for g in gaps]:
        values[key] = dict(metric_history(client, run_id, key)) if key in logged else {}
    standard = {c.metric for c in COLUMNS} | {f"{c.metric}{g}" for c in PER_GAP for g in gaps}
    rounds = sorted({step for key in standard & set(values) for step in values[key]})
    if not rounds:
        raise ReportError(f"the run {run_id} has logged no round yet (none of "
                          f"{', '.join(c.metric for c in COLUMNS + PER_GAP)}…)")
    if elsewhere := [m for m in extra if not set(values[m]) & set(rounds)]:
        raise ReportError(f"{', '.join(map(repr, elsewhere))}: logged at no round's step (a round's metrics are "
                          f"logged at steps {rounds[0]}–{rounds[-1]}; e.g. final/* and train/* are not)")
    header = ["round", *(c.title for c in columns), *(c.title for c in per_gap)]
    rows = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for step in rounds:
        cells = [str(step), *(_format(values[c.metric].get(step), c.digits) for c in columns)]
        cells += [" ".join(_format(values[f"{c.metric}{g}"].get(step), c.digits) for g in gaps) for c in per_gap]
        rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows)


def first_rounds(client, run_id: str, prefix: str = "policy/sampled_success_gap",
                 reached: float | None = None) -> dict[int, int | None]:
    """Per gap, the first round whose ``<prefix><gap>`` is above 0, or at least ``reached`` (``None`` for a gap no
    round has reached yet); by default the first round whose sampled evaluation holds a bridge of the gap.

    Raises:
        ReportError: when the run logged no ``<prefix><gap>`` at all.
    """
    logged = client.get_run(run_id).data.metrics
    gaps = sorted(int(m.group(1)) for key in logged if (m := re.fullmatch(re.escape(prefix) + r"(\d+)", key)))
    if not gaps:
        raise ReportError(f"the run {run_id} logged no metric {prefix}<gap>")

    def hit(value: float) -> bool:
        return value > 0 if reached is None else value >= reached

    return {gap: next((step for step, value in metric_history(client, run_id, f"{prefix}{gap}") if hit(value)), None)
            for gap in gaps}
