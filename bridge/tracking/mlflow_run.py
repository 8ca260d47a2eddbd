"""An MLflow run that a killed job continues, and that logs metrics in batches.

MLflow's per-call ``log_metric`` costs 4–13 ms on sqlite (docs/contributing.md#mlflow-traps), so metrics are buffered and written
with ``log_batch``. The run id is kept in the job's output folder: rerunning the same command continues the
same MLflow run. The client API is used throughout, never the fluent "active run", so that processes reused
by a launcher (joblib) cannot leak a run from one job into the next.
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
from pathlib import Path
from typing import Any, Mapping

log = logging.getLogger(__name__)

RUN_ID_FILE = "mlflow_run_id"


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
    ):
        from mlflow.tracking import MlflowClient

        self.client = MlflowClient(tracking_uri=tracking_uri)
        self.run_dir, self.flush_every = Path(run_dir), flush_every
        self.experiment_id = self._experiment(experiment, tracking_uri)
        id_file = self.run_dir / RUN_ID_FILE
        self.resumed = id_file.exists()
        self.previous_status: str | None = None  # a continued run's status before this process opened it
        if self.resumed:
            self.run_id = id_file.read_text().strip()
            self.previous_status = self.client.get_run(self.run_id).info.status
            self.client.update_run(self.run_id, status="RUNNING")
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

    def _experiment(self, name: str, tracking_uri: str) -> str:
        found = self.client.get_experiment_by_name(name)
        if found is not None:
            return found.experiment_id
        location = None
        if tracking_uri.startswith("sqlite:///"):
            location = (Path(tracking_uri[len("sqlite:///"):]).parent / "mlartifacts" / name).resolve().as_uri()
        return self.client.create_experiment(name, artifact_location=location)

    @property
    def url_hint(self) -> str:
        """Where to look: the experiment and run ids."""
        return f"experiment {self.experiment_id}, run {self.run_id}"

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
        """Buffer metrics; they are written every ``flush_every`` seconds and at :meth:`flush`."""
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        self._pending += [Metric(k, float(v), now, int(step)) for k, v in metrics.items()]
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

    @contextlib.contextmanager
    def marking_failures(self):
        """Within it, an exception closes the run as FAILED (KILLED for Ctrl-C) and goes on; success leaves it open."""
        try:
            yield self
        except KeyboardInterrupt:
            self.finish("KILLED")
            raise
        except BaseException:
            self.finish("FAILED")
            raise

    def finish(self, status: str = "FINISHED") -> None:
        """Flush and close the run (``"FINISHED"``, ``"FAILED"`` or ``"KILLED"``)."""
        self.flush()
        self.client.set_terminated(self.run_id, status=status)
