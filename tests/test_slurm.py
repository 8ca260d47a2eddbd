"""A real single-node Slurm: sweeps through ``hydra/launcher=slurm`` for real.

A Slurm is started for the module (:class:`LocalSlurm`: Debian's ``slurm-wlm`` and ``munge``, slurmctld and slurmd on
localhost, partition ``cpu``; ``.ci/run`` installs them). The module is skipped, with the reason, where those
programs are missing. The canned tests of the launcher are ``test_slurm_requests.py``; pre-emption in-process is
``test_preemption.py``.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from test_preemption import CONF, RLHF_TINY, ROOT, TRAIN_TINY


# ---------------------------------------------------------------------------------------------- a real Slurm

SLURM_PROGRAMS = ("munged", "slurmctld", "slurmd", "sbatch", "srun", "squeue", "sinfo", "scontrol", "scancel")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LocalSlurm:
    """A one-node Slurm on localhost for the tests: munged, slurmctld and slurmd in the foreground, as root.

    Everything lives in ``folder`` (munge key and socket, ``slurm.conf``, state, spool, logs); the ports are free
    ones. :meth:`stop` cancels the jobs, stops the three daemons by their process ids and ends whatever the
    jobs left behind (processes whose environment names this ``slurm.conf``), so that nothing outlives a test.

    Args:
        folder: an empty folder of its own.
        max_time_min: the partition's time limit (a longer request pends with PartitionTimeLimit).
    """

    def __init__(self, folder: Path, max_time_min: int = 30):
        self.folder, self.max_time_min = folder, max_time_min
        self.conf = folder / "slurm.conf"
        self.env = dict(os.environ, SLURM_CONF=str(self.conf))
        self.daemons: list[subprocess.Popen] = []

    def start(self) -> None:
        f = self.folder
        for name in ("state", "spool", "log"):
            (f / name).mkdir()
        f.chmod(0o700)  # munged refuses a key or socket in a folder others may write to
        key = f / "munge.key"
        key.write_bytes(os.urandom(1024))
        key.chmod(0o600)
        socket_path = f / "munge.socket"
        self._daemon(["munged", "--foreground", "--force", f"--socket={socket_path}", f"--key-file={key}",
                      f"--pid-file={f / 'munged.pid'}", f"--seed-file={f / 'munged.seed'}",
                      f"--log-file={f / 'log' / 'munged.log'}"], "munged")
        self._wait(lambda: socket_path.exists(), "munged's socket")
        cpus = os.cpu_count() or 1
        memory_mb = min(4096, os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 2**20)
        self.conf.write_text("\n".join([
            "ClusterName=bridgetest",
            f"SlurmctldHost={socket.gethostname().split('.')[0]}(127.0.0.1)",
            f"SlurmctldPort={free_port()}", f"SlurmdPort={free_port()}",
            "SlurmUser=root", "SlurmdUser=root", "AuthType=auth/munge", "CredType=cred/munge",
            # cred_expire is also how long Slurm holds a requeued job before restarting it (default 120 s).
            f"AuthInfo=socket={socket_path},cred_expire=10",
            f"StateSaveLocation={f / 'state'}", f"SlurmdSpoolDir={f / 'spool'}",
            f"SlurmctldPidFile={f / 'slurmctld.pid'}", f"SlurmdPidFile={f / 'slurmd.pid'}",
            f"SlurmctldLogFile={f / 'log' / 'slurmctld.log'}", f"SlurmdLogFile={f / 'log' / 'slurmd.log'}",
            "ProctrackType=proctrack/linuxproc", "TaskPlugin=task/none", "JobAcctGatherType=jobacct_gather/none",
            # No accounting database: sacct does not work, as on many small clusters (the launcher uses squeue).
            "AccountingStorageType=accounting_storage/none", "JobCompType=jobcomp/none", "MpiDefault=none",
            "SelectType=select/cons_tres", "SelectTypeParameters=CR_CPU_Memory",
            "SchedulerType=sched/builtin", "SchedulerParameters=sched_interval=2",
            # KillWait: the time between a requeue's SIGTERM and its SIGKILL (30 s by default).
            "ReturnToService=2", "KillWait=15", "MinJobAge=600", "MailProg=/bin/true",
            f"NodeName=localhost NodeAddr=127.0.0.1 CPUs={cpus} RealMemory={memory_mb} State=UNKNOWN",
            f"PartitionName=cpu Nodes=localhost Default=YES MaxTime={self.max_time_min} State=UP", ""]))
        self._daemon(["slurmctld", "-D", "-i", "-f", str(self.conf)], "slurmctld")
        self._daemon(["slurmd", "-D", "-N", "localhost", "-f", str(self.conf)], "slurmd")
        self._wait(lambda: self.run("sinfo", "-h", "-o", "%T", check=False).stdout.strip() == "idle",
                   "the node to be idle")

    def _daemon(self, command: list[str], name: str) -> None:
        log_file = open(self.folder / "log" / f"{name}.out", "w")
        self.daemons.append(subprocess.Popen(command, env=self.env, stdout=log_file, stderr=subprocess.STDOUT))

    def _wait(self, ready, what: str, timeout: float = 60) -> None:
        deadline = time.monotonic() + timeout
        while not ready():
            dead = [p.args[0] for p in self.daemons if p.poll() is not None]
            if dead or time.monotonic() > deadline:
                logs = "\n".join(p.read_text()[-2000:] for p in sorted((self.folder / "log").glob("*")))
                raise RuntimeError(f"the test Slurm never got {what} (stopped: {dead or 'none'}):\n{logs}")
            time.sleep(0.5)

    def run(self, *command: str, check: bool = True) -> subprocess.CompletedProcess:
        """A Slurm command against this cluster."""
        return subprocess.run(command, env=self.env, capture_output=True, text=True, timeout=60, check=check)

    def jobs(self) -> list[tuple[str, str, str]]:
        """(job id, state, reason) of every job slurmctld remembers."""
        out = self.run("squeue", "-h", "-t", "all", "-o", "%i|%T|%r", check=False).stdout
        return [tuple(line.split("|")) for line in out.splitlines()]

    def stop(self) -> None:
        if self.conf.exists() and all(p.poll() is None for p in self.daemons):
            self.run("scancel", "--full", "--user", "root", check=False)
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and any(
                    state in ("RUNNING", "COMPLETING", "PENDING") for _, state, _ in self.jobs()):
                time.sleep(0.5)
        for daemon in reversed(self.daemons):  # slurmd, slurmctld, then munged
            daemon.terminate()
            try:
                daemon.wait(timeout=20)
            except subprocess.TimeoutExpired:
                daemon.kill()
                daemon.wait()
        for pid in self.leftovers():  # slurmstepd and job processes, had slurmd not ended them
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass

    def leftovers(self) -> list[int]:
        """Processes still running with this cluster's ``SLURM_CONF`` in their environment."""
        mark = f"SLURM_CONF={self.conf}".encode()
        found = []
        for proc in Path("/proc").iterdir():
            if proc.name.isdigit() and int(proc.name) != os.getpid():
                try:
                    if mark in (proc / "environ").read_bytes().split(b"\0"):
                        found.append(int(proc.name))
                except OSError:
                    continue
        return found


