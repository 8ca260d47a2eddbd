"""The report's Table 2, Table 3, Figure 8 and Figure 9 regenerated from MLflow runs, mean ± SE over seeds, the
label-efficiency figure and table where the runs hold such a study, and the reward study's figure, table and
tests where they hold runs of launch/reward_only.py: ``report.md`` and its PNGs, written to a folder and logged to
the sweeps' parent runs."""

from __future__ import annotations

import dataclasses
import datetime
from pathlib import Path
from typing import Sequence

from bridge.study.curves import ROUND_METRIC, TRAINING_SUCCESS, Curve, logged_gaps, round_curves, training_curves
from bridge.study.figures import plot_figure8, plot_figure9, plot_label_efficiency, plot_leaderboard, plot_reward_study
from bridge.study.leaderboard import leaderboard, markdown_differences as markdown_tier_differences
from bridge.study.leaderboard import markdown_leaderboard, tier_differences
from bridge.study.label_efficiency import (
    LABELS_KEY, POINTS_FILE, Line, label_efficiency, markdown_label_efficiency, merge_points, read_all_points,
    split_studies, write_points,
)
from bridge.study.reward_study import (is_reward_only, markdown_study, markdown_tests, pair_tests, rests_on,
                                      reward_studies)
from bridge.study.rows import PROJECT_ROOT, ReportConfiguration, report_configurations
from bridge.study.tables import (
    RETURN, SUCCESS, GapSuccessTable, Table2Row, Table3Row, markdown_configurations, markdown_differences,
    markdown_success_per_gap, markdown_table2, markdown_table3, markdown_whose_failures, success_per_gap, table2,
    table3, whose_failures,
)
from bridge.tracking.runs import ReportError, Selection, publishable_uri

LABEL_EFFICIENCY_FIGURE = "label_efficiency.png"
LEADERBOARD_FIGURE = "leaderboard.png"
REWARD_STUDY_FIGURE = "reward_study.png"


@dataclasses.dataclass
class Report:
    """What :func:`write_report` made: the tables' rows, the curves, the label-efficiency lines and the files."""

    configurations: list[ReportConfiguration]
    table2: list[Table2Row]
    table3: list[Table3Row]
    figure8: list[Curve]
    figure9: list[tuple[str, list[Curve]]]
    files: list[Path]
    notes: list[str]
    label_efficiency: list[Line] = dataclasses.field(default_factory=list)
    success_per_gap: list[GapSuccessTable] = dataclasses.field(default_factory=list)


