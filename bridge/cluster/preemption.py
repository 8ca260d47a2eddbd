"""Slurm pre-emption inside a job: a signal asks, the training stops at a safe point, the job is requeued.

Slurm warns a job before its time limit (submitit asks for SIGUSR2 ``signal_delay_s`` ahead of it) and sends
SIGTERM when it pre-empts or requeues the job, and on ``scancel --signal=TERM``. submitit's own handler
checkpoints and requeues inside the signal handler and then raises ``SystemExit`` wherever the main thread
happens to be: usually inside a SAC update, where torchrl's ``to_module`` context turns it into a
``RuntimeError``, which Hydra records as a failed job and submitit hands back as the job's result, so the sweep
died while Slurm went on running the requeued job. Here the handler only sets a flag:

1. :func:`install` (called by :class:`bridge.cluster.slurm.SlurmLauncher` in the job, before the task runs)
   replaces submitit's SIGUSR2 and SIGTERM handlers by :meth:`Preemption.request`, keeping submitit's handler
   object for the requeue itself.
2. The training loops ask :func:`stop_requested` between SAC updates; once it is set they write their
   checkpoint and raise ``TrainingStopped`` (``bridge/agents/training.py``, ``bridge/rlhf/loop.py``).
3. The entry point catches it and calls :func:`stopped` with its MLflow run, then returns normally, so
   nothing marks the run FAILED.
4. Back in the launcher, :func:`finish_job` requeues the job through submitit (the launcher's ``checkpoint``
   resubmits the same job, and submitit counts the timeouts against ``max_num_timeout``) and exits without a
   result, so the launching process keeps waiting. The requeued job resumes from the checkpoint in the same
   run folder, hence the same MLflow run.

A SIGTERM is a request to requeue only while Slurm still has the job RUNNING (``scancel --signal=TERM``, a
pre-emption with a grace time). When Slurm requeues the job itself (``scontrol requeue``, PreemptMode=REQUEUE)
its restart count has gone up: the job checkpoints and exits. A job Slurm is ending (plain ``scancel``, the
hard time limit) is not requeued, or it would outlive its cancellation: it checkpoints, its MLflow run is marked
KILLED and the launcher reports it.

Outside a Slurm job started by that launcher :func:`stop_requested` stays False, and :func:`interrupt_on_sigterm`
makes a SIGTERM (``kill``, ``timeout``, a service manager stopping the machine) end the job as Ctrl-C does: its
MLflow run is closed as KILLED rather than left RUNNING, and the same command continues it from its last
checkpoint.
"""

from __future__ import annotations

import logging
import os
import re
import signal
import subprocess
import sys
from typing import Any

log = logging.getLogger(__name__)

REQUEUE = "requeue"  # ask submitit to requeue the job
REQUEUED = "requeued by Slurm"  # Slurm requeued it already: only exit
ENDED = "ended by Slurm"  # cancelled or out of time: do not requeue

_current: Preemption | None = None


class Preemption:
    """The stop request of one Slurm job.

    Args:
        requeuer: submitit's ``SignalHandler`` of this job; its ``checkpoint_and_try_requeue`` dumps the
            launcher's ``checkpoint`` submission, counts the timeout, runs ``scontrol requeue`` and exits.

    Attributes:
        signal: the first stop signal received (``None`` until then).
        outcome: what :func:`stopped` decided (:data:`REQUEUE`, :data:`REQUEUED`, :data:`ENDED`).
        where: what the job had done when it stopped (for messages).
    """

    def __init__(self, requeuer: Any):
        self.requeuer = requeuer
        self.signal: int | None = None
        self.outcome: str | None = None
        self.where = ""
        self.tracker: Any = None
        self.restarts = int(os.environ.get("SLURM_RESTART_COUNT") or 0)

    def request(self, signum: int, frame: Any = None) -> None:
        """The signal handler: remember the first signal; the training stops at its next safe point."""
        if self.signal is None:
            self.signal = signum
            log.warning("%s received: the job stops at its next safe point, checkpoints and asks to be requeued",
                        signal.Signals(signum).name)

    def decide(self) -> str:
        """Requeue on submitit's warning signal; on SIGTERM, only if Slurm neither requeued nor ended the job."""
        if self.signal != signal.SIGTERM:
            return REQUEUE
        job = slurm_job_state()
        if self.requeued_by_slurm(job):
            return REQUEUED
        return REQUEUE if job.get("JobState", "RUNNING") == "RUNNING" else ENDED

    def requeued_by_slurm(self, job: dict[str, str] | None = None) -> bool:
        """True if Slurm restarted the job since it started (its ``Restarts`` count went up)."""
        job = slurm_job_state() if job is None else job
        return int(job.get("Restarts", self.restarts)) > self.restarts


