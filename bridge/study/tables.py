"""The report's Table 2 (average return under θ* and greedy success rate) and Table 3 (learned linear
coefficients, and those before the first fit) over seeds, beside its published single runs, their Markdown,
and the list of what each † configuration set otherwise than the report."""

from __future__ import annotations

import dataclasses
import re
from typing import Mapping, NamedTuple, Sequence

import numpy as np

from bridge.sim import FEATURE_NAMES, THETA_STAR
from bridge.study.estimates import Estimate, estimate
from bridge.study.rows import PUBLISHED_INITIAL, PUBLISHED_TABLE2, PUBLISHED_TABLE3, ReportConfiguration

RETURN, SUCCESS = "final/return_mean", "final/success_mean"
# Beside the report's protocol, where the runs have them: the exact limit of the return on the same tasks,
# and the success on what training never saw (the heldout protocol, bridge/agents/eval_protocols.py).
OPTIMUM, HELDOUT_SUCCESS = "final/optimum_mean", "final/heldout/success_mean"
REWARD_EXACT = "final/reward_exact/train_success"  # the exact judge's: is the final reward's optimum a bridge?
REWARD_EXACT_GAP = "final/reward_exact/train_success_gap{gap}"  # ... on one gap's training tasks
WEIGHT_PREFIX, COSINE = "final/w_", "final/cosine_theta"
INITIAL_PREFIX, INITIAL_COSINE = "initial/w_", "initial/cosine_theta"  # logged before round 0's fit
DAGGER = " †"
# A protocol's success on one gap: final/success_gap<g> (the report's protocol), final/<protocol>/…
# (and final/<protocol>/<condition>/… for a protocol with conditions), beside the distinct constructions it saw.
GAP_SUCCESS = re.compile(r"^final/(?:(?P<protocol>.+)/)?success_gap(?P<gap>\d+)$")
REPORT_PROTOCOL = "report"
PROTOCOL_ORDER = ("report", "heldout", "layouts", "sampled")


@dataclasses.dataclass
class Table2Row:
    """One configuration's average return under θ* and greedy success rate."""

    label: str
    ret: Estimate
    success: Estimate
    published: tuple[float, float] | None
    modified: bool = False
    optimum: Estimate = Estimate(float("nan"), float("nan"), 0)
    heldout: Estimate = Estimate(float("nan"), float("nan"), 0)
    reward_exact: Estimate = Estimate(float("nan"), float("nan"), 0)  # the final reward's exact success, training tasks


class Table3Row(NamedTuple):
    """One configuration's learned linear coefficients (in the order of FEATURE_NAMES) and their cosine with θ*;
    the same before the first fit where the runs logged them (``None`` otherwise)."""

    label: str
    weights: list[Estimate]
    cosine: Estimate
    initial: list[Estimate] | None = None
    initial_cosine: Estimate | None = None
    modified: bool = False


@dataclasses.dataclass
class GapSuccessRow:
    """One configuration's success per gap under one protocol, and the distinct constructions (episodes)
    a seed's rate rests on, where its runs logged them."""

    label: str
    success: dict[int, Estimate]
    distinct: dict[int, float]
    modified: bool = False


@dataclasses.dataclass
class GapSuccessTable:
    """Success per gap under one protocol (greedy, or sampled for ``sampled``), one row per configuration that logged it."""

    protocol: str
    gaps: list[int]
    rows: list[GapSuccessRow]


def _protocol_key(protocol: str) -> tuple[int, str]:
    base = protocol.split("/")[0]
    return (PROTOCOL_ORDER.index(base) if base in PROTOCOL_ORDER else len(PROTOCOL_ORDER), protocol)


