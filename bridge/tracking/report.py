"""The report's Table 2, Table 3, Figure 8 and Figure 9 regenerated from MLflow runs, mean ± SE over seeds.

Runs come from MLflow experiments or from the parent runs of sweeps (``bridge.tracking.sweep``). Runs that
differ only in their seed form one *configuration*: their tags less the seed and the bookkeeping tags
(``mlflow.*``, ``sweep*``). A configuration is named after the report's row it reproduces (``ROWS``) where
its tags say so. Where a seed was run more than once (a repeated sweep), its latest run counts.

The standard error is the sample standard deviation over seeds divided by √n (undefined for one seed).
Everything reads MLflow through the client API; a :class:`ReportError` carries every message meant for the
user (an empty experiment, an unknown run, runs missing a metric the tables need).
"""

from __future__ import annotations

import dataclasses
import datetime
import math
from pathlib import Path
from typing import Callable, Iterable, Mapping, Sequence

import numpy as np

from bridge.sim.simulator import FEATURE_NAMES, THETA_STAR
from bridge.tracking.sweep import PARENT_ROLE

# The report's single-run numbers (shared/spec/rlhf.md §7): (average return under θ*, greedy success rate).
PUBLISHED_TABLE2 = {
    "forward RL (θ*)": (6.03, 1.0),
    "RLHF linear": (6.17, 1.0),
    "RLHF disagreement": (6.05, 1.0),
    "RLHF CNN": (-1.32, 0.0),
    "RLHF human": (5.00, 1.0),
}
# Learned linear coefficients, in the order of FEATURE_NAMES (action, closer, success, failure, sides, opposing).
PUBLISHED_TABLE3 = {
    "RLHF linear": (-0.84, 0.74, 3.44, -2.80, -0.18, -0.36),
    "RLHF disagreement": (-0.40, 0.51, 2.28, -2.22, -0.10, 0.05),
    "RLHF human": (0.41, 0.76, 3.07, -3.78, -1.25, 0.78),
}


def _rlhf(reward_model: str, query: str | None, feedback: str) -> Callable[[Mapping[str, str]], bool]:
    def matches(tags: Mapping[str, str]) -> bool:
        return (tags.get("entry_point") == "rlhf" and tags.get("choice.reward_model") == reward_model
                and tags.get("choice.feedback") == feedback and query in (None, tags.get("choice.query")))

    return matches


def _forward_rl_on_theta_star(tags: Mapping[str, str]) -> bool:
    rewards = [o for o in tags.get("overrides", "").split() if o.startswith("reward=")]
    return tags.get("entry_point") == "train" and rewards in ([], ["reward=linear"])


# The report's rows and how a configuration's tags identify them.
ROWS: tuple[tuple[str, Callable[[Mapping[str, str]], bool]], ...] = (
    ("forward RL (θ*)", _forward_rl_on_theta_star),
    ("RLHF linear", _rlhf("linear", "random", "synthetic")),
    ("RLHF disagreement", _rlhf("linear", "disagreement", "synthetic")),
    ("RLHF CNN", _rlhf("cnn", "random", "synthetic")),
    ("RLHF human", _rlhf("linear", None, "human")),
)
# The presets that run a row as the report did (conf/experiment/); any other preset or override is flagged.
ROW_PRESETS = ("forward_rl", "rlhf_linear", "rlhf_disagreement", "rlhf_cnn")
RETURN, SUCCESS = "final/return_mean", "final/success_mean"
ROUND_METRIC = "policy/sampled_return"
TRAINING_SUCCESS, TRAINING_EPISODES = "train/success_gap", "train/episodes"
GAP_PANELS = ((1, 2, 3, 4, 5), (6, 7))  # Figure 9's two panels: the report's easy and hard gaps


class ReportError(Exception):
    """Input the report cannot work from; the message says what is wrong and what to do."""


@dataclasses.dataclass(frozen=True)
class RunRecord:
    """What the report needs of one MLflow run."""

    run_id: str
    name: str
    status: str
    start_time: int
    tags: Mapping[str, str]
    metrics: Mapping[str, float]

    @property
    def seed(self) -> str:
        return self.tags.get("seed", "?")