@pytest.fixture(scope="module")
def slurm(tmp_path_factory):
    missing = [program for program in SLURM_PROGRAMS if shutil.which(program) is None]
    if missing:
        pytest.skip(f"no Slurm here ({', '.join(missing)} missing): apt-get install slurm-wlm munge (.ci/run does)")
    if os.geteuid() != 0:
        pytest.skip("the test Slurm runs its daemons as root (SlurmUser=root)")
    # Not under pytest's tmp_path: munged's socket needs a short path (a Unix socket's is at most 107 bytes). The
    # jobs' own logs are in the tests' sweep folders, under tmp_path.
    cluster = LocalSlurm(Path(tempfile.mkdtemp(prefix="bridge-slurm-")))
    try:
        cluster.start()
        yield cluster
    finally:
        cluster.stop()
        shutil.rmtree(cluster.folder, ignore_errors=True)
        assert not cluster.leftovers(), "processes of the test Slurm outlived it"


@pytest.fixture(scope="module")
def slurm_mlflow(slurm, tmp_path_factory):
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path_factory.mktemp('mlflow') / 'mlflow.db'}"
    env = dict(slurm.env, MLFLOW_TRACKING_URI=uri, MLFLOW_DISABLE_TELEMETRY="true", MLFLOW_LOGGING_LEVEL="WARNING",
               PYTHONUNBUFFERED="1")
    return env, MlflowClient(uri)


