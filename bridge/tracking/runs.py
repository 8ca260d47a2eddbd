"""Finished MLflow runs read back for reports: from experiments or from the parent runs of sweeps.

Runs come from MLflow experiments or from the parent runs of sweeps (``bridge.tracking.sweep``). Runs that
differ only in their seed form one *configuration*: their tags less the seed and the bookkeeping tags
(``mlflow.*``, ``sweep*``, ``preempted``) and the machine's (``machine.*``). Where a seed was run more than
once (a repeated sweep), its latest run counts.

Everything reads MLflow through the client API; a :class:`ReportError` carries every message meant for the
user (an empty experiment, an unknown run, runs missing a metric a report needs).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Mapping, Sequence
from urllib.parse import urlsplit, urlunsplit

from bridge.tracking.describe import MACHINE_TAGS
from bridge.tracking.mlflow_run import sqlite_path
from bridge.tracking.sweep import PARENT_ROLE


class ReportError(Exception):
    """Input a report cannot work from; the message says what is wrong and what to do."""


@dataclasses.dataclass(frozen=True)
class RunRecord:
    """What a report needs of one MLflow run."""

    run_id: str
    name: str
    status: str
    start_time: int
    tags: Mapping[str, str]
    metrics: Mapping[str, float]
    end_time: int = 0  # milliseconds, as start_time; 0 while the run has not ended

    @property
    def seed(self) -> str:
        return self.tags.get("seed", "?")


@dataclasses.dataclass
class Configuration:
    """Runs that differ only in their seed (one per seed)."""

    tags: dict[str, str]
    runs: list[RunRecord]

    @property
    def seeds(self) -> list[str]:
        return sorted((r.seed for r in self.runs), key=lambda s: (len(s), s))


@dataclasses.dataclass
class Selection:
    """The runs a report is made of, where they came from, and what was left out on the way (for the notes)."""

    runs: list[RunRecord]
    source: str
    tracking_uri: str
    parents: list[str] = dataclasses.field(default_factory=list)
    notes: list[str] = dataclasses.field(default_factory=list)


def add_selection_arguments(parser, default_experiments: Sequence[str]) -> None:
    """The command-line options of a tool that reads runs: ``--experiment`` and ``--parent`` (both repeatable,
    for :func:`select_runs`) and ``--tracking-uri`` (for ``resolve_tracking_uri``)."""
    parser.add_argument("--experiment", action="append", default=[], metavar="NAME",
                        help=f"an MLflow experiment (repeatable; default: {', '.join(default_experiments)})")
    parser.add_argument("--parent", action="append", default=[], metavar="SWEEP_DIR_OR_RUN_ID",
                        help="a sweep's parent run: its sweep folder or run id (repeatable)")
    parser.add_argument("--tracking-uri", default=None,
                        help="MLflow store (default: $MLFLOW_TRACKING_URI, else sqlite:///outputs/mlflow.db)")


def open_client(tracking_uri: str):
    """An MLflow client; a sqlite URI must name an existing database (reading never creates one).

    Raises:
        ReportError: for a sqlite file that does not exist.
    """
    from mlflow.tracking import MlflowClient

    database = sqlite_path(tracking_uri)
    if database is not None and not database.exists():
        raise ReportError(f"no MLflow database at {database}: run an experiment first, "
                          "or point --tracking-uri (or $MLFLOW_TRACKING_URI) at the store the runs went to")
    return MlflowClient(tracking_uri=tracking_uri)


def publishable_uri(tracking_uri: str, root: Path) -> str:
    """``tracking_uri`` as a published document may show it, without the details of the machine it was read on.

    A local store's path becomes relative to ``root`` (``sqlite:///outputs/mlflow.db``, valid from there); a
    path outside ``root`` keeps only its file name (``sqlite:///…/mlflow.db``); a server's address loses any
    user name and password.
    """
    if tracking_uri.startswith("sqlite:///"):
        return "sqlite:///" + _relative_path(tracking_uri[len("sqlite:///"):], root)
    parts = urlsplit(tracking_uri)
    if parts.scheme in ("", "file"):
        return _relative_path(parts.path, root)  # MLflow takes a plain path for a file store
    return urlunsplit(parts._replace(netloc=parts.netloc.rpartition("@")[2]))


def _relative_path(path: str, root: Path) -> str:
    if not Path(path).is_absolute():
        return path  # already relative to where the report was made
    try:
        return Path(path).resolve().relative_to(Path(root).resolve()).as_posix()
    except ValueError:
        return f"…/{Path(path).name}"


def _record(run) -> RunRecord:
    return RunRecord(run.info.run_id, run.info.run_name or run.info.run_id, run.info.status, run.info.start_time or 0,
                     dict(run.data.tags), dict(run.data.metrics), run.info.end_time or 0)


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
    """The job runs (parents left out) of the named experiments, and notes on the experiments skipped.

    Args:
        client: the MLflow client to read with.
        names: the experiments' names.
        strict: an unknown or empty experiment is an error; otherwise it is skipped with a note, and only
            finding no run at all is an error.

    Raises:
        ReportError: as above.
    """
    runs, notes = [], []
    store = f" at {client.tracking_uri}" if strict else ""  # a note goes into a report, which names the store
    for name in names:
        experiment = client.get_experiment_by_name(name)
        found = [] if experiment is None else [
            _record(r) for r in _search(client, [experiment.experiment_id])
            if r.data.tags.get("sweep.role") != PARENT_ROLE]
        if experiment is None:
            known = ", ".join(sorted(e.name for e in client.search_experiments())) or "none"
            problem = f"no MLflow experiment named {name!r}{store} (experiments there: {known})"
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
    return Selection(runs, source, client.tracking_uri, parent_ids, notes)


def configuration_tags(tags: Mapping[str, str]) -> dict[str, str]:
    """The tags that define a configuration: all but the seed, the bookkeeping ones (a requeued job's ``preempted``,
    what stopped a run before it was continued, ``error``) and the machine's."""
    return {k: v for k, v in tags.items()
            if k not in ("seed", "preempted", "error") and not k.startswith(("mlflow.", "sweep", MACHINE_TAGS))}


def group_by_configuration(runs: Sequence[RunRecord], notes: list[str] | None = None) -> list[Configuration]:
    """Runs grouped by configuration, one run per seed (the latest), in the order they first appear.

    Args:
        runs: the runs to group.
        notes: where to say how many earlier runs of a seed were left out, if given.
    """
    groups: dict[tuple, dict[str, RunRecord]] = {}
    duplicates = 0
    for run in sorted(runs, key=lambda r: r.start_time):
        by_seed = groups.setdefault(tuple(sorted(configuration_tags(run.tags).items())), {})
        duplicates += run.seed in by_seed
        by_seed[run.seed] = run
    if duplicates and notes is not None:
        notes.append(f"{duplicates} earlier run(s) of an already counted seed left out (the latest run counts).")
    return [Configuration(dict(key), list(by_seed.values())) for key, by_seed in groups.items()]


def metric_history(client, run_id: str, key: str) -> list[tuple[int, float]]:
    """``(step, value)`` in step order; a step logged twice (a resumed run redoing it) keeps its latest value."""
    latest = {}
    for m in sorted(client.get_metric_history(run_id, key), key=lambda m: (m.step, m.timestamp)):
        latest[m.step] = m.value
    return sorted(latest.items())


# What two runs of the same computation may log differently: how long things took, and the machine's load.
TIMING_METRICS = ("time/", "system/", "train/frames_per_second")


@dataclasses.dataclass(frozen=True)
class RunComparison:
    """Two runs' logged metrics side by side (:func:`compare_runs`).

    Attributes:
        values: ``(key, step)`` values logged by either run (timings aside).
        differing: how many of them differ, or were logged by one run only.
        first: the first ``(step, key, value of the first run, of the second)`` of those, in step order (a value
            that one run did not log is ``None``); ``None`` when every value is the same, bit for bit.
    """

    values: int
    differing: int
    first: tuple[int, str, float | None, float | None] | None

    @property
    def same(self) -> bool:
        return self.first is None

    def sentence(self) -> str:
        if self.same:
            return f"the same run bit for bit ({self.values} metric values alike, timings aside)"
        step, key, a, b = self.first
        return (f"the runs part at step {step}, {key}: {a!r} against {b!r} "
                f"({self.differing} of {self.values} metric values differ, timings aside)")


def compare_runs(client_a, run_a: str, client_b, run_b: str,
                 ignore: Sequence[str] = TIMING_METRICS) -> RunComparison:
    """Whether two runs computed the same: every metric each logged (a step's latest value, as
    :func:`metric_history`), but those whose key starts with one of ``ignore``, compared value for value."""
    ignore = tuple(ignore)

    def values(client, run_id):
        keys = [k for k in client.get_run(run_id).data.metrics if not k.startswith(ignore)]
        return {(key, step): value for key in keys for step, value in metric_history(client, run_id, key)}

    a, b = values(client_a, run_a), values(client_b, run_b)
    logged = a.keys() | b.keys()
    differ = sorted((k for k in logged if a.get(k) != b.get(k)), key=lambda k: (k[1], k[0]))
    first = None if not differ else (differ[0][1], differ[0][0], a.get(differ[0]), b.get(differ[0]))
    return RunComparison(len(logged), len(differ), first)