@dataclasses.dataclass
class Configuration:
    """Runs that differ only in their seed (one per seed)."""

    tags: dict[str, str]
    runs: list[RunRecord]
    label: str = ""
    row: str | None = None

    @property
    def seeds(self) -> list[str]:
        return sorted((r.seed for r in self.runs), key=lambda s: (len(s), s))

    @property
    def modified(self) -> bool:
        """True if the runs overrode settings or used a preset other than a row's (e.g. a reduced budget)."""
        preset = self.tags.get("choice.experiment")
        return bool(self.tags.get("overrides")) or (preset is not None and preset not in ROW_PRESETS)


@dataclasses.dataclass(frozen=True)
class Estimate:
    """Mean and standard error of the mean over ``n`` seeds (``se`` is NaN for fewer than two)."""

    mean: float
    se: float
    n: int

    def __str__(self) -> str:
        if self.n == 0:
            return "–"
        return f"{self.mean:.2f} ± {self.se:.2f}" if self.n > 1 else f"{self.mean:.2f} ± –"


def estimate(values: Iterable[float]) -> Estimate:
    """Mean ± standard error (sample standard deviation / √n) of ``values``."""
    x = np.asarray(list(values), dtype=float)
    if x.size == 0:
        return Estimate(math.nan, math.nan, 0)
    se = float(x.std(ddof=1) / math.sqrt(x.size)) if x.size > 1 else math.nan
    return Estimate(float(x.mean()), se, int(x.size))


# ---------------------------------------------------------------------------------------------- reading runs
@dataclasses.dataclass
class Selection:
    """The runs a report is made of, and what was left out on the way (for the notes)."""

    runs: list[RunRecord]
    source: str
    parents: list[str] = dataclasses.field(default_factory=list)
    notes: list[str] = dataclasses.field(default_factory=list)


def open_client(tracking_uri: str):
    """An MLflow client; a sqlite URI must name an existing database (reading never creates one).

    Raises:
        ReportError: for a sqlite file that does not exist.
    """
    from mlflow.tracking import MlflowClient

    if tracking_uri.startswith("sqlite:///") and not Path(tracking_uri[len("sqlite:///"):]).exists():
        raise ReportError(f"no MLflow database at {tracking_uri[len('sqlite:///'):]}: run an experiment first, "
                          "or point --tracking-uri (or $MLFLOW_TRACKING_URI) at the store the runs went to")
    return MlflowClient(tracking_uri=tracking_uri)


def _record(run) -> RunRecord:
    return RunRecord(run.info.run_id, run.info.run_name or run.info.run_id, run.info.status, run.info.start_time or 0,
                     dict(run.data.tags), dict(run.data.metrics))


def _search(client, experiment_ids: Sequence[str], filter_string: str = "") -> list:
    runs, token = [], None
    while True:
        page = client.search_runs(list(experiment_ids), filter_string=filter_string, max_results=1000,
                                  page_token=token)
        runs += list(page)
        token = page.token
        if not token:
            return runs


def parent_run_id(parent: str) -> str:
    """A parent run id given as itself or as a sweep folder holding ``mlflow_run_id``.

    Raises:
        ReportError: for a folder without the id file.
    """
    from bridge.tracking.mlflow_run import RUN_ID_FILE

    folder = Path(parent)
    if not folder.is_dir():
        return parent
    id_file = folder / RUN_ID_FILE
    if not id_file.exists():
        raise ReportError(f"{folder} has no {RUN_ID_FILE}: not a sweep folder with an MLflow parent run (the "
                          "sweep callback writes it; was the sweep run with an experiment preset?)")
    return id_file.read_text().strip()


