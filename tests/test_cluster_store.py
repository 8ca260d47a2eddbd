"""The cluster set-up of the README, end to end: an ``mlflow server`` backed by PostgreSQL, a sweep on Slurm.

The module starts a PostgreSQL server of Debian's ``postgresql`` package (``initdb`` and ``postgres`` as the
``postgres`` system user, which the package creates: PostgreSQL refuses to run as root) on a temporary data
folder and a free port of 127.0.0.1, creates the role and database ``mlflow`` as the README does, and starts
``mlflow server --backend-store-uri postgresql+psycopg2://… --serve-artifacts`` on it. Then a two-job sweep of
``launch/rlhf.py`` goes through ``hydra/launcher=slurm`` on the one-node Slurm of tests/test_slurm.py, with
``MLFLOW_TRACKING_URI=http://…`` exported and a fresh working directory, and ``launch/report.py`` reads it back
from the server. Skipped, with the reason, where PostgreSQL's or Slurm's programs are missing (``.ci/run``
installs both).
"""

from __future__ import annotations

import glob
import os
import pwd
import re
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest
from test_slurm import free_port, job_logs, slurm  # noqa: F401  (slurm: the module's one-node Slurm, a fixture)
from test_sweep_jobs import TINY

ROOT = Path(__file__).resolve().parents[1]
PASSWORD = secrets.token_hex(8)

pytestmark = pytest.mark.timeout(1800)


def tail(path: Path, chars: int = 3000) -> str:
    """The end of a log file, for failure messages."""
    try:
        return f"== {path.name}\n{path.read_text(errors='replace')[-chars:]}"
    except OSError as error:
        return f"== {path.name}: {error}"


def wait_for(ready, what: str, timeout: float, process: subprocess.Popen, log: Path) -> None:
    """Poll ``ready()`` until it is true; fail with the log's tail when ``process`` ends or ``timeout`` passes."""
    deadline = time.monotonic() + timeout
    while not ready():
        if process.poll() is not None:
            raise RuntimeError(f"{what}: the process ended with status {process.returncode}\n{tail(log)}")
        if time.monotonic() > deadline:
            raise RuntimeError(f"{what}: not within {timeout:.0f} s\n{tail(log)}")
        time.sleep(0.5)