def success_per_gap(configs: Sequence[ReportConfiguration]) -> list[GapSuccessTable]:
    """For every protocol some run's final evaluation logged, each configuration's success per gap, mean ± SE
    over its seeds: the report's protocol first, then ``heldout``, ``layouts``, ``sampled`` and the others."""
    found: dict[str, set[int]] = {}
    for c in configs:
        for r in c.runs:
            for metric in r.metrics:
                if match := GAP_SUCCESS.match(metric):
                    found.setdefault(match["protocol"] or REPORT_PROTOCOL, set()).add(int(match["gap"]))
    tables = []
    for protocol in sorted(found, key=_protocol_key):
        prefix = "final/" if protocol == REPORT_PROTOCOL else f"final/{protocol}/"
        gaps, rows = sorted(found[protocol]), []
        for c in configs:
            success = {g: estimate(r.metrics[m] for r in c.runs if (m := f"{prefix}success_gap{g}") in r.metrics)
                       for g in gaps}
            if not any(e.n for e in success.values()):
                continue
            distinct = {g: estimate(r.metrics[m] for r in c.runs if (m := f"{prefix}distinct_gap{g}") in r.metrics)
                        for g in gaps}
            rows.append(GapSuccessRow(c.label, success, {g: e.mean for g, e in distinct.items() if e.n}, c.modified))
        tables.append(GapSuccessTable(protocol, gaps, rows))
    return tables