def runs_of_parents(client, parents: Sequence[str]) -> tuple[list[RunRecord], list[str]]:
    """The child runs of each parent (in any experiment), and the parents' run ids.

    Raises:
        ReportError: for an unknown run id or a parent without children.
    """
    from mlflow.exceptions import MlflowException

    experiment_ids = [e.experiment_id for e in client.search_experiments()]
    runs, ids = [], []
    for parent in parents:
        run_id = parent_run_id(parent)
        try:
            client.get_run(run_id)
        except MlflowException:
            raise ReportError(f"no MLflow run {run_id!r} at {client.tracking_uri}") from None
        children = _search(client, experiment_ids, f"tags.mlflow.parentRunId = '{run_id}'")
        if not children:
            raise ReportError(f"the sweep's parent run {run_id} has no child runs yet: did its jobs start?")
        runs += [_record(r) for r in children]
        ids.append(run_id)
    return runs, ids


def runs_of_experiments(client, names: Sequence[str], strict: bool = True) -> tuple[list[RunRecord], list[str]]:
    """The job runs (parents left out) of the named experiments.

    Args:
        strict: an unknown or empty experiment is an error; otherwise it is skipped with a note, and only
            finding no run at all is an error.

    Raises:
        ReportError: as above.
    """
    runs, notes = [], []
    for name in names:
        experiment = client.get_experiment_by_name(name)
        found = [] if experiment is None else [
            _record(r) for r in _search(client, [experiment.experiment_id])
            if r.data.tags.get("sweep.role") != PARENT_ROLE]
        if experiment is None:
            known = ", ".join(sorted(e.name for e in client.search_experiments())) or "none"
            problem = f"no MLflow experiment named {name!r} at {client.tracking_uri} (experiments there: {known})"
        else:
            problem = f"the MLflow experiment {name!r} has no runs"
        if not found:
            if strict:
                raise ReportError(problem)
            notes.append(problem + "; skipped.")
        runs += found
    if not runs:
        raise ReportError(f"none of the experiments {', '.join(map(repr, names))} has runs at {client.tracking_uri}")
    return runs, notes


def select_runs(client, experiments: Sequence[str] = (), parents: Sequence[str] = (), strict: bool = True,
                include_unfinished: bool = False) -> Selection:
    """The runs of the given parents and experiments, finished ones only unless ``include_unfinished``.

    Raises:
        ReportError: when nothing is left to report on.
    """
    runs, notes, parent_ids = [], [], []
    if parents:
        runs, parent_ids = runs_of_parents(client, parents)
    if experiments:
        more, notes = runs_of_experiments(client, experiments, strict=strict)
        runs += [r for r in more if r.run_id not in {x.run_id for x in runs}]
    if not parents and not experiments:
        raise ReportError("name at least one experiment or sweep parent run")
    unfinished = [r for r in runs if r.status != "FINISHED"]
    if unfinished and not include_unfinished:
        listed = ", ".join(f"{r.name} ({r.status})" for r in unfinished[:10]) + (" …" if len(unfinished) > 10 else "")
        notes.append(f"{len(unfinished)} run(s) not finished, left out: {listed}.")
        runs = [r for r in runs if r.status == "FINISHED"]
        if not runs:
            raise ReportError(f"none of the {len(unfinished)} runs has finished yet ({listed}); wait for them "
                              "or pass --include-unfinished")
    source = ", ".join([f"sweep parent run {p}" for p in parent_ids]
                       + ([f"experiment(s) {', '.join(map(repr, experiments))}"] if experiments else []))
    return Selection(runs, f"{source} at {client.tracking_uri}", parent_ids, notes)


# ---------------------------------------------------------------------------------------------- configurations
def configuration_tags(tags: Mapping[str, str]) -> dict[str, str]:
    """The tags that define a configuration: all but the seed and the bookkeeping ones."""
    return {k: v for k, v in tags.items() if k != "seed" and not k.startswith(("mlflow.", "sweep"))}


def group_runs(runs: Sequence[RunRecord], notes: list[str] | None = None) -> list[Configuration]:
    """Runs grouped by configuration, one run per seed (the latest), named after the report's rows."""
    groups: dict[tuple, dict[str, RunRecord]] = {}
    duplicates = 0
    for run in sorted(runs, key=lambda r: r.start_time):
        by_seed = groups.setdefault(tuple(sorted(configuration_tags(run.tags).items())), {})
        duplicates += run.seed in by_seed
        by_seed[run.seed] = run
    if duplicates and notes is not None:
        notes.append(f"{duplicates} earlier run(s) of an already counted seed left out (the latest run counts).")
    configs = [Configuration(dict(key), list(by_seed.values())) for key, by_seed in groups.items()]
    for config in configs:
        config.row = next((name for name, matches in ROWS if matches(config.tags)), None)
    _label(configs)
    order = [name for name, _ in ROWS]
    return sorted(configs, key=lambda c: (order.index(c.row) if c.row else len(order), c.label))


