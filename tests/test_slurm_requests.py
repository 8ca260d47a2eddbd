"""The Slurm launcher's request check and wait (``bridge/cluster/slurm.py``) against canned ``sinfo`` and
``squeue`` answers: no cluster needed.
"""

from __future__ import annotations

import pytest

def nodes(*specs, partition="cpu", default=True):
    from bridge.cluster.slurm import SlurmNode

    return [SlurmNode(name, partition, default, cpus, memory, "idle") for name, cpus, memory in specs]


def test_a_request_no_node_can_meet_fails_before_submitting_with_what_would_fit():
    from bridge.cluster.slurm import SlurmRequestError, check_request

    small = nodes(("node1", 2, 3900), ("node2", 1, 1900))
    check_request({"partition": "cpu", "cpus_per_task": 2, "mem_gb": 3}, small)
    check_request({"partition": None, "cpus_per_task": 1, "mem_gb": None}, small)  # the default partition
    with pytest.raises(SlurmRequestError, match=r"no node of Slurm partition 'cpu' can run one job of this sweep: it "
                                                r"asks for 3 CPUs and 12 GB .* the largest node, node1, has 2 CPUs and "
                                                r"3.8 GB. Ask for what fits, e.g. hydra.launcher.cpus_per_task=2 "
                                                r"threads=2 hydra.launcher.mem_gb=3"):
        check_request({"partition": None, "cpus_per_task": 3, "mem_gb": 12}, small)
    with pytest.raises(SlurmRequestError, match=r"asks for 2 CPUs and 4 GB"):
        check_request({"partition": "cpu", "cpus_per_task": 1, "tasks_per_node": 2, "mem_gb": 4}, small)
    with pytest.raises(SlurmRequestError, match=r"partition=gpu: no such Slurm partition \(sinfo lists: cpu\)"):
        check_request({"partition": "gpu", "cpus_per_task": 1}, small)


class FakeJob:
    """A submitit job as wait_for sees it: an id, a result file, a cancel."""

    def __init__(self, tmp_path, job_id):
        from submitit.core.utils import JobPaths

        self.job_id, self.cancelled = job_id, False
        self.paths = JobPaths(tmp_path, job_id=job_id, task_id=0)

    def cancel(self, check=True):
        self.cancelled = True

    def stderr(self):
        return "Killed (out of memory)"

    def results(self):
        return ["done"]


def test_the_wait_names_what_jobs_wait_for_and_gives_up_on_what_never_comes(tmp_path, monkeypatch, caplog):
    from submitit.core.utils import UncompletedJobError

    from bridge.cluster import slurm as sweep

    assert sweep.expand_job_ids("7_[0-2,5%4]") == ["7_0", "7_1", "7_2", "7_5"] and sweep.expand_job_ids("8") == ["8"]
    jobs = [FakeJob(tmp_path, "7_0"), FakeJob(tmp_path, "7_1")]
    answers = iter([{"7_0": ("PENDING", "JobArrayTaskLimit"), "7_1": ("RUNNING", "None")},
                    {"7_0": ("PENDING", "PartitionTimeLimit"), "7_1": ("RUNNING", "None")}])
    monkeypatch.setattr(sweep, "squeue_states", lambda ids: next(answers))
    caplog.set_level("INFO", logger="bridge.cluster.slurm")
    with pytest.raises(sweep.SlurmRequestError, match=r"Slurm job 7_0 can never start: pending \(PartitionTimeLimit\): "
                                                      r"hydra.launcher.timeout_min exceeds the partition's time limit"):
        sweep.wait_for(jobs, poll_s=0, status_every_s=0)
    assert all(job.cancelled for job in jobs)
    assert "Slurm job 7_0: PENDING (JobArrayTaskLimit: hydra.launcher.array_parallelism jobs" in caplog.text

    monkeypatch.setattr(sweep, "squeue_states", lambda ids: {"7_1": ("OUT_OF_MEMORY", "OutOfMemory")})
    jobs[0].paths.result_pickle.parent.mkdir(parents=True, exist_ok=True)
    jobs[0].paths.result_pickle.write_bytes(b"")
    with pytest.raises(UncompletedJobError, match=r"Slurm job 7_1 ended \(OUT_OF_MEMORY\) without a result"):
        sweep.wait_for(jobs, poll_s=0, status_every_s=0, result_grace_s=0)