def stop(process: subprocess.Popen, sig: int, timeout: float = 30, group: bool = False) -> None:
    """Send ``sig`` to the process (or its process group), then SIGKILL if it has not ended within ``timeout``."""
    send = (lambda s: os.killpg(process.pid, s)) if group else process.send_signal
    if process.poll() is None:
        try:
            send(sig)
            process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            pass
        except ProcessLookupError:
            return
    if group:  # workers the server started may outlive it in its group
        try:
            os.killpg(process.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    elif process.poll() is None:
        process.kill()
    process.wait()


# ---------------------------------------------------------------------------------------------- PostgreSQL

class LocalPostgres:
    """A PostgreSQL server for the tests: ``initdb`` on ``folder/data``, ``postgres`` on 127.0.0.1 at a free port,
    its Unix socket in ``folder``. As root, the programs run as the ``postgres`` system user (``folder`` is
    handed to it); otherwise as the current user.

    Args:
        bin_dir: the folder of ``initdb``, ``postgres``, ``psql``, ``createdb``, ``pg_isready``.
        folder: an empty folder of its own, with a short path (the socket's is at most 107 bytes).
    """

    def __init__(self, bin_dir: Path, folder: Path):
        self.bin, self.folder = bin_dir, folder
        self.data, self.log = folder / "data", folder / "postgres.log"
        self.port = free_port()
        self.process: subprocess.Popen | None = None
        self.account = pwd.getpwnam("postgres") if os.geteuid() == 0 else None
        self.env = dict(os.environ, LC_ALL="C")

    def _as_server_user(self) -> dict:
        if self.account is None:
            return {}
        return {"user": self.account.pw_uid, "group": self.account.pw_gid, "extra_groups": []}

    def run(self, program: str, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
        out = subprocess.run([str(self.bin / program), *args], env=self.env, cwd=self.folder, capture_output=True,
                             text=True, timeout=timeout, **self._as_server_user())
        if out.returncode != 0:
            raise RuntimeError(f"{program} {' '.join(args)} failed ({out.returncode}):\n{out.stdout[-2000:]}"
                               f"{out.stderr[-3000:]}\n{tail(self.log)}")
        return out

    def start(self) -> None:
        self.folder.chmod(0o700)
        if self.account is not None:
            os.chown(self.folder, self.account.pw_uid, self.account.pw_gid)
        self.run("initdb", "--pgdata", str(self.data), "--username=postgres", "--auth-local=trust",
                 "--auth-host=scram-sha-256", "--encoding=UTF8", "--locale=C", "--no-sync")
        log = open(self.log, "w")
        if self.account is not None:
            os.chown(self.log, self.account.pw_uid, self.account.pw_gid)
        # fsync off: a throw-away database; listen on 127.0.0.1 only, the socket in the test's folder.
        self.process = subprocess.Popen(
            [str(self.bin / "postgres"), "-D", str(self.data), "-h", "127.0.0.1", "-p", str(self.port),
             "-k", str(self.folder), "-c", "fsync=off", "-c", "full_page_writes=off"],
            env=self.env, cwd=self.folder, stdout=log, stderr=subprocess.STDOUT, **self._as_server_user())
        wait_for(lambda: subprocess.run([str(self.bin / "pg_isready"), "-q", "-h", "127.0.0.1", "-p", str(self.port)],
                                        env=self.env, timeout=30).returncode == 0,
                 "PostgreSQL accepting connections", 90, self.process, self.log)
        # As the README: a role of its own that owns the database, with a password, reached over TCP.
        self.run("psql", "-h", str(self.folder), "-p", str(self.port), "-U", "postgres", "-d", "postgres",
                 "-v", "ON_ERROR_STOP=1", "-c", f"CREATE ROLE mlflow LOGIN PASSWORD '{PASSWORD}'")
        self.run("createdb", "-h", str(self.folder), "-p", str(self.port), "-U", "postgres", "--owner=mlflow",
                 "mlflow")

    @property
    def uri(self) -> str:
        # The driver named: SQLAlchemy 2.1 reads a bare postgresql:// as psycopg 3, and psycopg2 is what is installed.
        return f"postgresql+psycopg2://mlflow:{PASSWORD}@127.0.0.1:{self.port}/mlflow"

    def stop(self) -> None:
        if self.process is not None:
            stop(self.process, signal.SIGINT)  # the postmaster's own PID: SIGINT is PostgreSQL's fast shutdown


def postgres_bin() -> Path | None:
    """The newest ``/usr/lib/postgresql/<version>/bin`` with the programs the tests use."""
    found = [Path(p).parent for p in glob.glob("/usr/lib/postgresql/*/bin/initdb")]
    found = [d for d in found if all((d / p).exists() for p in ("postgres", "psql", "createdb", "pg_isready"))]
    return max(found, key=lambda d: int(re.sub(r"\D", "", d.parent.name) or 0), default=None)


@pytest.fixture(scope="module")
def postgres():
    bin_dir = postgres_bin()
    if bin_dir is None:
        pytest.skip("no PostgreSQL here (no /usr/lib/postgresql/<version>/bin/initdb): apt-get install postgresql "
                    "(.ci/run does)")
    if os.geteuid() == 0:
        try:
            pwd.getpwnam("postgres")
        except KeyError:
            pytest.skip("PostgreSQL refuses to run as root and there is no postgres system user to run it as "
                        "(Debian's postgresql package creates it)")
    server = LocalPostgres(bin_dir, Path(tempfile.mkdtemp(prefix="bridge-pg-")))
    try:
        server.start()
        yield server
    finally:
        server.stop()
        shutil.rmtree(server.folder, ignore_errors=True)


# ---------------------------------------------------------------------------------------------- mlflow server

def healthy(url: str) -> bool:
    opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))  # 127.0.0.1, whatever *_proxy says
    try:
        with opener.open(f"{url}/health", timeout=5) as response:
            return response.status == 200
    except (urllib.error.URLError, OSError):
        return False


@pytest.fixture(scope="module")
def mlflow_server(postgres, tmp_path_factory):
    """``mlflow server`` on the PostgreSQL store, serving the artifacts itself: (its URL, its artifact folder)."""
    folder = tmp_path_factory.mktemp("mlflow-server")
    artifacts, log_path = folder / "artifacts", folder / "server.log"
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    mlflow = Path(sys.executable).with_name("mlflow")
    command = [str(mlflow)] if mlflow.exists() else [sys.executable, "-m", "mlflow"]
    log = open(log_path, "w")
    server = subprocess.Popen(
        [*command, "server", "--backend-store-uri", postgres.uri, "--serve-artifacts",
         "--artifacts-destination", str(artifacts), "--host", "127.0.0.1", "--port", str(port)],
        env=dict(os.environ, MLFLOW_DISABLE_TELEMETRY="true"), cwd=folder, stdout=log, stderr=subprocess.STDOUT,
        start_new_session=True)  # its own process group: the server's workers stop with it
    try:
        wait_for(lambda: healthy(url), f"mlflow server answering {url}/health", 240, server, log_path)
        yield url, artifacts, log_path
    finally:
        stop(server, signal.SIGTERM, group=True)


# ---------------------------------------------------------------------------------------------- the sweep