def _label(configs: list[Configuration]) -> None:
    """A row's name, plus the tags that tell apart configurations of the same name."""
    def base(c: Configuration) -> str:
        if c.row:
            return c.row
        choices = "/".join(v for k, v in sorted(c.tags.items()) if k.startswith("choice.") and k != "choice.sim")
        return f"{c.tags.get('entry_point', '?')}: {choices}"

    names: dict[str, list[Configuration]] = {}
    for c in configs:
        names.setdefault(base(c), []).append(c)
    for name, same in names.items():
        keys = sorted({k for c in same for k in c.tags})
        differing = [k for k in keys if len({c.tags.get(k) for c in same}) > 1]
        for c in same:
            extra = ", ".join(f"{k.removeprefix('choice.')}={c.tags.get(k, '–') or '–'}" for k in differing)
            c.label = f"{name} ({extra})" if extra else name


# ---------------------------------------------------------------------------------------------- tables
def _values(config: Configuration, metric: str, missing: dict[str, list[str]]) -> list[float]:
    """The runs' values of ``metric``; the runs without it are added to ``missing[metric]``."""
    missing_here = [f"{r.name} (seed {r.seed})" for r in config.runs if metric not in r.metrics]
    if missing_here:
        missing.setdefault(metric, []).extend(missing_here)
    return [r.metrics[metric] for r in config.runs if metric in r.metrics]


def _missing_note(table: str, missing: dict[str, list[str]], notes: list[str]) -> None:
    for metric, runs in missing.items():
        listed = ", ".join(runs[:8]) + (f" and {len(runs) - 8} more" if len(runs) > 8 else "")
        notes.append(f"left out of {table}: {len(runs)} run(s) without {metric}: {listed}.")


@dataclasses.dataclass
class Table2Row:
    """One configuration's average return under θ* and greedy success rate."""

    label: str
    ret: Estimate
    success: Estimate
    published: tuple[float, float] | None
    modified: bool = False


def table2(configs: Sequence[Configuration], notes: list[str]) -> list[Table2Row]:
    """Table 2 for every configuration with at least one run that logged the final evaluation."""
    rows, missing = [], {}
    for c in configs:
        ret, success = estimate(_values(c, RETURN, missing)), estimate(_values(c, SUCCESS, missing))
        if ret.n or success.n:
            rows.append(Table2Row(c.label, ret, success, PUBLISHED_TABLE2.get(c.row), c.modified))
    _missing_note("Table 2", missing, notes)
    return rows


def table3(configs: Sequence[Configuration], notes: list[str]) -> list[tuple[str, list[Estimate], Estimate]]:
    """Table 3: the learned linear coefficients (and their cosine with θ*) of configurations that have them."""
    rows, missing = [], {}
    for c in configs:
        if not any(f"final/w_{FEATURE_NAMES[0]}" in r.metrics for r in c.runs):
            continue  # not a linear reward model
        weights = [estimate(_values(c, f"final/w_{name}", missing)) for name in FEATURE_NAMES]
        rows.append((c.label, weights, estimate(_values(c, "final/cosine_theta", missing))))
    _missing_note("Table 3", missing, notes)
    return rows


# ---------------------------------------------------------------------------------------------- curves
@dataclasses.dataclass
class Curve:
    """A mean curve with its standard error and the number of runs at each point (Figure 9's: of one gap)."""

    label: str
    x: np.ndarray
    mean: np.ndarray
    se: np.ndarray
    n: np.ndarray
    gap: int | None = None


def _history(client, run_id: str, key: str) -> list[tuple[int, float]]:
    """``(step, value)`` in step order; a step logged twice (a resumed run redoing it) keeps its latest value."""
    latest = {}
    for m in sorted(client.get_metric_history(run_id, key), key=lambda m: (m.step, m.timestamp)):
        latest[m.step] = m.value
    return sorted(latest.items())