def sweep_runs(client, sweep_dir: Path, experiment: str):
    parent_id = (sweep_dir / "mlflow_run_id").read_text()
    children = client.search_runs([client.get_experiment_by_name(experiment).experiment_id],
                                  filter_string=f"tags.mlflow.parentRunId = '{parent_id}'")
    return client.get_run(parent_id), children


def job_logs(sweep_dir: Path) -> str:
    """Every Slurm job's stdout and stderr of a sweep (submitit's files), for the assertions and failures."""
    return "\n".join(f"== {p.name}\n{p.read_text()}" for p in sorted((sweep_dir / ".submitit").rglob("*.out"))
                     + sorted((sweep_dir / ".submitit").rglob("*.err")))


def test_a_slurm_sweep_lands_one_child_run_per_job_under_one_finished_parent(slurm, slurm_mlflow, tmp_path):
    env, client = slurm_mlflow
    sweep_dir = tmp_path / "sweep"
    out = subprocess.run(stand_in_sweep(env, sweep_dir, "seed=0,1", "hydra.launcher.partition=cpu"),
                         env=env, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:] + job_logs(sweep_dir)
    assert re.search(r"Slurm jobs \d+_0, \d+_1 submitted", out.stdout + out.stderr)
    parent, children = sweep_runs(client, sweep_dir, "slurm")
    assert parent.info.status == "FINISHED"
    assert sorted((r.data.tags["seed"], r.info.status) for r in children) == [("0", "FINISHED"), ("1", "FINISHED")]


