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
directly (``tests/test_sweep.py``).

:class:`SlurmLauncher` (``hydra/launcher=slurm``) is submitit's Slurm launcher with three changes: it refuses
a request that no node of the partition can meet before submitting (``sinfo``); while it waits it says what the
jobs wait for and gives up on reasons Slurm never gets over (``squeue``), and on a job that ended without a
result; in the job, a pre-emption signal stops the training at a safe point and requeues it
(:mod:`bridge.tracking.preemption`). Hydra knows it as ``hydra_plugins.bridge_rlhf.SlurmLauncher``
(:func:`register_slurm_launcher`).
"""

from __future__ import annotations

import atexit
import dataclasses
import logging
import re
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

from hydra.experimental.callback import Callback
from hydra_plugins.hydra_submitit_launcher.submitit_launcher import SlurmLauncher as SubmititSlurmLauncher
from omegaconf import DictConfig, OmegaConf

from bridge.tracking import preemption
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


# ---------------------------------------------------------------------------------------------- Slurm

# Pending reasons Slurm never gets over by itself (squeue's REASON): the jobs are cancelled and the sweep fails.
HOPELESS_REASONS = {
    "PartitionConfig": "the request exceeds what the partition allows a job (its CPUs, memory, nodes or time limit: "
                       "scontrol show partition)",
    "PartitionNodeLimit": "the request needs more nodes than the partition allows",
    "PartitionTimeLimit": "hydra.launcher.timeout_min exceeds the partition's time limit",
    "BadConstraints": "no node of the partition has the requested resources",
    "InvalidAccount": "hydra.launcher.account is not a valid account",
    "InvalidQOS": "hydra.launcher.qos is not a valid QOS",
}
# Reasons worth a word while waiting.
WAITING_REASONS = {
    "Resources": "every node that fits is busy",
    "Priority": "other jobs go first",
    "JobArrayTaskLimit": "hydra.launcher.array_parallelism jobs of the sweep run already",
    "BeginTime": "its start time has not come; Slurm holds a requeued job a while",
    "ReqNodeNotAvail": "the nodes that fit are down, drained or reserved",
}
ENDED_STATES = {"BOOT_FAIL", "CANCELLED", "COMPLETED", "DEADLINE", "FAILED", "NODE_FAIL", "OUT_OF_MEMORY",
                "PREEMPTED", "REVOKED", "SPECIAL_EXIT", "TIMEOUT"}


# Hydra instantiates launchers only from the ``hydra_plugins`` namespace, where plugins are packages of their
# own; this project is one package, so its launcher is registered under this name (``_target_`` in
# conf/hydra/launcher/slurm.yaml) by the sweep callback. The class keeps its module, which the jobs unpickle.
SLURM_LAUNCHER_TARGET = "hydra_plugins.bridge_rlhf.SlurmLauncher"


def register_slurm_launcher() -> None:
    """Make :class:`SlurmLauncher` known to Hydra as :data:`SLURM_LAUNCHER_TARGET`."""
    from hydra.core.plugins import Plugins

    Plugins.instance().class_name_to_class.setdefault(SLURM_LAUNCHER_TARGET, SlurmLauncher)


class SlurmRequestError(RuntimeError):
    """The sweep asks Slurm for something it cannot give (checked before submitting, or while pending)."""


@dataclasses.dataclass(frozen=True)
class SlurmNode:
    """One node of a partition as ``sinfo`` lists it (memory in MB, as Slurm counts it)."""

    name: str
    partition: str
    default: bool
    cpus: int
    memory_mb: int
    state: str


def slurm_nodes() -> list[SlurmNode]:
    """Every (node, partition) pair ``sinfo`` knows (``default``: the partition is the cluster's default)."""
    try:
        out = subprocess.run(["sinfo", "-h", "-N", "-o", "%N|%P|%c|%m|%T"], capture_output=True, text=True, timeout=60)
    except FileNotFoundError:
        raise SlurmRequestError("hydra/launcher=slurm needs Slurm's commands (sinfo, sbatch, squeue) on the PATH: "
                                "launch the sweep from a node of the cluster") from None
    if out.returncode != 0:
        raise SlurmRequestError(f"sinfo failed: {out.stderr.strip() or out.stdout.strip()}")
    nodes = []
    for line in out.stdout.splitlines():
        name, partition, cpus, memory, state = line.strip().split("|")
        nodes.append(SlurmNode(name, partition.rstrip("*"), partition.endswith("*"), int(cpus.rstrip("+")),
                               int(memory.rstrip("+")), state))
    return nodes


def check_request(params: Mapping[str, Any], nodes: Sequence[SlurmNode]) -> None:
    """Refuse a job request that no node of its partition can meet (instead of a job pending forever).

    Args:
        params: the launcher's parameters (``partition``, ``cpus_per_task``, ``tasks_per_node``, ``mem_gb``).
        nodes: what :func:`slurm_nodes` lists.

    Raises:
        SlurmRequestError: the partition does not exist, or none of its nodes has the CPUs and the memory of one
            job; the message gives the largest node and the overrides that fit it.
    """
    partition = params.get("partition")
    if partition is None:
        defaults = {n.partition for n in nodes if n.default}
        if not defaults:
            return  # no default partition: sbatch says what is missing
        partition = defaults.pop()
    members = [n for n in nodes if n.partition == partition]
    if not members:
        known = ", ".join(sorted({n.partition for n in nodes})) or "none"
        raise SlurmRequestError(f"hydra.launcher.partition={partition}: no such Slurm partition (sinfo lists: {known})")
    cpus = (params.get("cpus_per_task") or 1) * (params.get("tasks_per_node") or 1)
    memory_mb = (params.get("mem_gb") or 0) * 1024
    if any(n.cpus >= cpus and n.memory_mb >= memory_mb for n in members):
        return
    largest = max(members, key=lambda n: (n.cpus, n.memory_mb))
    asked = f"{cpus} CPU{'s' if cpus > 1 else ''}" + (f" and {params['mem_gb']} GB" if memory_mb else "")
    raise SlurmRequestError(
        f"no node of Slurm partition {partition!r} can run one job of this sweep: it asks for {asked} "
        f"(hydra.launcher.cpus_per_task × tasks_per_node, mem_gb) and the largest node, {largest.name}, has "
        f"{largest.cpus} CPUs and {largest.memory_mb / 1024:.1f} GB. Ask for what fits, e.g. "
        f"hydra.launcher.cpus_per_task={min(cpus, largest.cpus)} threads={min(cpus, largest.cpus)} "
        f"hydra.launcher.mem_gb={max(int(largest.memory_mb / 1024), 1)} (README, \"Launchers\")"
    )


def expand_job_ids(field: str) -> list[str]:
    """squeue's job id of one line as ids of array tasks: ``"7_[0-2,5%4]"`` → ``7_0, 7_1, 7_2, 7_5``."""
    match = re.fullmatch(r"(\d+)_\[([^\]%]+)(?:%\d+)?\]", field)
    if not match:
        return [field]
    ids = []
    for part in match.group(2).split(","):
        first, _, last = part.partition("-")
        ids += [f"{match.group(1)}_{i}" for i in range(int(first), int(last or first) + 1)]
    return ids


def squeue_states(job_ids: Sequence[str]) -> dict[str, tuple[str, str]] | None:
    """Job id → (state, pending reason) of the jobs (and array tasks) squeue still knows; ``None`` if it failed."""
    arrays = sorted({j.split("_")[0] for j in job_ids})
    out = subprocess.run(["squeue", "-h", "-t", "all", "-j", ",".join(arrays), "-o", "%i|%T|%r"],
                         capture_output=True, text=True, timeout=60)
    if out.returncode != 0:
        log.warning("squeue failed (%s): the jobs' states are unknown for now", out.stderr.strip())
        return None
    states = {}
    for line in out.stdout.splitlines():
        field, state, reason = line.strip().split("|", 2)
        for job_id in expand_job_ids(field):
            states[job_id] = (state, reason)
    return states


class JobWatch:
    """What :func:`wait_for` knows of a sweep's Slurm jobs between two ``squeue`` calls.

    Args:
        jobs: the sweep's submitit jobs (all cancelled when one can never start).
        result_grace_s: how long a job that ended may take to show its result file (a shared file system lags).
    """

    def __init__(self, jobs: Sequence[Any], result_grace_s: float):
        self.jobs, self.result_grace_s = jobs, result_grace_s
        self.described: dict[str, tuple[str, str]] = {}
        self.ended_since: dict[str, float] = {}

    def update(self, waiting: Sequence[Any], states: Mapping[str, tuple[str, str]] | None) -> None:
        """Log what changed for the jobs still ``waiting`` for their result; raise if one never will have it."""
        from submitit.core.utils import UncompletedJobError

        for job in waiting if states is not None else ():  # squeue failed: nothing new is known
            state, reason = states.get(job.job_id, ("gone from squeue", ""))
            if state == "PENDING" and reason in HOPELESS_REASONS:
                for other in self.jobs:
                    other.cancel(check=False)
                raise SlurmRequestError(f"Slurm job {job.job_id} can never start: pending ({reason}): "
                                        f"{HOPELESS_REASONS[reason]}. The sweep's jobs are cancelled.")
            if self.described.get(job.job_id) != (state, reason):
                self.described[job.job_id] = (state, reason)
                why = f": {WAITING_REASONS[reason]}" if reason in WAITING_REASONS else ""
                pending = f" ({reason}{why})" if reason not in ("", "None") else ""
                log.info("Slurm job %s: %s%s", job.job_id, state, pending)
            if state in ENDED_STATES or state == "gone from squeue":
                self.ended_since.setdefault(job.job_id, time.monotonic())
            else:  # a pre-empted job that is requeued is PENDING again
                self.ended_since.pop(job.job_id, None)
        for job in waiting:
            if time.monotonic() - self.ended_since.get(job.job_id, float("inf")) > self.result_grace_s:
                raise UncompletedJobError(f"Slurm job {job.job_id} ended ({self.described[job.job_id][0]}) without a "
                                          f"result.\nEnd of {job.paths.stderr}:\n{(job.stderr() or '')[-3000:]}")


def wait_for(jobs: Sequence[Any], poll_s: float = 1.0, status_every_s: float = 15.0,
             result_grace_s: float = 60.0) -> list[Any]:
    """Wait for the results of submitit jobs, saying what the waiting ones wait for.

    A job's result file is looked for every ``poll_s`` seconds, Slurm's view of the jobs every
    ``status_every_s`` (one ``squeue`` call): each change of a job's state or pending reason is logged. Unlike
    submitit's own wait, this needs no accounting database (``sacct``), which a small cluster may lack.

    Returns:
        The jobs' results, in order.

    Raises:
        SlurmRequestError: a job pends for a reason Slurm never gets over (:data:`HOPELESS_REASONS`); the
            sweep's jobs are cancelled first.
        submitit.core.utils.UncompletedJobError: a job ended (or left squeue) without a result for longer than
            ``result_grace_s`` (a kill, an out-of-memory), with its state and the end of its error log.
    """
    watch, last_status = JobWatch(jobs, result_grace_s), float("-inf")
    try:
        while waiting := [job for job in jobs if not job.paths.result_pickle.exists()]:
            if time.monotonic() - last_status >= status_every_s:
                last_status = time.monotonic()
                watch.update(waiting, squeue_states([job.job_id for job in waiting]))
            time.sleep(poll_s)
    except KeyboardInterrupt:
        ids = " ".join(sorted({job.job_id.split("_")[0] for job in jobs}))
        log.warning("stopped waiting: the sweep's Slurm jobs go on without it (scancel %s stops them)", ids)
        raise
    return [job.results()[0] for job in jobs]


class SlurmLauncher(SubmititSlurmLauncher):
    """submitit's Slurm launcher that checks the request first, says what the jobs wait for and requeues a
    pre-empted job from its checkpoint (``conf/hydra/launcher/slurm.yaml``; see the module's docstring)."""

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        """Run one job in its Slurm allocation: a stop signal is a request; a stopped job is requeued."""
        preemption.install()
        result = super().__call__(*args, **kwargs)
        preemption.finish_job()  # exits, with no result, if the job stopped to be requeued
        return result

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[Any]:
        """Check the request, submit one array job, and wait for it with :func:`wait_for`."""
        import submitit
        from hydra.core.singleton import Singleton
        from hydra.core.utils import filter_overrides
        from hydra_plugins.hydra_submitit_launcher.config import BaseQueueConf

        assert self.config is not None and len(job_overrides) > 0
        check_request(self.params, slurm_nodes())
        # As submitit's launcher (hydra-submitit-launcher 1.2) does, but for the wait.
        executor = submitit.AutoExecutor(cluster=self._EXECUTOR, folder=self.params["submitit_folder"],
                                         slurm_max_num_timeout=self.params["max_num_timeout"])
        shared = set(OmegaConf.structured(BaseQueueConf).keys())
        executor.update_parameters(**{key if key in shared else f"{self._EXECUTOR}_{key}": value
                                      for key, value in self.params.items()
                                      if key not in ("submitit_folder", "max_num_timeout")})
        sweep_dir = Path(str(self.config.hydra.sweep.dir))
        sweep_dir.mkdir(parents=True, exist_ok=True)
        if "mode" in self.config.hydra.sweep:
            sweep_dir.chmod(int(str(self.config.hydra.sweep.mode), 8))
        log.info("Submitit 'slurm' sweep output dir : %s", sweep_dir)
        job_params = []
        for idx, overrides in enumerate(job_overrides, start=initial_job_idx):
            log.info("\t#%d : %s", idx, " ".join(filter_overrides(overrides)))
            job_params.append((list(overrides), "hydra.sweep.dir", idx, f"job_id_for_{idx}", Singleton.get_state()))
        jobs = executor.map_array(self, *zip(*job_params))
        log.info("Slurm job%s %s submitted; waiting for %s", "s" if len(jobs) > 1 else "",
                 ", ".join(job.job_id for job in jobs), "them" if len(jobs) > 1 else "it")
        return wait_for(jobs)