def markdown_success_per_gap(table: GapSuccessTable) -> str:
    """One protocol's table: a row per configuration, mean ± SE over seeds per gap, and in brackets the distinct
    constructions of a seed that each rate rests on (a mean over seeds where they differ)."""
    lines = ["| configuration | seeds | " + " | ".join(f"gap {g}" for g in table.gaps) + " |",
             "|---|---|" + "---|" * len(table.gaps)]
    for r in table.rows:
        cells = []
        for g in table.gaps:
            cell = str(r.success[g])
            if g in r.distinct:
                n = r.distinct[g]
                cell += f" ({n:.0f})" if float(n).is_integer() else f" ({n:.1f})"
            cells.append(cell)
        seeds = max(e.n for e in r.success.values())
        lines.append(f"| {r.label}{DAGGER if r.modified else ''} | {seeds} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _values(config: ReportConfiguration, metric: str, missing: dict[str, list[str]]) -> list[float]:
    """The runs' values of ``metric``; the runs without it are added to ``missing[metric]``."""
    missing_here = [f"{r.name} (seed {r.seed})" for r in config.runs if metric not in r.metrics]
    if missing_here:
        missing.setdefault(metric, []).extend(missing_here)
    return [r.metrics[metric] for r in config.runs if metric in r.metrics]


def _missing_note(table: str, missing: dict[str, list[str]], notes: list[str]) -> None:
    for metric, runs in missing.items():
        listed = ", ".join(runs[:8]) + (f" and {len(runs) - 8} more" if len(runs) > 8 else "")
        notes.append(f"left out of {table}: {len(runs)} run(s) without {metric}: {listed}.")


def table2(configs: Sequence[ReportConfiguration], notes: list[str]) -> list[Table2Row]:
    """Table 2 for every configuration with at least one run that logged the final evaluation.

    Args:
        configs: the configurations, in the order of the table.
        notes: where to name the runs left out for want of a metric.
    """
    rows, missing = [], {}
    for c in configs:
        ret, success = estimate(_values(c, RETURN, missing)), estimate(_values(c, SUCCESS, missing))
        if ret.n or success.n:
            optional = [estimate(r.metrics[m] for r in c.runs if m in r.metrics)
                        for m in (OPTIMUM, HELDOUT_SUCCESS, REWARD_EXACT)]
            rows.append(Table2Row(c.label, ret, success, PUBLISHED_TABLE2.get(c.row), c.modified, *optional))
    _missing_note("Table 2", missing, notes)
    return rows


def table3(configs: Sequence[ReportConfiguration], notes: list[str]) -> list[Table3Row]:
    """Table 3: the learned linear coefficients (and their cosine with θ*) of configurations that have them;
    ``configs`` and ``notes`` as for :func:`table2`."""
    rows, missing = [], {}
    for c in configs:
        if not any(f"{WEIGHT_PREFIX}{FEATURE_NAMES[0]}" in r.metrics for r in c.runs):
            continue  # not a linear reward model
        weights = [estimate(_values(c, f"{WEIGHT_PREFIX}{name}", missing)) for name in FEATURE_NAMES]
        initial = initial_cosine = None
        if any(f"{INITIAL_PREFIX}{FEATURE_NAMES[0]}" in r.metrics for r in c.runs):  # runs from before: none
            initial = [estimate(_values(c, f"{INITIAL_PREFIX}{name}", missing)) for name in FEATURE_NAMES]
            initial_cosine = estimate(_values(c, INITIAL_COSINE, missing))
        rows.append(Table3Row(c.label, weights, estimate(_values(c, COSINE, missing)), initial, initial_cosine,
                              c.modified))
    _missing_note("Table 3", missing, notes)
    return rows


def _published(value: float | None) -> str:
    return "–" if value is None else f"{value:.2f}"


def markdown_table2(rows: Sequence[Table2Row]) -> str:
    """Table 2 in Markdown, the report's single runs beside each estimate; † marks a modified configuration.
    Where runs logged them, the exact optimum of the return and the held-out protocol's success follow, and the
    final reward's exact success (the share of training tasks whose learned optimum is a bridge, with no policy in
    it: beside the policy's success, whose failure it is)."""
    extra = any(r.optimum.n or r.heldout.n for r in rows)  # columns only where some run logged them
    judged = any(r.reward_exact.n for r in rows)
    lines = ["| configuration | seeds | average return under θ* | report | greedy success rate | report |"
             + (" exact optimum under θ* | held-out success |" if extra else "")
             + (" the reward's exact success |" if judged else ""),
             "|---|---|---|---|---|---|" + ("---|---|" if extra else "") + ("---|" if judged else "")]
    for r in rows:
        ret, success = r.published or (None, None)
        lines.append(f"| {r.label}{DAGGER if r.modified else ''} | {max(r.ret.n, r.success.n)} | {r.ret} "
                     f"| {_published(ret)} | {r.success} | {_published(success)} |"
                     + (f" {r.optimum} | {r.heldout} |" if extra else "") + (f" {r.reward_exact} |" if judged else ""))
    if any(r.modified for r in rows):
        lines.append(f"\n{DAGGER.strip()} not the report's settings (see Settings off the report's).")
    return "\n".join(lines)


@dataclasses.dataclass
class FailureRow:
    """One seed's final policy beside its final reward, per gap: the policy's greedy success under the report's
    protocol and the reward's exact success on the same gaps' training tasks (the share whose learned optimum, what a
    perfect optimiser of the reward would build, is a bridge)."""

    label: str
    seed: str
    policy: dict[int, float]
    reward: dict[int, float]

    @property
    def reward_failures(self) -> list[int]:
        """Gaps the policy fails where the reward's optimum is no bridge either: the reward's failures."""
        return [g for g in self.policy if self.policy[g] < 1 and self.reward[g] < 1]

    @property
    def policy_failures(self) -> list[int]:
        """Gaps the policy fails although the reward's optimum is a bridge: the policy's failures."""
        return [g for g in self.policy if self.policy[g] < 1 and self.reward[g] == 1]

    @property
    def beyond_reward(self) -> list[int]:
        """Gaps the policy bridges although the reward's optimum is no bridge."""
        return [g for g in self.policy if self.policy[g] == 1 and self.reward[g] < 1]


def whose_failures(configs: Sequence[ReportConfiguration]) -> list[FailureRow]:
    """A row per run that logged both its policy's success per gap (``final/success_gap<g>``) and its final reward's
    exact success per gap (``final/reward_exact/train_success_gap<g>``), on the gaps that have both."""
    rows = []
    for c in configs:
        for r in sorted(c.runs, key=lambda r: (len(r.seed), r.seed)):
            gaps = sorted(int(m["gap"]) for metric in r.metrics if (m := GAP_SUCCESS.match(metric))
                          and m["protocol"] is None and REWARD_EXACT_GAP.format(gap=m["gap"]) in r.metrics)
            if gaps:
                rows.append(FailureRow(c.label, r.seed, {g: r.metrics[f"final/success_gap{g}"] for g in gaps},
                                       {g: r.metrics[REWARD_EXACT_GAP.format(gap=g)] for g in gaps}))
    return rows


def markdown_whose_failures(rows: Sequence[FailureRow]) -> str:
    """The rows as a table (a share of 1 or 0 as ``1``/``0``; a gap of several tasks as its share), then per
    configuration how many of its failed (seed, gap) cells were the reward's and how many the policy's."""
    gaps = sorted({g for r in rows for g in r.policy})

    def shares(values: Mapping[int, float]) -> str:
        return " ".join("·" if g not in values else f"{values[g]:.0f}" if values[g] in (0, 1) else f"{values[g]:.2f}"
                        for g in gaps)

    def listed(found: Sequence[int]) -> str:
        return ", ".join(map(str, found)) or "–"

    span = f"gaps {gaps[0]}–{gaps[-1]}" if len(gaps) > 1 else f"gap {gaps[0]}"
    lines = [f"| configuration | seed | the policy's greedy success, {span} | the reward's exact success, {span} "
             "| the reward's failures (gaps) | the policy's failures (gaps) |", "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r.label} | {r.seed} | {shares(r.policy)} | {shares(r.reward)} | "
                     f"{listed(r.reward_failures)} | {listed(r.policy_failures)} |")
    lines.append("")
    for label in dict.fromkeys(r.label for r in rows):
        mine = [r for r in rows if r.label == label]
        failed = sum(len(r.reward_failures) + len(r.policy_failures) for r in mine)
        reward, policy = sum(len(r.reward_failures) for r in mine), sum(len(r.policy_failures) for r in mine)
        beyond = sum(len(r.beyond_reward) for r in mine)
        cells = sum(len(r.policy) for r in mine)
        text = (f"- **{label}** ({len(mine)} seeds, {cells} (seed, gap) cells): "
                + (f"{failed} failed, {reward} the reward's (its optimum is no bridge: a perfect optimiser of it "
                   f"fails too) and {policy} the policy's (the reward's optimum bridges; the policy did not build it)"
                   if failed else "the policy fails no gap"))
        if beyond:
            text += f"; on {beyond} the policy bridges where the reward's optimum does not"
        lines.append(text + ".")
    return "\n".join(lines)


def markdown_table3(rows: Sequence[Table3Row], labels_to_rows: Mapping[str, str | None]) -> str:
    """Table 3 in Markdown, after a row of θ* less its mean, with the report's coefficients under each
    configuration that reproduces a row of its Table 3.

    Args:
        rows: the table's rows.
        labels_to_rows: each configuration's label → the report's row it reproduces (or None).
    """
    theta = np.asarray(THETA_STAR)
    lines = ["| | seeds | " + " | ".join(FEATURE_NAMES) + " | cos(w, θ*) |",
             "|---|---|" + "---|" * (len(FEATURE_NAMES) + 1),
             "| θ* − mean | | " + " | ".join(f"{v:.2f}" for v in theta - theta.mean()) + " | |"]
    def line(label: str, weights: Sequence[Estimate], cosine: Estimate) -> str:
        return f"| {label} | {max(w.n for w in weights)} | " + " | ".join(map(str, weights)) + f" | {cosine} |"

    def published_line(label: str, values: Sequence[float] | None) -> list[str]:
        return [f"| *report: {label}* | 1 | " + " | ".join(f"*{v:.2f}*" for v in values) + " | |"] if values else []

    for r in rows:
        row = labels_to_rows.get(r.label)
        lines.append(line(r.label + (DAGGER if r.modified else ""), r.weights, r.cosine))
        lines += published_line(str(row), PUBLISHED_TABLE3.get(row))
        if r.initial is not None:
            lines.append(line(f"{r.label}: initial coefficients", r.initial, r.initial_cosine))
            lines += published_line(f"{row}, initial coefficients", PUBLISHED_INITIAL.get(row))
    return "\n".join(lines)


def markdown_differences(configs: Sequence[ReportConfiguration]) -> str:
    """For each configuration of a report row, the settings its runs had otherwise than the report's
    (:mod:`bridge.study.report_settings`), or that it matched them, or why it was judged by its tags instead."""
    lines = []
    for c in configs:
        if c.row is None:
            continue
        if c.differences is None:
            how = "overrides or another preset" if c.modified else "none"
            lines.append(f"- **{c.label}**{DAGGER if c.modified else ''}: no logged configuration, judged by its "
                         f"tags: {how}.")
        elif c.differences:
            lines.append(f"- **{c.label}**{DAGGER}: " + "; ".join(map(str, c.differences)) + ".")
        else:
            lines.append(f"- **{c.label}**: the report's settings.")
        if c.unlogged:
            lines[-1] += f" Not logged, so not checked: {', '.join(c.unlogged)}."
    return "\n".join(lines)


def markdown_configurations(configs: Sequence[ReportConfiguration]) -> str:
    """A Markdown list of the configurations: their seeds and every tag that defines them."""
    lines = []
    for c in configs:
        tags = ", ".join(f"{k.removeprefix('choice.')}={v}" for k, v in sorted(c.tags.items()) if v)
        lines.append(f"- **{c.label}**: seeds {', '.join(c.seeds)}; {tags}")
    return "\n".join(lines)