def test_a_request_the_node_cannot_meet_fails_at_once_and_says_what_fits(slurm, slurm_mlflow, tmp_path):
    env, client = slurm_mlflow
    sweep_dir = tmp_path / "sweep"
    cpus = os.cpu_count()
    out = subprocess.run(stand_in_sweep(env, sweep_dir, f"hydra.launcher.cpus_per_task={cpus + 1}"),
                         env=env, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode != 0
    assert (f"no node of Slurm partition 'cpu' can run one job of this sweep: it asks for {cpus + 1} CPUs and 1 GB"
            in out.stderr), out.stderr[-3000:]
    assert f"the largest node, localhost, has {cpus} CPUs" in out.stderr
    assert f"hydra.launcher.cpus_per_task={cpus} threads={cpus}" in out.stderr
    assert not (sweep_dir / ".submitit").exists()  # nothing was submitted
    parent, _ = sweep_runs(client, sweep_dir, "slurm")
    assert parent.info.status == "FAILED"


def stand_in_sweep(env, sweep_dir: Path, *overrides: str) -> list[str]:
    """The command of a sweep of tests/sweep_app/job.py (no training) on the test Slurm."""
    return [sys.executable, str(ROOT / "tests" / "sweep_app" / "job.py"), "-m", f"hydra.searchpath=[file://{CONF}]",
            f"hydra.sweep.dir={sweep_dir}", "mlflow.experiment=slurm", "hydra/launcher=slurm",
            "hydra.launcher.mem_gb=1", "hydra.launcher.timeout_min=10", *overrides]


def test_a_job_slurm_never_starts_is_cancelled_with_the_reason(slurm, slurm_mlflow, tmp_path):
    env, client = slurm_mlflow
    sweep_dir = tmp_path / "sweep"
    # The partition allows 30 min (LocalSlurm's MaxTime): the job pends. Slurm 22.05 names it PartitionConfig,
    # or PartitionTimeLimit when its scheduler has looked at the job's limit first (seen on a loaded machine).
    out = subprocess.run(stand_in_sweep(env, sweep_dir, "hydra.launcher.timeout_min=60"), env=env,
                         capture_output=True, text=True, timeout=180, cwd=ROOT)
    assert out.returncode != 0
    job_id = re.search(r"Slurm job (\d+) submitted", out.stdout + out.stderr).group(1)
    reasons = (f"Slurm job {job_id} can never start: pending (PartitionConfig): the request exceeds what the "
               "partition allows a job (its CPUs, memory, nodes or time limit",
               f"Slurm job {job_id} can never start: pending (PartitionTimeLimit): hydra.launcher.timeout_min "
               "exceeds the partition's time limit")
    assert any(reason in out.stderr for reason in reasons), out.stderr[-3000:]
    assert "The sweep's jobs are cancelled." in out.stderr
    assert [state for j, state, _ in slurm.jobs() if j == job_id] == ["CANCELLED"]
    parent, _ = sweep_runs(client, sweep_dir, "slurm")
    assert parent.info.status == "FAILED"


def test_a_launcher_stopped_while_its_job_waits_says_so_and_marks_the_parent_killed(slurm, slurm_mlflow, tmp_path):
    env, client = slurm_mlflow
    sweep_dir = tmp_path / "sweep"
    log = open(tmp_path / "launcher.log", "w")
    launcher = subprocess.Popen(stand_in_sweep(env, sweep_dir, "+hydra.launcher.additional_parameters.begin=now+600"),
                                env=env, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
    waiting = wait_until(lambda: re.search(r"Slurm job (\d+): PENDING \(BeginTime: its start time has not come",
                                           (tmp_path / "launcher.log").read_text()),
                         "the launcher say what the job waits for", 120, launcher, sweep_dir)
    launcher.send_signal(signal.SIGTERM)
    assert launcher.wait(timeout=60) != 0
    output = (tmp_path / "launcher.log").read_text()
    job_id = waiting.group(1)
    assert f"the sweep's Slurm jobs go on without it (scancel {job_id} stops them)" in output, output[-3000:]
    parent, _ = sweep_runs(client, sweep_dir, "slurm")
    assert parent.info.status == "KILLED"
    slurm.run("scancel", job_id)


def start_sweep(env, script: str, sweep_dir: Path, *overrides: str) -> subprocess.Popen:
    """A sweep's launching process (``hydra/launcher=slurm``, partition cpu, 1 GB), its output in a file."""
    log = open(sweep_dir.parent / "launcher.log", "w")
    return subprocess.Popen([sys.executable, str(ROOT / "launch" / script), "-m", *overrides, "threads=1",
                             f"hydra.sweep.dir={sweep_dir}", "hydra/launcher=slurm", "hydra.launcher.partition=cpu",
                             "hydra.launcher.mem_gb=1", "hydra.launcher.timeout_min=10"],
                            env=env, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)


def wait_until(condition, what: str, timeout: float, launcher: subprocess.Popen, sweep_dir: Path):
    deadline = time.monotonic() + timeout
    while not (found := condition()):
        if launcher.poll() is not None or time.monotonic() > deadline:
            launcher.kill()
            raise AssertionError(f"never saw {what}:\n{(sweep_dir.parent / 'launcher.log').read_text()[-3000:]}\n"
                                 f"{job_logs(sweep_dir)[-6000:]}")
        time.sleep(0.2)
    return found


def running_job(slurm) -> str:
    return next((job_id for job_id, state, _ in slurm.jobs() if state == "RUNNING"), "")


def restarts(slurm, job_id: str) -> int:
    out = slurm.run("scontrol", "show", "job", "-o", job_id).stdout
    return int(re.search(r"\bRestarts=(\d+)", out).group(1))


def finished_launcher(launcher: subprocess.Popen, sweep_dir: Path, timeout: float = 600) -> str:
    try:
        launcher.wait(timeout=timeout)
    finally:
        launcher.kill()
    output = (sweep_dir.parent / "launcher.log").read_text()
    assert launcher.returncode == 0, output[-3000:] + job_logs(sweep_dir)[-6000:]
    return output


def saved_frames(checkpoint: Path) -> int:
    """The transitions of a forward run's checkpoint (0 while there is none or it is being swapped in)."""
    import torch

    try:
        return torch.load(checkpoint, weights_only=False)["progress"]["frames"]
    except (OSError, EOFError, RuntimeError):
        return 0


def freeze(slurm, job_id: str) -> None:
    """Stop the job's Python processes (SIGSTOP) until Slurm signals them: Slurm sends a SIGCONT with each."""
    for pid in job_processes(slurm, job_id):
        os.kill(pid, signal.SIGSTOP)



def job_dir(sweep_dir: Path, name: str) -> Path:
    """A sweep job's folder, ``<sweep dir>/<name>-<hash of its overrides>`` (one job of that name here)."""
    found = sorted(sweep_dir.glob(f"{name}-*"))
    return found[0] if found else sweep_dir / f"{name}-(not yet)"


@pytest.mark.slow
def test_a_job_warned_of_its_time_limit_or_requeued_mid_training_resumes_in_the_same_mlflow_run(
        slurm, slurm_mlflow, tmp_path):
    """Slurm's time-limit warning (SIGUSR2, signal_delay_s before the limit) lands mid-training: the job finishes
    the SAC update it is in, checkpoints and is requeued by submitit, the launching process keeps waiting, and the
    requeued job resumes from the checkpoint in the same MLflow run. Then ``scontrol requeue`` (SIGTERM, Slurm
    requeues the job itself): it checkpoints again and exits, and the job resumes once more and finishes.

    So that both signals land mid-training on any machine, the test freezes the job (SIGSTOP) once it has
    checkpointed, and once it has resumed, until Slurm signals it (with a SIGCONT). It gives the job its time
    limit (2–3 min away) only then, and gives it back 10 min once it is requeued, so that the resumed job is not
    warned again.
    """
    env, client = slurm_mlflow
    sweep_dir = tmp_path / "sweep"
    launcher = start_sweep(env, "train.py", sweep_dir, *TRAIN_TINY, "seed=0", "name=warned", "train.total_frames=512",
                           "train.eval_every=0", "train.checkpoint_every=64", "train.stop_at_success=null",
                           "hydra.launcher.signal_delay_s=170")
    wait_until(lambda: (job_dir(sweep_dir, "warned") / "checkpoint" / "checkpoint.pt").exists(), "a first checkpoint",
               300, launcher, sweep_dir)
    checkpoint = job_dir(sweep_dir, "warned") / "checkpoint" / "checkpoint.pt"
    job_id = wait_until(lambda: running_job(slurm), "the running job", 30, launcher, sweep_dir)
    freeze(slurm, job_id)
    hms = re.search(r"\bRunTime=([\d:]+)", slurm.run("scontrol", "show", "job", "-o", job_id).stdout).group(1)
    runtime = sum(int(x) * 60**i for i, x in enumerate(reversed(hms.split(":"))))
    # 2–3 min left: within signal_delay_s (170 s), so Slurm warns at its next time-limit check (every 30 s).
    slurm.run("scontrol", "update", f"JobId={job_id}", f"TimeLimit={-(-(runtime + 121) // 60)}")
    wait_until(lambda: restarts(slurm, job_id) >= 1, "the job requeued", 120, launcher, sweep_dir)
    slurm.run("scontrol", "update", f"JobId={job_id}", "TimeLimit=10")
    warned = saved_frames(checkpoint)
    resuming = f"resuming {job_dir(sweep_dir, 'warned').resolve()} at {warned} transitions"
    wait_until(lambda: resuming in job_logs(sweep_dir), "the job resume", 300, launcher, sweep_dir)
    freeze(slurm, job_id)  # as it starts training again
    slurm.run("scontrol", "requeue", job_id)
    output = finished_launcher(launcher, sweep_dir)

    logs = job_logs(sweep_dir)
    assert f"SIGUSR2: checkpointed at {warned} transitions; the job is requeued and resumes" in logs
    assert 0 < warned < 512 and f"Requeued job {job_id}" in logs
    requeued = int(re.search(r"SIGTERM: checkpointed at (\d+) transitions; the job is requeued by Slurm", logs)[1])
    assert warned < requeued < 512
    assert f"resuming {job_dir(sweep_dir, 'warned').resolve()} at {requeued} transitions" in logs
    parent, children = sweep_runs(client, sweep_dir, "bridge-forward-rl")
    assert parent.info.status == "FINISHED", output[-3000:]
    (run,) = children  # the same MLflow run throughout
    assert run.info.status == "FINISHED" and run.data.metrics["final/frames"] == 512
    assert run.data.tags["preempted"] == f"SIGTERM at {requeued} transitions: requeued by Slurm"


@pytest.mark.slow
def test_an_rlhf_job_sent_sigterm_mid_round_checkpoints_and_resumes_that_round(slurm, slurm_mlflow, tmp_path):
    """``scancel --signal=TERM`` while round 1 is under way: the round is checkpointed mid-round (its comparisons
    asked, its reward fitted), the job is requeued and continues the round without asking again."""
    env, client = slurm_mlflow
    sweep_dir = tmp_path / "sweep"
    # 1000 reward epochs a round (a few seconds) leave time to freeze the job between its asking and its SAC.
    launcher = start_sweep(env, "rlhf.py", sweep_dir, *RLHF_TINY, "reward_model.trainer.epochs=1000", "seed=0",
                           "name=terminated")
    def asked():  # round 1's comparisons are logged: it has asked and is fitting its reward, its SAC training is next
        log = job_dir(sweep_dir, "terminated") / "preferences.jsonl"
        return log.exists() and '"round": 1,' in log.read_text()

    wait_until(asked, "round 1's comparisons", 300, launcher, sweep_dir)
    job_id = wait_until(lambda: running_job(slurm), "the running job", 30, launcher, sweep_dir)
    freeze(slurm, job_id)
    slurm.run("scancel", "--signal=TERM", job_id)
    for pid in job_processes(slurm, job_id):  # unlike Slurm's other signals, this one comes without a SIGCONT
        os.kill(pid, signal.SIGCONT)
    output = finished_launcher(launcher, sweep_dir)

    logs = job_logs(sweep_dir)
    assert "SIGTERM: checkpointed at round 1; the job is requeued" in logs and f"Requeued job {job_id}" in logs
    assert "continuing the policy improvement of round 1 at" in logs
    parent, children = sweep_runs(client, sweep_dir, "bridge-rlhf")
    assert parent.info.status == "FINISHED", output[-3000:]
    (run,) = children
    assert run.info.status == "FINISHED" and run.data.tags["preempted"] == "SIGTERM at round 1: requeue"
    assert [m.step for m in client.get_metric_history(run.info.run_id, "reward/loss")] == [0, 1, 2]
    log = (job_dir(sweep_dir, "terminated") / "preferences.jsonl").read_text().splitlines()
    assert len(log) == run.data.metrics["final/queries"] == 12  # none asked twice


def job_processes(slurm, job_id: str) -> list[int]:
    """The job's Python processes (the task srun started, not srun itself)."""
    found = []
    for pid in slurm.leftovers():
        try:
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
            environ = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"python" in Path(argv[0].decode()).name.encode() and f"SLURM_JOB_ID={job_id}".encode() in environ:
            found.append(pid)
    assert found, f"no process of job {job_id}"
    return found
