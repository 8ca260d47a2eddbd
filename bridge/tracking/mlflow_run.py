"""An MLflow run that a killed job continues, and that logs metrics in batches.

MLflow's per-call ``log_metric`` costs 4–13 ms on sqlite (docs/contributing.md#mlflow-traps), so metrics are buffered and written
with ``log_batch``, rounded to 10 significant digits (a mean return reads 5.8, not 5.799999999999996).
The run id is kept in the job's output folder: rerunning the same command continues the same MLflow run. The
client API is used throughout, never the fluent "active run", so that processes reused by a launcher (joblib)
cannot leak a run from one job into the next.

Besides metrics, a run has a description (``mlflow.note.content``), tables that the UI shows as tables
(:meth:`MlflowRun.log_table`), datasets among its inputs (:meth:`MlflowRun.log_dataset`) and, for training
jobs, system metrics (CPU, memory, disk, network; MLflow's monitor, which needs ``psutil``).
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import tempfile
import time
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping

if TYPE_CHECKING:
    import pandas

log = logging.getLogger(__name__)

RUN_ID_FILE = "mlflow_run_id"
SIGNIFICANT_DIGITS = 6
# MLflow's experiment-level setting of what kind of work an experiment holds ("custom_model_development":
# training runs, "genai_development": traces). MLflow 3.18's own UI lets its sidebar switch (GenAI | Model
# training) decide which page an experiment opens on, so the README says where to click as well.
EXPERIMENT_KIND_TAG, EXPERIMENT_KIND = "mlflow.experimentKind", "custom_model_development"
NOTE_TAG = "mlflow.note.content"  # the run's description in the UI (markdown)
LOGGED_ARTIFACTS_TAG = "mlflow.loggedArtifacts"  # which artifacts the UI shows as tables
ENDINGS = {"FAILED": "failed", "KILLED": "was stopped"}


def meaningful(value: float) -> float:
    """``value`` rounded to :data:`SIGNIFICANT_DIGITS` significant digits (what a float computed as a mean or a
    ratio means: 0.000214, not 0.0002139999999); a whole number (a count of frames, of episodes) stays whole."""
    value = float(value)
    if not math.isfinite(value) or value == 0 or value.is_integer():
        return value
    return float(f"{value:.{SIGNIFICANT_DIGITS}g}")


def default_tracking_uri(outputs: Path) -> str:
    """``$MLFLOW_TRACKING_URI`` if set, else a sqlite file ``outputs/mlflow.db``."""
    uri = os.environ.get("MLFLOW_TRACKING_URI")
    if uri:
        return uri
    outputs.mkdir(parents=True, exist_ok=True)
    return f"sqlite:///{(outputs / 'mlflow.db').resolve()}"


def resolve_tracking_uri(configured: str | None, outputs: Path = Path("outputs")) -> str:
    """The configured ``mlflow.tracking_uri``, else :func:`default_tracking_uri` (jobs and sweeps agree)."""
    return configured or default_tracking_uri(Path(outputs).resolve())


def sqlite_path(tracking_uri: str) -> Path | None:
    """The database file of a ``sqlite:///`` store, or ``None`` for any other store."""
    prefix = "sqlite:///"
    return Path(tracking_uri[len(prefix):]) if tracking_uri.startswith(prefix) else None