def slurm_job_state(job_id: str | None = None) -> dict[str, str]:
    """``JobState``, ``Reason`` and ``Restarts`` of a Slurm job (this one by default) from ``scontrol``.

    Empty when ``scontrol`` cannot tell (callers then assume the job runs on).
    """
    job_id = job_id or os.environ.get("SLURM_JOB_ID")
    if not job_id:
        return {}
    try:
        out = subprocess.run(["scontrol", "show", "job", "-o", job_id], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as error:
        log.warning("scontrol could not describe job %s: %s", job_id, error)
        return {}
    return dict(re.findall(r"\b(JobState|Reason|Restarts)=(\S+)", out.stdout))


def install() -> Preemption | None:
    """In a submitit Slurm job: turn submitit's pre-emption signal and SIGTERM into a stop request.

    Returns:
        The job's :class:`Preemption`, or ``None`` when submitit's handler is not in place (not a submitit
        job, or a submitit whose handler this does not know): pre-emption is then left to submitit.
    """
    global _current
    from submitit import JobEnvironment

    warning = getattr(signal, f"SIG{JobEnvironment.USR_SIG}")
    requeuer = getattr(signal.getsignal(warning), "__self__", None)
    if not hasattr(requeuer, "checkpoint_and_try_requeue"):
        log.warning("submitit's signal handler is not installed: a pre-emption is left to submitit")
        return None
    _current = Preemption(requeuer)
    for signum in (warning, signal.SIGTERM):
        signal.signal(signum, _current.request)
    return _current


def interrupt_on_sigterm() -> bool:
    """Outside a Slurm job of the launcher, raise ``KeyboardInterrupt`` on SIGTERM, as Ctrl-C does.

    Python's default for SIGTERM ends the process at once, without unwinding it: nothing closes the job's MLflow
    run, which stays RUNNING in the UI forever. Raised as an interrupt instead, the entry point's
    ``marking_failures`` marks it KILLED on the way out. A handler someone else installed (submitit's, this
    module's :func:`install`) is left in place, and so is everything off the main thread (which cannot set one).

    Returns:
        True if the handler was installed.
    """
    import threading

    if _current is not None or threading.current_thread() is not threading.main_thread():
        return False
    if signal.getsignal(signal.SIGTERM) not in (signal.SIG_DFL, _interrupt):
        return False
    signal.signal(signal.SIGTERM, _interrupt)
    return True


def _interrupt(signum: int, frame: Any = None) -> None:
    raise KeyboardInterrupt(f"{signal.Signals(signum).name} received")


def stop_requested() -> bool:
    """True once this job got a stop signal (the ``should_stop`` of the training loops)."""
    return _current is not None and _current.signal is not None


def stopped(tracker: Any, where: str) -> None:
    """The entry point's side of a stop: its training stopped on request after writing its checkpoint.

    Decides whether the job is requeued (see the module's docstring), tags the MLflow run with it
    (``preempted``) and flushes it; a job Slurm is ending has its run marked KILLED. The caller then returns
    normally and the launcher finishes the job (:func:`finish_job`).

    Args:
        tracker: the job's :class:`~bridge.tracking.MlflowRun`.
        where: what the job had done (``"1536 transitions"``, ``"round 3"``), for the messages.

    Raises:
        RuntimeError: no stop was requested (the training loop stopped by mistake).
    """
    current = _current
    if current is None or current.signal is None:
        raise RuntimeError("the training stopped on request, but this job received no stop signal")
    current.outcome, current.where, current.tracker = current.decide(), where, tracker
    name = signal.Signals(current.signal).name
    tracker.set_tags({"preempted": f"{name} at {where}: {current.outcome}"})
    if current.outcome == ENDED:
        tracker.finish("KILLED")
        log.warning("%s: checkpointed at %s; Slurm is ending the job, it is not requeued", name, where)
    else:
        tracker.flush()
        log.warning("%s: checkpointed at %s; the job is %s and resumes there in MLflow run %s", name, where,
                    "requeued" if current.outcome == REQUEUE else current.outcome, tracker.run_id)


def finish_job() -> None:
    """The launcher's side, once the task returned: requeue and exit if it stopped on request, else nothing.

    Exits with ``SystemExit`` and no result (the launching process keeps waiting for the requeued job).

    Raises:
        RuntimeError: Slurm ended the job (it is cancelled or out of time), with where it stopped.
        submitit.core.utils.UncompletedJobError: the job timed out more than ``max_num_timeout`` times.
    """
    from submitit.core.utils import UncompletedJobError

    current = _current
    if current is None or current.outcome is None:
        return
    if current.outcome == ENDED:
        state = slurm_job_state().get("JobState", "state unknown")
        raise RuntimeError(f"Slurm ended job {os.environ.get('SLURM_JOB_ID')} ({state}) after it checkpointed at "
                           f"{current.where}; it was not requeued: rerun the sweep to continue it")
    if current.outcome == REQUEUE:
        try:
            current.requeuer.checkpoint_and_try_requeue(current.signal)  # exits once requeued
        except UncompletedJobError:
            current.tracker.finish("FAILED")
            raise
        except subprocess.CalledProcessError:  # scontrol refused: had Slurm requeued the job meanwhile?
            if not current.requeued_by_slurm():
                current.tracker.finish("FAILED")
                raise
    sys.exit(-1)