def write_report(client, selection: Selection, out_dir: Path, round_metric: str = ROUND_METRIC,
                 points: Sequence[Path] = ()) -> Report:
    """Tables 2 and 3, Figures 8 and 9 and, where the runs hold a label-efficiency study, its figure and table,
    as ``report.md`` and PNGs in ``out_dir``, and as artifacts (``report/``) of every sweep parent run in the
    selection. A study's runs are in its own section only: its dozens of configurations would bury the tables.

    Args:
        client: the MLflow client the selection was read with (for metric histories and artifacts).
        selection: the runs (:func:`bridge.tracking.runs.select_runs`).
        out_dir: the folder to write to (created if missing).
        round_metric: Figure 8's metric per round.
        points: files of an earlier label-efficiency study's points (a report's ``label_efficiency.csv``), drawn
            and tabled with the runs' own; a point the runs have too is the runs'.

    Raises:
        ReportError: when no run has any of the metrics the report is made of, or a file of points does not read.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    notes = list(selection.notes)
    params = {r.run_id: dict(client.get_run(r.run_id).data.params) for r in selection.runs}
    earlier = read_all_points(points)
    rewards = reward_studies(client, selection.runs, params, notes)
    studies, others = split_studies([r for r in selection.runs if not is_reward_only(r)], params, earlier)
    lines = label_efficiency(studies, notes)
    if points:
        lines = merge_points(lines, earlier, notes, ", ".join(Path(p).name for p in points))
    if studies:
        notes.append(f"{sum(map(len, studies))} run(s) of a label-efficiency study (several {LABELS_KEY} for one "
                     "query strategy) are in its own section, not in Tables 2–3 and Figures 8–9.")
    configs = report_configurations(others, notes, params)
    t2, t3, per_gap = table2(configs, notes), table3(configs, notes), success_per_gap(configs)
    f8 = round_curves(client, configs, round_metric)
    gaps = logged_gaps(others)
    f9 = [(c.label, curves) for c in configs if (curves := training_curves(client, c, gaps))]
    measured = any(v.n for line in lines for p in line.points for v in p.values.values()) or any(
        c.values for curves in rewards.values() for c in curves)
    if not (t2 or t3 or f8 or f9 or measured):
        raise ReportError(f"none of the {len(selection.runs)} runs logged {RETURN}, {SUCCESS}, final/w_*, "
                          f"{round_metric} or {TRAINING_SUCCESS}<gap>: are these runs of launch/train.py or "
                          "launch/rlhf.py, and did they get to their final evaluation?")
    # A published report names the store relative to the project, not by a path on the machine it was made on.
    store = publishable_uri(selection.tracking_uri, PROJECT_ROOT)
    title = ("Seed replication: the report's Table 2, Table 3, Figures 8 and 9" if others else
             "Label efficiency" if lines else "The reward study")
    sections = [
        f"# {title}",
        f"Runs: {len(selection.runs)} from {selection.source} at {store}"
        + "".join(f", and the points of {Path(p).name}" for p in points) + "; written "
        f"{datetime.datetime.now().strftime('%Y-%m-%d %H:%M')}. Mean ± standard error over seeds (sample standard "
        "deviation / √n; – for a single seed)" + ("; the report columns are the report's own single runs." if others
                                                  else "."),
    ]
    files = []
    if others:
        sections += _replication_sections(configs, t2, t3, per_gap, f8, f9, round_metric, out_dir, files)
    if lines:
        sections += _label_efficiency_sections(lines, out_dir, files)
    if any(c.values for curves in rewards.values() for c in curves):
        sections += _reward_study_sections(rewards, out_dir, files)
    if others:
        sections += ["## Configurations", markdown_configurations(configs)]
    if notes:
        sections += ["## Notes", "\n".join(f"- {n}" for n in notes)]
    (out_dir / "report.md").write_text("\n\n".join(sections) + "\n")
    files.insert(0, out_dir / "report.md")
    for parent in selection.parents:
        for path in files:
            client.log_artifact(parent, str(path), "report")
    return Report(configs, t2, t3, f8, f9, files, notes, lines, per_gap)


def _replication_sections(configs: list[ReportConfiguration], t2: list[Table2Row], t3: list[Table3Row],
                          per_gap: list[GapSuccessTable], f8: list[Curve], f9: list[tuple[str, list[Curve]]],
                          round_metric: str, out_dir: Path, files: list[Path]) -> list[str]:
    """Tables 2 and 3, the success per gap of every protocol, the settings off the report's, Figures 8 and 9
    (drawn into ``out_dir``, added to ``files``), as Markdown sections."""
    sections = [
        "## Table 2: average return under θ* and greedy success rate (final evaluation, mean over gaps)",
        markdown_table2(t2) if t2 else f"No run logged {RETURN} or {SUCCESS}.",
    ]
    for table in per_gap:
        name = "the report's protocol" if table.protocol == "report" else f"protocol `{table.protocol}`"
        actions = "sampled" if table.protocol.split("/")[0] == "sampled" else "greedy"
        rests_on = ("; in brackets, the distinct constructions (episodes) one seed's rate rests on"
                    if any(r.distinct for r in table.rows) else "")
        sections += [f"### Success per gap under {name}",
                     f"Success rate of the final evaluation ({actions} actions), mean ± SE over seeds{rests_on}.",
                     markdown_success_per_gap(table)]
    if failures := whose_failures(configs):
        sections += ["### Whose failure: the reward's or the policy's",
                     "Per seed and gap, the final policy's greedy success under the report's protocol beside the final "
                     "reward's exact success on the same gap's training tasks: is the episode a perfect optimiser of "
                     "the learned reward would build a bridge (`launch/judge_reward.py`; no policy in it)? A gap the "
                     "policy fails is the reward's failure when the reward's optimum is no bridge either, and the "
                     "policy's when it is one. (A gap of several tasks shows its shares; below 1 counts as failed.)",
                     markdown_whose_failures(failures)]
    sections += [
        "## Table 3: learned linear coefficients",
        markdown_table3(t3, {c.label: c.row for c in configs}) if t3 else "No run logged final/w_* (no linear reward).",
    ]
    if differences := markdown_differences(configs):
        sections += ["## Settings off the report's", "What each configuration of a report row set otherwise than "
                     "the report's annex A.2 (its resolved configuration against bridge/study/report_settings.py); † "
                     "in the tables marks these.", differences]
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
    return sections


def _reward_study_sections(studies: dict, out_dir: Path, files: list[Path]) -> list[str]:
    """The reward study's figure (drawn into ``out_dir``, added to ``files``), its table and its tests."""
    plot_reward_study(studies, out_dir / REWARD_STUDY_FIGURE)
    files.append(out_dir / REWARD_STUDY_FIGURE)
    sections = ["## The reward alone, judged exactly",
                "Each strategy's reward learnt from its seed's recorded pool with no policy (launch/reward_only.py), "
                "judged on every episode of every held-out task: the share of tasks whose learned optimum is a "
                "bridge, and its regret under θ*. Mean ± SE over seeds; seeds share their pool across strategies, "
                "so pairs are tested seed by seed (paired t-test, Holm-corrected over the pairs of a budget).",
                f"![The reward study]({REWARD_STUDY_FIGURE})"]
    for name, curves in studies.items():
        sections += [f"### {name or 'reward study'}", f"Rests on: {rests_on(curves)}.", markdown_study(curves)]
        for measure, title in (("success", "held-out exact success"), ("regret", "held-out regret")):
            sections += [f"Pairs whose {title} differs (Holm-adjusted p < 0.05; in brackets the difference the study "
                         "resolves, 2.8 × the median SE of the paired differences):",
                         markdown_tests(pair_tests(curves, measure))]
    return sections


