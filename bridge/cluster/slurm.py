"""Sweeps on Slurm: the launcher Hydra uses for ``hydra/launcher=slurm``, and what it asks Slurm.

:class:`SlurmLauncher` is submitit's Slurm launcher with three changes: it refuses a request that no node of the
partition can meet before submitting (``sinfo``, :func:`check_request`); while it waits it says what the jobs
wait for and gives up on reasons Slurm never gets over (``squeue``, :func:`wait_for`), and on a job that ended
without a result; in the job, a pre-emption signal stops the training at a safe point and requeues it
(:mod:`bridge.cluster.preemption`). Hydra knows it as ``hydra_plugins.bridge_rlhf.SlurmLauncher``
(:func:`register_slurm_launcher`, called by the sweep callback, :mod:`bridge.tracking.sweep`).
"""

from __future__ import annotations

import dataclasses
import logging
import re
import subprocess
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

from hydra_plugins.hydra_submitit_launcher.submitit_launcher import SlurmLauncher as SubmititSlurmLauncher
from omegaconf import OmegaConf

from bridge.cluster import preemption

log = logging.getLogger(__name__)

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
        f"hydra.launcher.mem_gb={max(int(largest.memory_mb / 1024), 1)} (docs/cluster.md, Slurm)"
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
