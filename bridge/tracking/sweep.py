"""One MLflow parent run per Hydra sweep, with every job's run as its child.

The callback (``hydra.callbacks``, see ``conf/hydra/callbacks/mlflow_sweep.yaml``) runs in the process that
launches the sweep:

- ``on_multirun_start`` resolves the sweep's MLflow store once, creates the parent run there and writes both,
  with the keys the sweep varies, into the sweep folder (``mlflow_run_id``, ``sweep.json``;
  :mod:`bridge.tracking.sweep_jobs`).
  Files rather than environment variables because they reach every launcher alike (joblib's worker processes,
  submitit's local subprocesses, Slurm jobs on other nodes of a shared file system) and a rerun of the same
  sweep folder continues the same parent.
- each job's :func:`bridge.experiment.make_tracker` reads them back with :func:`sweep_parent` and starts its
  run in its parent's store with ``parent_run_id=`` and :func:`sweep_tags`: whatever a job or a library does to
  the process's environment, every job of a sweep lands beside its parent.
- ``on_job_start`` resets what a reused worker process carries over from its previous job (joblib reuses
  them): the global seeds, torch's thread count and any fluent MLflow run.
- ``on_multirun_end`` marks the parent FINISHED. Hydra skips it when a job fails (the sweeper re-raises the
  job's exception first), so an ``atexit`` hook marks the parent FAILED instead of leaving it RUNNING, or
  KILLED when the launching process was stopped (Ctrl-C, SIGTERM: SIGTERM is turned into a KeyboardInterrupt so
  that the hook runs at all).

Hydra turns an exception raised in a callback into a warning and carries on: the tests call these methods
directly (``tests/test_sweep.py``). The Slurm launcher is :mod:`bridge.cluster.slurm`; the callback registers it
with Hydra, since Hydra creates the callbacks before the launcher.
"""

from __future__ import annotations

import atexit
import logging
import signal
import threading
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from bridge.cluster.slurm import register_slurm_launcher
from bridge.tracking.mlflow_run import MlflowRun, resolve_tracking_uri
from bridge.tracking.sweep_jobs import register_resolvers, swept_keys, write_sweep_file

log = logging.getLogger(__name__)

