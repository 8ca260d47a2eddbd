"""One MLflow parent run per Hydra sweep, with every job's run as its child.

The callback (``hydra.callbacks``, see ``conf/hydra/callbacks/mlflow_sweep.yaml``) runs in the process that
launches the sweep:

- ``on_multirun_start`` creates the parent run and writes its id into the sweep folder
  (``<hydra.sweep.dir>/mlflow_run_id``). A file rather than an environment variable because it reaches
  every launcher alike (joblib's worker processes, submitit's local subprocesses, Slurm jobs on other nodes
  of a shared file system) and a rerun of the same sweep folder continues the same parent.
- each job's :func:`bridge.experiment.make_tracker` reads it back with :func:`sweep_parent_run_id` and
  starts its run with ``parent_run_id=`` and :func:`sweep_tags`.
- ``on_job_start`` resets what a reused worker process carries over from its previous job (joblib reuses
  them): the global seeds, torch's thread count and any fluent MLflow run.
- ``on_multirun_end`` marks the parent FINISHED. Hydra skips it when a job fails (the sweeper re-raises the
  job's exception first), so an ``atexit`` hook marks the parent FAILED instead of leaving it RUNNING.

Hydra turns an exception raised in a callback into a warning and carries on: the tests call these methods
directly (``tests/test_sweep.py``).
"""

from __future__ import annotations

import atexit
import logging
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from bridge.tracking.mlflow_run import RUN_ID_FILE, MlflowRun, resolve_tracking_uri

log = logging.getLogger(__name__)

PARENT_ROLE, JOB_ROLE = "parent", "job"


def sweep_parent_run_id() -> str | None:
    """The parent run id of the current Hydra job's sweep (``None`` outside a sweep or without the callback)."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    if not HydraConfig.initialized():
        return None
    hydra_cfg = HydraConfig.get()
    if hydra_cfg.mode != RunMode.MULTIRUN:
        return None
    id_file = Path(hydra_cfg.sweep.dir) / RUN_ID_FILE
    return id_file.read_text().strip() if id_file.exists() else None


def sweep_tags(parent_run_id: str | None) -> dict[str, str]:
    """Tags that tie a job's run to its sweep (none outside a sweep)."""
    if not parent_run_id:
        return {}
    return {"sweep": parent_run_id, "sweep.role": JOB_ROLE}


class MlflowSweepCallback(Callback):
    """Creates, and at the end terminates, the parent MLflow run of a Hydra multirun.

    The parent lives in the sweep's ``mlflow.experiment`` at its ``mlflow.tracking_uri`` (the same lookup as
    the jobs'), is named after the entry point, the ``experiment`` preset and the sweep folder, and is tagged
    with the sweep's overrides and ``sweep.role=parent`` (so that reports can leave it out).

    Attributes:
        run_id: the parent's run id once ``on_multirun_start`` has run. Only plain values are kept, because
            launchers pickle the callbacks into their worker processes.
    """

    def __init__(self) -> None:
        self.run_id: str | None = None
        self.tracking_uri: str | None = None
        self._open = False

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        """Create (or, for a rerun of the same sweep folder, continue) the parent run."""
        sweep_dir = Path(config.hydra.sweep.dir).resolve()
        self.tracking_uri = resolve_tracking_uri(config.mlflow.tracking_uri)
        choices = OmegaConf.to_container(config.hydra.runtime.choices)
        preset = choices.get("experiment")
        entry_point = config.hydra.job.name
        name = f"sweep {entry_point}{'/' + preset if preset else ''} {sweep_dir.name}"
        tags = {"sweep.role": PARENT_ROLE, "sweep.dir": str(sweep_dir), "entry_point": entry_point,
                "sweep.overrides": " ".join(config.hydra.overrides.task),
                **{f"choice.{k}": str(v) for k, v in choices.items() if not k.startswith("hydra")}}
        parent = MlflowRun(config.mlflow.experiment, sweep_dir, self.tracking_uri, run_name=name, tags=tags)
        self.run_id = parent.run_id
        parent.set_tags({"sweep": self.run_id})
        if not self._open:
            atexit.register(self._fail_if_open)
        self._open = True
        log.info("MLflow parent run %s for the sweep in %s", self.run_id, sweep_dir)

    def on_job_start(self, config: DictConfig, **kwargs: Any) -> None:
        """Reset the global state a reused worker process keeps from its previous job."""
        import random

        import numpy as np

        seed = config.get("seed")
        if seed is not None:
            random.seed(seed)
            np.random.seed(seed)
            try:
                import torch

                torch.manual_seed(seed)
                if config.get("threads"):
                    torch.set_num_threads(int(config.threads))
            except ImportError:  # a job without torch has no torch state to reset
                pass
        import mlflow

        while mlflow.active_run() is not None:  # our runs use the client API; a stray fluent run must not leak
            mlflow.end_run()

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        """Mark the parent run FINISHED (every job returned)."""
        self.finish("FINISHED")

    def finish(self, status: str) -> None:
        """Terminate the parent run with ``status`` (once)."""
        if not self._open or self.run_id is None:
            return
        from mlflow.tracking import MlflowClient

        MlflowClient(tracking_uri=self.tracking_uri).set_terminated(self.run_id, status=status)
        self._open = False

    def _fail_if_open(self) -> None:
        try:
            self.finish("FAILED")
        except Exception as error:  # at interpreter exit there is no one left to raise to
            log.warning("could not mark the sweep's parent run %s FAILED: %s", self.run_id, error)

    def __getstate__(self) -> dict:
        # Workers get the ids but never terminate the parent: only the launching process does.
        return {**self.__dict__, "_open": False}