@pytest.mark.slow
def test_a_slurm_sweep_tracks_to_an_mlflow_server_on_postgresql_and_the_report_reads_it(
        slurm, mlflow_server, postgres, tmp_path, monkeypatch):  # noqa: F811  (slurm: the fixture imported above)
    import mlflow.pytorch
    import torch
    from mlflow.models import Model
    from mlflow.tracking import MlflowClient

    url, artifact_root, server_log = mlflow_server
    monkeypatch.setenv("MLFLOW_TRACKING_URI", url)  # for runs:/ URIs here (else a default ./mlflow.db)
    monkeypatch.setenv("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    monkeypatch.setenv("NO_PROXY", "127.0.0.1")  # the server is local, whatever *_proxy says
    work = tmp_path / "work"
    work.mkdir()
    sweep_dir = work / "sweep"
    env = dict(slurm.env, MLFLOW_TRACKING_URI=url, MLFLOW_DISABLE_TELEMETRY="true", MLFLOW_LOGGING_LEVEL="WARNING",
               PYTHONUNBUFFERED="1", NO_PROXY="127.0.0.1")
    command = [sys.executable, str(ROOT / "launch" / "rlhf.py"), "-m", "+experiment=quick", "seed=0,1", *TINY,
               "threads=1", f"hydra.sweep.dir={sweep_dir}", "hydra/launcher=slurm", "hydra.launcher.partition=cpu",
               "hydra.launcher.mem_gb=1", "hydra.launcher.timeout_min=10"]
    launcher_log = tmp_path / "launcher.log"

    def logs() -> str:
        return (f"\n{tail(launcher_log)}\n{job_logs(sweep_dir)[-6000:]}\n{tail(server_log)}\n"
                f"{tail(postgres.log)}")

    with open(launcher_log, "w") as log:
        launcher = subprocess.Popen(command, env=env, stdout=log, stderr=subprocess.STDOUT, cwd=work)
        try:
            launcher.wait(timeout=1200)
        except subprocess.TimeoutExpired:
            stop(launcher, signal.SIGTERM)  # its Slurm jobs go on: the slurm fixture cancels them at the end
            pytest.fail(f"the sweep did not end within 20 min:{logs()}")
    out = launcher_log.read_text()
    assert launcher.returncode == 0, logs()
    assert re.search(r"Slurm jobs \d+_0, \d+_1 submitted", out), logs()

    client = MlflowClient(url)
    parent_id = (sweep_dir / "mlflow_run_id").read_text().strip()
    parent = client.get_run(parent_id)
    assert parent.info.status == "FINISHED", logs()
    experiment = client.get_experiment_by_name("bridge-rlhf")
    assert experiment is not None and parent.info.experiment_id == experiment.experiment_id
    children = client.search_runs([experiment.experiment_id],
                                  filter_string=f"tags.mlflow.parentRunId = '{parent_id}'")
    assert sorted((r.data.tags["seed"], r.info.status) for r in children) == [("0", "FINISHED"), ("1", "FINISHED")], \
        logs()
    assert not (work / "outputs").exists(), logs()  # no job fell back to the default store (outputs/mlflow.db)

    downloads = tmp_path / "downloads"
    for run in children:
        run_id = run.info.run_id
        # Artifacts go through the server (--serve-artifacts) into its folder, not to a path the job wrote to.
        assert run.info.artifact_uri.startswith("mlflow-artifacts:"), run.info.artifact_uri
        artifacts = {a.path for a in client.list_artifacts(run_id)}
        assert {"preferences", "config", "reward_model"} <= artifacts, artifacts
        assert any(artifact_root.rglob(f"{run_id}/artifacts/preferences/*")), f"no preferences of {run_id} on the server"
        jsonl = Path(client.download_artifacts(run_id, "preferences/preferences.jsonl", str(downloads / run_id)))
        assert len(jsonl.read_text().splitlines()) == run.data.metrics["final/queries"] > 0
        models = {client.get_logged_model(o.model_id).name for o in run.outputs.model_outputs}
        assert models == {"policy", "reward_model"}, models
        # The README's model URI; MLflow resolves a run's logged model through the fluent API's store.
        policy_dir = Path(mlflow.artifacts.download_artifacts(f"runs:/{run_id}/policy",
                                                              dst_path=str(downloads / run_id / "policy")))
        assert (policy_dir / "MLmodel").exists(), sorted(p.name for p in policy_dir.iterdir())
        example = Model.load(str(policy_dir)).load_input_example(str(policy_dir))
        logits = mlflow.pytorch.load_model(str(policy_dir))(torch.from_numpy(example))
        assert logits.shape == (len(example), 6)  # the six directions

    report_dir = tmp_path / "report"
    report = subprocess.run([sys.executable, str(ROOT / "launch" / "report.py"), "--tracking-uri", url, "--parent",
                             parent_id, "--out", str(report_dir)], env=env, capture_output=True, text=True,
                            timeout=600, cwd=work)
    assert report.returncode == 0, report.stderr[-3000:] + tail(server_log)
    text = (report_dir / "report.md").read_text()
    assert re.search(r"^Runs: 2 from ", text, re.MULTILINE), text[:2000]
    table2 = re.split(r"\n#+ ", text.split("## Table 2", 1)[1], maxsplit=1)[0]  # up to the next heading
    seeds = re.findall(r"^\| (?!configuration )[^|]+ \| (\d+) \|", table2, re.MULTILINE)
    assert seeds == ["2"], table2  # one configuration, over both seeds
    assert {a.path for a in client.list_artifacts(parent_id, "report")} >= {"report/report.md"}
    assert not (work / "outputs").exists()