@contextlib.contextmanager
def store_lock(tracking_uri: str):
    """Hold an exclusive lock on ``<database>.lock`` beside a sqlite store (a no-op for a server).

    MLflow creates and migrates a sqlite database's tables when a client first opens it, and looks an experiment
    up before creating it; two jobs that do either at once fail (``table already exists``, ``duplicate column``,
    ``experiment already exists``). Opening the store and finding the experiment under this lock makes them take
    turns.
    """
    database = sqlite_path(tracking_uri)
    if database is None:
        yield
        return
    import fcntl

    database.parent.mkdir(parents=True, exist_ok=True)
    with open(database.with_name(database.name + ".lock"), "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def flatten_config(config: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """``{"a": {"b": 1}}`` → ``{"a.b": "1"}``: a resolved config as MLflow parameters."""
    flat = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten_config(value, prefix=f"{name}."))
        else:
            flat[name] = str(value)
    return flat


class MlflowRun:
    """One job's MLflow run.

    Args:
        experiment: experiment name (created if missing, artifacts beside the database when it is sqlite).
        run_dir: the job's output folder; holds the run id so that a rerun continues the run.
        tracking_uri: where MLflow stores runs (see :func:`default_tracking_uri`).
        run_name: display name of a new run.
        tags: tags to set (config group choices, seed, ...).
        parent_run_id: make this run a child of that run (sweeps).
        flush_every: seconds between metric writes.
        system_metrics: log CPU, memory, disk and network use (``system/*``, every 10 s unless
            ``$MLFLOW_SYSTEM_METRICS_SAMPLING_INTERVAL`` says otherwise) until :meth:`finish`; needs ``psutil``.

    Attributes:
        summary: what the run is (set by :func:`bridge.experiment.make_tracker`); :meth:`describe` puts its
            result after it, and a run that ends otherwise says so after it.
        latest: the last value logged of every metric, by name (what a description quotes).
    """

    def __init__(
        self,
        experiment: str,
        run_dir: Path,
        tracking_uri: str,
        run_name: str | None = None,
        tags: Mapping[str, str] | None = None,
        parent_run_id: str | None = None,
        flush_every: float = 10.0,
        system_metrics: bool = False,
    ):
        from mlflow.tracking import MlflowClient

        self.tracking_uri = tracking_uri
        self.run_dir, self.flush_every = Path(run_dir), flush_every
        self.summary: str | None = None
        self.latest: dict[str, float] = {}
        self._described = False
        with store_lock(tracking_uri):  # jobs started together on a new database would race to create its tables
            self.client = MlflowClient(tracking_uri=tracking_uri)
            self.experiment_id = self._experiment(experiment, tracking_uri)
        id_file = self.run_dir / RUN_ID_FILE
        self.resumed = id_file.exists()
        self.previous_status: str | None = None  # a continued run's status before this process opened it
        if self.resumed:
            self.run_id = id_file.read_text().strip()
            previous = self.client.get_run(self.run_id)
            self.previous_status = previous.info.status
            self.client.update_run(self.run_id, status="RUNNING")
            if "error" in previous.data.tags:  # what stopped it before: not what the continued run is
                self.client.delete_tag(self.run_id, "error")
            log.info("continuing MLflow run %s", self.run_id)
        else:
            all_tags = dict(tags or {})
            if parent_run_id:
                all_tags["mlflow.parentRunId"] = parent_run_id
            self.run_id = self.client.create_run(self.experiment_id, run_name=run_name, tags=all_tags).info.run_id
            self.run_dir.mkdir(parents=True, exist_ok=True)
            id_file.write_text(self.run_id)
        if tags:
            self.set_tags(tags)
        self._pending: list = []
        self._last_flush = time.monotonic()
        self._monitor = _system_metrics_monitor(self.run_id, tracking_uri, self.resumed) if system_metrics else None

    def _experiment(self, name: str, tracking_uri: str) -> str:
        found = self.client.get_experiment_by_name(name)
        if found is not None:
            if found.tags.get(EXPERIMENT_KIND_TAG) is None:  # made before the kind was set
                self.client.set_experiment_tag(found.experiment_id, EXPERIMENT_KIND_TAG, EXPERIMENT_KIND)
            return found.experiment_id
        location, database = None, sqlite_path(tracking_uri)
        if database is not None:
            location = (database.parent / "mlartifacts" / name).resolve().as_uri()
        return self.client.create_experiment(name, artifact_location=location,
                                             tags={EXPERIMENT_KIND_TAG: EXPERIMENT_KIND})

    @property
    def ui_path(self) -> str:
        """The run's page in ``mlflow ui`` (after its address), on the UI's "Model training" side."""
        return f"#/experiments/{self.experiment_id}/runs/{self.run_id}?workflowType=machine_learning"

    @property
    def url_hint(self) -> str:
        """Where to look: the experiment and run ids, and the run's page in ``mlflow ui``."""
        return f"experiment {self.experiment_id}, run {self.run_id} (mlflow ui: http://127.0.0.1:5000/{self.ui_path})"

    def log_params(self, params: Mapping[str, Any]) -> None:
        """Log parameters once (a resumed run already has them)."""
        from mlflow.entities import Param

        existing = self.client.get_run(self.run_id).data.params
        new = [Param(k, str(v)[:6000]) for k, v in params.items() if k not in existing]
        for i in range(0, len(new), 100):
            self.client.log_batch(self.run_id, params=new[i : i + 100])

    def set_tags(self, tags: Mapping[str, Any]) -> None:
        """Set tags (overwriting)."""
        from mlflow.entities import RunTag

        self.client.log_batch(self.run_id, tags=[RunTag(k, str(v)) for k, v in tags.items()])

    def log_metrics(self, metrics: Mapping[str, float], step: int) -> None:
        """Buffer metrics (rounded by :func:`meaningful`); they are written every ``flush_every`` seconds and at
        :meth:`flush`."""
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        rounded = {k: meaningful(v) for k, v in metrics.items()}
        self._pending += [Metric(k, v, now, int(step)) for k, v in rounded.items()]
        self.latest.update(rounded)
        if time.monotonic() - self._last_flush >= self.flush_every:
            self.flush()

    def flush(self) -> None:
        """Write the buffered metrics."""
        for i in range(0, len(self._pending), 1000):
            self.client.log_batch(self.run_id, metrics=self._pending[i : i + 1000])
        self._pending = []
        self._last_flush = time.monotonic()

    def log_artifact(self, path: Path, artifact_path: str | None = None) -> None:
        """Copy a file or folder into the run's artifacts."""
        path = Path(path)
        if path.is_dir():
            self.client.log_artifacts(self.run_id, str(path), artifact_path)
        else:
            self.client.log_artifact(self.run_id, str(path), artifact_path)

    def log_table(self, frame: "pandas.DataFrame", artifact_file: str) -> None:
        """Write ``frame`` as the table artifact ``artifact_file`` (``.json``), which the UI shows as a table.

        The format and the tag are those of MLflow's ``log_table``, which appends to a table logged before
        under the same name; this replaces it, so that a table refreshed every round (or by a resumed run)
        holds each row once. A cell ``{"type": "image", "filepath": <artifact>, "compressed_filepath":
        <artifact>}`` shows that picture of the run's artifacts.
        """
        folder, name = os.path.split(artifact_file)
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / name
            frame.to_json(path, orient="split", index=False, date_format="iso")
            self.client.log_artifact(self.run_id, str(path), folder or None)
        tables = json.loads(self.client.get_run(self.run_id).data.tags.get(LOGGED_ARTIFACTS_TAG, "[]"))
        entry = {"path": artifact_file, "type": "table"}
        if entry not in tables:
            self.set_tags({LOGGED_ARTIFACTS_TAG: json.dumps(tables + [entry])})

    def log_dataset(self, frame: "pandas.DataFrame", name: str, source: str, context: str = "training",
                    targets: str | None = None) -> None:
        """Record ``frame`` among the run's input datasets (its schema, size and digest; the rows stay where
        ``source`` says, e.g. an artifact)."""
        import mlflow.data
        from mlflow.entities import DatasetInput, InputTag
        from mlflow.utils.mlflow_tags import MLFLOW_DATASET_CONTEXT

        with warnings.catch_warnings():
            # Neither applies: a hint about model schemas with integer columns, and MLflow finding its own local
            # artifact source registered twice.
            warnings.filterwarnings("ignore", message="Hint: Inferred schema contains integer")
            warnings.filterwarnings("ignore", message="The specified dataset source can be interpreted")
            entity = mlflow.data.from_pandas(frame, source=source, name=name, targets=targets)._to_mlflow_entity()
        self.client.log_inputs(self.run_id, datasets=[DatasetInput(entity, tags=[InputTag(MLFLOW_DATASET_CONTEXT,
                                                                                          context)])])

    def describe(self, result: str | None = None) -> None:
        """Set the run's description: ``result`` (what the run found) first if given, then :attr:`summary` (what
        the run is), so that the UI shows the result above its "Show more"."""
        if self.summary is None:
            return
        self.set_tags({NOTE_TAG: " ".join(filter(None, (result, self.summary)))})
        self._described = result is not None

    @contextlib.contextmanager
    def marking_failures(self):
        """Within it, an exception closes the run as FAILED (KILLED for Ctrl-C), with the error in its description
        and as the tag ``error``, and goes on; success leaves it open."""
        try:
            yield self
        except KeyboardInterrupt:
            self.finish("KILLED", error="stopped by Ctrl-C (KeyboardInterrupt)")
            raise
        except BaseException as exception:
            message = str(exception).strip().splitlines()
            self.finish("FAILED", error=f"{type(exception).__name__}: {message[0] if message else ''}"[:500])
            raise

    def finish(self, status: str = "FINISHED", error: str | None = None) -> None:
        """Stop the system metrics, flush and close the run (``"FINISHED"``, ``"FAILED"`` or ``"KILLED"``).

        A run that fails or is stopped says so first in its description (with ``error``, what stopped it), then
        what it is and what it had found.
        """
        if self._monitor is not None:
            self._monitor.finish()
            self._monitor = None
        self.flush()
        if status in ENDINGS:
            when = "after" if self._described else "before"
            ending = f"The run {ENDINGS[status]} {when} its final evaluation" + (f": {error}." if error else ".")
            self.set_tags({NOTE_TAG: " ".join(filter(None, (ending, self._note()))), **({"error": error} if error
                                                                                      else {})})
        self.client.set_terminated(self.run_id, status=status)

    def _note(self) -> str | None:
        """The description as it stands (:meth:`describe`'s), without an earlier ending's sentence."""
        return self.client.get_run(self.run_id).data.tags.get(NOTE_TAG) if self._described else self.summary

def _system_metrics_monitor(run_id: str, tracking_uri: str, resumed: bool):
    """MLflow's system metrics monitor on ``run_id``, started; ``None`` (with a warning) without ``psutil``."""
    try:
        from mlflow.system_metrics.system_metrics_monitor import SystemMetricsMonitor
    except ImportError as error:  # psutil
        log.warning("no system metrics for this run (%s): pip install psutil", error)
        return None
    class RoundedMonitor(SystemMetricsMonitor):
        """Rounds as :meth:`MlflowRun.log_metrics` does (network use reads 0.0015, not 0.0014999999999645297)."""

        def publish_metrics(self, metrics):
            super().publish_metrics({k: meaningful(v) for k, v in metrics.items()})

    # Its start, stop and "no GPU" lines are INFO on MLflow's own handler: quiet, since every job has them.
    logging.getLogger("mlflow.system_metrics").setLevel(logging.WARNING)
    monitor = RoundedMonitor(run_id, resume_logging=resumed, tracking_uri=tracking_uri)
    monitor.start()
    return monitor