def _stack(label: str, x: np.ndarray, columns: Sequence[np.ndarray]) -> Curve:
    """Mean and SE across runs, point by point, ignoring runs without a value there (NaN)."""
    y = np.vstack(columns)
    n = np.isfinite(y).sum(0)
    total = np.where(np.isfinite(y), y, 0.0).sum(0)
    mean = np.where(n > 0, total / np.maximum(n, 1), np.nan)
    deviation = np.where(np.isfinite(y), y - mean, 0.0)
    sd = np.sqrt((deviation ** 2).sum(0) / np.maximum(n - 1, 1))
    se = np.where(n > 1, sd / np.sqrt(np.maximum(n, 1)), np.nan)
    return Curve(label, x, mean, se, n)


def round_curves(client, configs: Sequence[Configuration], metric: str = ROUND_METRIC) -> list[Curve]:
    """Figure 8: ``metric`` per RLHF round (MLflow step = round), for configurations that logged it."""
    curves = []
    for c in configs:
        histories = [dict(_history(client, r.run_id, metric)) for r in c.runs if metric in r.metrics]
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
    steps, counts = zip(*_history(client, run.run_id, TRAINING_EPISODES))
    episodes = dict(zip(steps, cumulative_episodes(counts)))
    points = [(episodes[s], v) for s, v in _history(client, run.run_id, f"{TRAINING_SUCCESS}{gap}") if s in episodes]
    if not points:
        return np.empty(0), np.empty(0)
    x, y = map(np.asarray, zip(*points))
    return x, y


def training_curves(client, config: Configuration, gaps: Iterable[int], points: int = 200) -> list[Curve]:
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


# ---------------------------------------------------------------------------------------------- figures
def _band(ax, curve: Curve, **style) -> None:
    line, = ax.plot(curve.x, curve.mean, label=f"{curve.label} (n = {int(curve.n.max())})", **style)
    ok = np.isfinite(curve.se)
    ax.fill_between(curve.x, curve.mean - curve.se, curve.mean + curve.se, where=ok, color=line.get_color(),
                    alpha=0.25, linewidth=0)


def plot_figure8(curves: Sequence[Curve], path: Path, metric: str = ROUND_METRIC) -> None:
    """Mean ``metric`` per round, one line per configuration, with a shaded ±SE band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    fig, ax = plt.subplots(figsize=(7, 4.2), constrained_layout=True)
    for curve in curves:
        _band(ax, curve, marker="o", markersize=3)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set(xlabel="round", ylabel=f"{metric} (mean over gaps)",
           title="Figure 8: average return under θ* per round (mean ± SE over seeds)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _gap_names(gaps: Sequence[int]) -> str:
    if len(gaps) == 1:
        return f"gap {gaps[0]}"
    if list(gaps) == list(range(gaps[0], gaps[-1] + 1)):
        return f"gaps {gaps[0]}–{gaps[-1]}"
    return "gaps " + ", ".join(map(str, gaps))


def plot_figure9(panels: Sequence[tuple[str, list[Curve]]], path: Path) -> None:
    """Training success per gap over episodes: a row per configuration, gaps 1–5 and 6–7 side by side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    present = {c.gap for _, curves in panels for c in curves}
    others = tuple(sorted(present.difference(*GAP_PANELS)))
    columns = [shown for shown in [tuple(g for g in gaps if g in present) for gaps in GAP_PANELS] + [others] if shown]
    fig, axes = plt.subplots(len(panels), len(columns), figsize=(max(8.0, 5.5 * len(columns)), 3.2 * len(panels)),
                             squeeze=False, sharey=True, constrained_layout=True)
    colours = plt.get_cmap("tab10")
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
    plt.close(fig)


# ---------------------------------------------------------------------------------------------- Markdown
def _published(value: float | None) -> str:
    return "–" if value is None else f"{value:.2f}"


