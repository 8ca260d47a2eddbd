"""The report's Table 2, Table 3, Figure 8 and Figure 9 regenerated from MLflow runs, mean ± SE over seeds:
``report.md`` and its PNGs, written to a folder and logged to the sweeps' parent runs."""

from __future__ import annotations

import dataclasses
import datetime
from pathlib import Path

from bridge.study.curves import ROUND_METRIC, TRAINING_SUCCESS, Curve, logged_gaps, round_curves, training_curves
from bridge.study.figures import plot_figure8, plot_figure9
from bridge.study.rows import PROJECT_ROOT, ReportConfiguration, report_configurations
from bridge.study.tables import (
    RETURN, SUCCESS, Table2Row, Table3Row, markdown_configurations, markdown_differences, markdown_table2,
    markdown_table3, table2, table3,
)
from bridge.tracking.runs import ReportError, Selection, publishable_uri


@dataclasses.dataclass
class Report:
    """What :func:`write_report` made: the tables' rows, the curves and the files."""

    configurations: list[ReportConfiguration]
    table2: list[Table2Row]
    table3: list[Table3Row]
    figure8: list[Curve]
    figure9: list[tuple[str, list[Curve]]]
    files: list[Path]
    notes: list[str]


def write_report(client, selection: Selection, out_dir: Path, round_metric: str = ROUND_METRIC) -> Report:
    """Tables 2 and 3 and Figures 8 and 9 as ``report.md`` and PNGs in ``out_dir``, and as artifacts
    (``report/``) of every sweep parent run in the selection.

    Args:
        client: the MLflow client the selection was read with (for metric histories and artifacts).
        selection: the runs (:func:`bridge.tracking.runs.select_runs`).
        out_dir: the folder to write to (created if missing).
        round_metric: Figure 8's metric per round.

    Raises:
        ReportError: when no run has any of the metrics the report is made of.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    notes = list(selection.notes)
    params = {r.run_id: dict(client.get_run(r.run_id).data.params) for r in selection.runs}
    configs = report_configurations(selection.runs, notes, params)
    t2, t3 = table2(configs, notes), table3(configs, notes)
    f8 = round_curves(client, configs, round_metric)
    gaps = logged_gaps(selection.runs)
    f9 = [(c.label, curves) for c in configs if (curves := training_curves(client, c, gaps))]
    if not (t2 or t3 or f8 or f9):
        raise ReportError(f"none of the {len(selection.runs)} runs logged {RETURN}, {SUCCESS}, final/w_*, "
                          f"{round_metric} or {TRAINING_SUCCESS}<gap>: are these runs of launch/train.py or "
                          "launch/rlhf.py, and did they get to their final evaluation?")
    # A published report names the store relative to the project, not by a path on the machine it was made on.
    store = publishable_uri(selection.tracking_uri, PROJECT_ROOT)
    sections = [
        "# Seed replication: the report's Table 2, Table 3, Figures 8 and 9",
        f"Runs: {len(selection.runs)} from {selection.source} at {store}; written "
        f"{datetime.datetime.now().strftime('%Y-%m-%d %H:%M')}. Mean ± standard error over seeds (sample standard "
        "deviation / √n; – for a single seed); the report columns are the report's own single runs.",
        "## Table 2: average return under θ* and greedy success rate (final evaluation, mean over gaps)",
        markdown_table2(t2) if t2 else f"No run logged {RETURN} or {SUCCESS}.",
        "## Table 3: learned linear coefficients",
        markdown_table3(t3, {c.label: c.row for c in configs}) if t3 else "No run logged final/w_* (no linear reward).",
    ]
    if differences := markdown_differences(configs):
        sections += ["## Settings off the report's", "What each configuration of a report row set otherwise than "
                     "the report's annex A.2 (its resolved configuration against bridge/study/settings.py); † "
                     "in the tables marks these.", differences]
    files = []
    if f8:
        plot_figure8(f8, out_dir / "figure8.png", round_metric)
        files.append(out_dir / "figure8.png")
        sections += [f"## Figure 8: {round_metric} per round", "![Figure 8](figure8.png)"]
    else:
        sections += ["## Figure 8", f"No run logged {round_metric} (only RLHF runs have rounds)."]
    if f9:
        plot_figure9(f9, out_dir / "figure9.png")
        files.append(out_dir / "figure9.png")
        sections += ["## Figure 9: training success rate per gap over training episodes",
                     "Moving average of the last 100 training episodes of each gap (sampled actions); seeds are "
                     "interpolated onto a common episode axis and each counts up to its own last episode.",
                     "![Figure 9](figure9.png)"]
    else:
        sections += ["## Figure 9", f"No run logged {TRAINING_SUCCESS}<gap>."]
    sections += ["## Configurations", markdown_configurations(configs)]
    if notes:
        sections += ["## Notes", "\n".join(f"- {n}" for n in notes)]
    (out_dir / "report.md").write_text("\n\n".join(sections) + "\n")
    files.insert(0, out_dir / "report.md")
    for parent in selection.parents:
        for path in files:
            client.log_artifact(parent, str(path), "report")
    return Report(configs, t2, t3, f8, f9, files, notes)