PARENT_ROLE, JOB_ROLE = "parent", "job"
register_resolvers()  # the sweep folders' ${sweep_job_key:...}, in every process that unpickles this module's classes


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
        register_slurm_launcher()  # Hydra creates the callbacks before the launcher
        self.run_id: str | None = None
        self.tracking_uri: str | None = None
        self._summary: dict = {}  # what on_multirun_end summarises (plain values: the callback is pickled)
        self._open = False
        self._stopped_by: str | None = None  # the signal that stopped the launching process
        self._previous_handlers: dict = {}

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        """Create (or, for a rerun of the same sweep folder, continue) the parent run."""
        sweep_dir = Path(config.hydra.sweep.dir).resolve()
        self.tracking_uri = resolve_tracking_uri(config.mlflow.tracking_uri)
        choices = OmegaConf.to_container(config.hydra.runtime.choices)
        preset = choices.get("experiment")
        entry_point = config.hydra.job.name
        swept = swept_keys(config.hydra.overrides.task, config.hydra.sweeper.get("params"))
        over = f" over {', '.join(swept)}" if swept else ""
        name = f"sweep {entry_point}{'/' + preset if preset else ''}{over} {sweep_dir.name}"
        tags = {"sweep.role": PARENT_ROLE, "sweep.dir": str(sweep_dir), "entry_point": entry_point,
                "sweep.overrides": " ".join(config.hydra.overrides.task), "sweep.swept": " ".join(swept),
                # A group selected into another package ("eval@final_eval.report") is tagged by that package, as
                # the jobs' own tags are (MLflow refuses "@" in a tag name).
                **{f"choice.{k.split('@', 1)[-1]}": str(v) for k, v in choices.items() if not k.startswith("hydra")}}
        parent = MlflowRun(config.mlflow.experiment, sweep_dir, self.tracking_uri, run_name=name, tags=tags)
        write_sweep_file(sweep_dir, self.tracking_uri, swept)
        self._summary = {"experiment": config.mlflow.experiment, "sweep_dir": str(sweep_dir), "swept": swept,
                         "overrides": list(config.hydra.overrides.task),
                         "title": f"Sweep of launch/{entry_point}.py {' '.join(config.hydra.overrides.task)}"}
        self.run_id = parent.run_id
        parent.set_tags({"sweep": self.run_id})
        if not self._open:
            atexit.register(self._fail_if_open)
            self._catch_stop_signals()
        self._open = True
        log.info("MLflow parent run %s for the sweep in %s", self.run_id, sweep_dir)

    def _catch_stop_signals(self) -> None:
        """Remember Ctrl-C and SIGTERM, and make SIGTERM a KeyboardInterrupt: the default SIGTERM skips atexit."""
        if threading.current_thread() is not threading.main_thread():
            return  # only the main thread may set handlers; Hydra launches from it

        def stop(signum: int, frame: Any) -> None:
            self._stopped_by = signal.Signals(signum).name
            raise KeyboardInterrupt(f"the sweep's launching process got {self._stopped_by}")

        for signum in (signal.SIGINT, signal.SIGTERM):
            self._previous_handlers[signum] = signal.signal(signum, stop)

    def on_job_start(self, config: DictConfig, **kwargs: Any) -> None:
        """Reset the global state a reused worker process keeps from its previous job."""
        import random

        import numpy as np

        seed = config.get("seed")
        if isinstance(seed, int) and not isinstance(seed, bool) and seed >= 0:  # the job refuses any other seed
            random.seed(seed)
            np.random.seed(seed)
            try:
                import torch

                torch.manual_seed(seed)
                threads = config.get("threads")
                if isinstance(threads, int) and threads >= 1:
                    torch.set_num_threads(threads)
            except ImportError:  # a job without torch has no torch state to reset
                pass
        import mlflow

        while mlflow.active_run() is not None:  # our runs use the client API; a stray fluent run must not leak
            mlflow.end_run()

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        """Summarise the jobs into the parent run (:mod:`bridge.tracking.sweep_summary`) and mark it FINISHED
        (every job returned)."""
        self.summarise()
        self.finish("FINISHED")

    def summarise(self) -> None:
        """The parent's metrics, tables and description from its children as they stand (a failure to write them
        is a warning: the jobs' own runs are complete)."""
        if not self._open or self.run_id is None or not self._summary:
            return
        from bridge.tracking.sweep_summary import summarise_sweep

        info = self._summary
        try:
            parent = MlflowRun(info["experiment"], Path(info["sweep_dir"]), self.tracking_uri)
            summarise_sweep(parent, info["swept"], info["overrides"], info["title"])
        except Exception as error:  # noqa: BLE001 (the sweep itself has succeeded)
            log.warning("could not summarise the sweep into its parent run %s: %s", self.run_id, error)

    def finish(self, status: str) -> None:
        """Terminate the parent run with ``status`` (once)."""
        if not self._open or self.run_id is None:
            return
        from mlflow.tracking import MlflowClient

        MlflowClient(tracking_uri=self.tracking_uri).set_terminated(self.run_id, status=status)
        self._open = False
        for signum, handler in self._previous_handlers.items():
            signal.signal(signum, handler)
        self._previous_handlers = {}

    def _fail_if_open(self) -> None:
        status = "KILLED" if self._stopped_by else "FAILED"
        try:
            self.finish(status)
        except Exception as error:  # at interpreter exit there is no one left to raise to
            log.warning("could not mark the sweep's parent run %s %s: %s", self.run_id, status, error)

    def __getstate__(self) -> dict:
        # Workers get the ids but never terminate the parent: only the launching process does.
        return {**self.__dict__, "_open": False, "_previous_handlers": {}}