def markdown_table2(rows: Sequence[Table2Row]) -> str:
    lines = ["| configuration | seeds | average return under θ* | report | greedy success rate | report |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        ret, success = r.published or (None, None)
        lines.append(f"| {r.label}{' †' if r.modified else ''} | {max(r.ret.n, r.success.n)} | {r.ret} "
                     f"| {_published(ret)} | {r.success} | {_published(success)} |")
    if any(r.modified for r in rows):
        lines.append("\n† not the report's settings: overrides or another preset (see Configurations).")
    return "\n".join(lines)


def markdown_table3(rows: Sequence[tuple[str, list[Estimate], Estimate]], labels_to_rows: Mapping[str, str]) -> str:
    theta = np.asarray(THETA_STAR)
    lines = ["| | seeds | " + " | ".join(FEATURE_NAMES) + " | cos(w, θ*) |",
             "|---|---|" + "---|" * (len(FEATURE_NAMES) + 1),
             "| θ* − mean | | " + " | ".join(f"{v:.2f}" for v in theta - theta.mean()) + " | |"]
    for label, weights, cosine in rows:
        lines.append(f"| {label} | {max(w.n for w in weights)} | " + " | ".join(map(str, weights)) + f" | {cosine} |")
        published = PUBLISHED_TABLE3.get(labels_to_rows.get(label))
        if published:
            lines.append(f"| *report: {labels_to_rows[label]}* | 1 | " + " | ".join(f"*{v:.2f}*" for v in published)
                         + " | |")
    return "\n".join(lines)


def markdown_configurations(configs: Sequence[Configuration]) -> str:
    lines = []
    for c in configs:
        tags = ", ".join(f"{k.removeprefix('choice.')}={v}" for k, v in sorted(c.tags.items()) if v)
        lines.append(f"- **{c.label}**: seeds {', '.join(c.seeds)}; {tags}")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------- the report
@dataclasses.dataclass
class Report:
    """What :func:`write_report` made: the tables' rows, the curves and the files."""

    configurations: list[Configuration]
    table2: list[Table2Row]
    table3: list
    figure8: list[Curve]
    figure9: list[tuple[str, list[Curve]]]
    files: list[Path]
    notes: list[str]


def write_report(client, selection: Selection, out_dir: Path, round_metric: str = ROUND_METRIC) -> Report:
    """Tables 2 and 3 and Figures 8 and 9 as ``report.md`` and PNGs in ``out_dir``, and as artifacts
    (``report/``) of every sweep parent run in the selection.

    Raises:
        ReportError: when no run has any of the metrics the report is made of.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    notes = list(selection.notes)
    configs = group_runs(selection.runs, notes)
    t2, t3 = table2(configs, notes), table3(configs, notes)
    f8 = round_curves(client, configs, round_metric)
    gaps = sorted({int(k[len(TRAINING_SUCCESS):]) for r in selection.runs for k in r.metrics
                   if k.startswith(TRAINING_SUCCESS)})
    f9 = [(c.label, curves) for c in configs if (curves := training_curves(client, c, gaps))]
    if not (t2 or t3 or f8 or f9):
        raise ReportError(f"none of the {len(selection.runs)} runs logged {RETURN}, {SUCCESS}, final/w_*, "
                          f"{round_metric} or {TRAINING_SUCCESS}<gap>: are these runs of launch/train.py or "
                          "launch/rlhf.py, and did they get to their final evaluation?")
    sections = [
        "# Seed replication: the report's Table 2, Table 3, Figures 8 and 9",
        f"Runs: {len(selection.runs)} from {selection.source}; written "
        f"{datetime.datetime.now().strftime('%Y-%m-%d %H:%M')}. Mean ± standard error over seeds (sample standard "
        "deviation / √n; – for a single seed); the report's columns are its single runs (rlhf.md §7).",
        "## Table 2: average return under θ* and greedy success rate (final evaluation, mean over gaps)",
        markdown_table2(t2) if t2 else f"No run logged {RETURN} or {SUCCESS}.",
        "## Table 3: learned linear coefficients",
        markdown_table3(t3, {c.label: c.row for c in configs}) if t3 else "No run logged final/w_* (no linear reward).",
    ]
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