def _label_efficiency_sections(lines: list[Line], out_dir: Path, files: list[Path]) -> list[str]:
    """The label-efficiency figure (drawn into ``out_dir``, added to ``files``) and its table."""
    plot_label_efficiency(lines, out_dir / LABEL_EFFICIENCY_FIGURE)
    write_points(lines, out_dir / POINTS_FILE)
    files += [out_dir / LABEL_EFFICIENCY_FIGURE, out_dir / POINTS_FILE]
    return ["## Label efficiency: the final policy and reward against the number of labels",
            f"Per query strategy and number of labels ({LABELS_KEY}), mean ± SE over seeds of the final evaluation: "
            "the held-out protocol's greedy success and return under θ* (as a share of the exact optimum of the "
            "same tasks), each the mean over gaps, and the cosine of the learned coefficients with θ* "
            "(docs/results/label-efficiency.md).",
            f"![Label efficiency]({LABEL_EFFICIENCY_FIGURE})", markdown_label_efficiency(lines),
            f"The points, with their runs' ids, are in [{POINTS_FILE}]({POINTS_FILE}): "
            "`launch/report.py --points` draws them beside a later sweep's."]


@dataclasses.dataclass
class LeaderboardReport:
    """What :func:`write_leaderboard` made."""

    board: object
    files: list[Path]
    notes: list[str]


def write_leaderboard(client, selection: Selection, out_dir: Path) -> LeaderboardReport:
    """The benchmark suite's leaderboard (:mod:`bridge.study.leaderboard`) as ``leaderboard.md`` and
    ``leaderboard.png`` in ``out_dir``, and as artifacts (``report/``) of every sweep parent run in the selection.

    Raises:
        ReportError: when no run of the selection was made on a tier of the suite.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    notes = list(selection.notes)
    try:
        board = leaderboard(selection.runs, notes)
    except ValueError as error:
        raise ReportError(f"{error} (none of the {len(selection.runs)} runs has a choice.suite tag)") from error
    plot_leaderboard(board, out_dir / LEADERBOARD_FIGURE)
    store = publishable_uri(selection.tracking_uri, PROJECT_ROOT)
    seeds = sorted({c.seeds for by_tier in board.cells.values() for c in by_tier.values()})
    sections = [
        "# The benchmark suite's leaderboard",
        f"Runs: {sum(c.seeds for by_tier in board.cells.values() for c in by_tier.values())} from {selection.source} at "
        f"{store}; written {datetime.datetime.now().strftime('%Y-%m-%d %H:%M')}; {', '.join(map(str, seeds))} "
        "seed(s) a cell. Held-out success: each run's mean over its tier's gap groups, mean ± SE over seeds; in "
        "brackets the 95 % Wilson interval of every seed's held-out episodes pooled (independent episodes: distinct "
        "tasks); the report's tier holds nothing out and shows its training task (docs/suite.md).",
        f"![The leaderboard]({LEADERBOARD_FIGURE})",
        "## Held-out success", markdown_leaderboard(board),
        "## Which methods differ, tier by tier",
        "A difference is shown where it exceeds 1.96 × √(SE₁² + SE₂²) of the two methods' seeds.",
        markdown_tier_differences(tier_differences(board)),
        "## Methods", "\n".join(f"- **{label}**: " + ", ".join(f"`{k}={v}`" for k, v in sorted(tags.items()))
                                for label, tags in board.methods.items()),
    ]
    if notes:
        sections += ["## Notes", "\n".join(f"- {n}" for n in notes)]
    (out_dir / "leaderboard.md").write_text("\n\n".join(sections) + "\n")
    files = [out_dir / "leaderboard.md", out_dir / LEADERBOARD_FIGURE]
    for parent in selection.parents:
        for path in files:
            client.log_artifact(parent, str(path), "report")
    return LeaderboardReport(board, files, notes)
