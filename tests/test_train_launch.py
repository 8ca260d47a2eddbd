"""launch/train.py end to end: a subprocess with tiny overrides, MLflow contents, and resume after a kill."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TINY = ["+debug=train"]  # conf/debug/train.yaml: a run of seconds


@pytest.fixture(scope="module")
def mlflow_env(tmp_path_factory):
    folder = tmp_path_factory.mktemp("mlflow")
    env = dict(os.environ, MLFLOW_TRACKING_URI=f"sqlite:///{folder / 'mlflow.db'}",
               MLFLOW_DISABLE_TELEMETRY="true", MLFLOW_LOGGING_LEVEL="WARNING", PYTHONUNBUFFERED="1")
    return env


def train_command(run_dir, *overrides):
    return [sys.executable, str(ROOT / "launch" / "train.py"), *TINY, f"hydra.run.dir={run_dir}", *overrides]


def runs_of(env, experiment="bridge-forward-rl"):
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=env["MLFLOW_TRACKING_URI"])
    exp = client.get_experiment_by_name(experiment)
    return client, client.search_runs([exp.experiment_id])


def test_train_logs_metrics_params_tags_and_artifacts(tmp_path, mlflow_env):
    run_dir = tmp_path / "run"
    out = subprocess.run(
        train_command(run_dir, "train.total_frames=256", "train.eval_every=128", "train.stop_at_success=null",
                      "name=logged", "seed=3"),
        env=mlflow_env, capture_output=True, text=True, timeout=600, cwd=ROOT,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert "report: success per gap" in out.stdout and "sampled: success per gap" in out.stdout
    client, runs = runs_of(mlflow_env)
    run = next(r for r in runs if r.info.run_name == "logged")
    assert run.info.status == "FINISHED"
    assert run.data.params["agent.sac.gamma"] == "0.9" and run.data.params["envs"] == "4"
    assert run.data.tags["choice.agent"] == "fast" and run.data.tags["seed"] == "3"
    metrics = run.data.metrics
    for key in ("probe/success_gap1", "probe/success_gap2", "final/success_mean", "final/return_mean",
                "final/distinct_gap1", "final/success_by_gap", "final/sampled/success_gap1", "summary/success",
                "train/frames_per_second", "train/loss_qvalue", "train/alpha", "train/entropy"):
        assert key in metrics, key
    assert metrics["final/frames"] == 256
    assert len(client.get_metric_history(run.info.run_id, "probe/success_gap1")) == 2  # at 128 and 256
    # The report protocol on the gap at the right, greedy: one construction per gap, however often replayed.
    assert metrics["final/distinct_gap1"] == 1 and "summary/cosine" not in metrics  # forward RL: no learned reward
    artifacts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert {"constructions", "checkpoint", "config"} <= artifacts
    pictures = {Path(a.path).name for a in client.list_artifacts(run.info.run_id, "constructions")}
    assert {"report_gap1.png", "report_gap1.gif", "report_gap2.png", "sampled_gap1.png"} <= pictures

    # launch/evaluate.py judges the checkpointed policy with another protocol and logs into the same run.
    evaluated = evaluate_command(run_dir, mlflow_env, "eval=sampled", "eval.episodes_per_gap=5")
    assert evaluated.returncode == 0, evaluated.stderr[-3000:]
    assert "sampled: gap  success [95 % interval]" in evaluated.stdout
    run = client.get_run(run.info.run_id)
    assert run.info.status == "FINISHED" and run.data.metrics["final/sampled/distinct_gap1"] >= 1
    assert (run_dir / "evaluation" / "sampled" / "sampled_gap1.png").exists()
    assert any(a.path.startswith("evaluation") for a in client.list_artifacts(run.info.run_id))
    nothing_held_out = evaluate_command(run_dir, mlflow_env, "eval=heldout")
    assert nothing_held_out.returncode != 0 and "needs a task with a held-out part" in nothing_held_out.stderr
    unknown = evaluate_command(run_dir, mlflow_env, "eval=bogus")
    assert unknown.returncode != 0 and "eval/bogus" in unknown.stderr and "heldout" in unknown.stderr
    missing = evaluate_command(tmp_path / "nowhere", mlflow_env)
    assert missing.returncode != 0 and "no run folder" in missing.stderr
    (tmp_path / "fresh" / ".hydra").mkdir(parents=True)
    (tmp_path / "fresh" / ".hydra" / "config.yaml").write_text((run_dir / ".hydra" / "config.yaml").read_text())
    untrained = evaluate_command(tmp_path / "fresh", mlflow_env)
    assert untrained.returncode != 0 and "has no checkpoint" in untrained.stderr

    # The same command again: a finished run has nothing to do; one killed during its final evaluation
    # evaluates again (without training again) and finishes.
    command = train_command(run_dir, "train.total_frames=256", "train.eval_every=128", "train.stop_at_success=null",
                            "name=logged", "seed=3")
    again = subprocess.run(command, env=mlflow_env, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert again.returncode == 0 and "is complete (256 transitions, its budget is spent); nothing to do" in again.stdout
    client.set_terminated(run.info.run_id, status="KILLED")
    evaluated_again = subprocess.run(command, env=mlflow_env, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert evaluated_again.returncode == 0, evaluated_again.stderr[-3000:]
    assert "report: success per gap" in evaluated_again.stdout and "256 transitions" in evaluated_again.stdout
    assert client.get_run(run.info.run_id).info.status == "FINISHED"


def evaluate_command(run_dir, env, *overrides):
    return subprocess.run([sys.executable, str(ROOT / "launch" / "evaluate.py"), f"run_dir={run_dir}", *overrides],
                          env=env, capture_output=True, text=True, timeout=600, cwd=ROOT)


@pytest.mark.parametrize("signum", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_a_killed_run_resumes_with_the_same_command_and_mlflow_run(tmp_path, mlflow_env, signum):
    run_dir = tmp_path / "run"
    name = f"killed-{signal.Signals(signum).name}"
    cmd = train_command(run_dir, "train.total_frames=1536", "train.eval_every=0", "train.checkpoint_every=128",
                        "train.stop_at_success=null", f"name={name}")
    proc = subprocess.Popen(cmd, env=mlflow_env, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    checkpoint = run_dir / "checkpoint" / "checkpoint.pt"
    deadline = time.time() + 300
    while not checkpoint.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.2)
    assert checkpoint.exists(), "no checkpoint was written"
    proc.send_signal(signum)
    assert proc.wait(timeout=120) != 0
    if signum == signal.SIGTERM:  # unwound as Ctrl-C is: the run is closed, not left RUNNING
        client, runs = runs_of(mlflow_env)
        assert [r.info.status for r in runs if r.info.run_name == name] == ["KILLED"]

    import torch

    saved = torch.load(checkpoint, weights_only=False)["progress"]["frames"]
    assert 0 < saved < 1536
    out = subprocess.run(cmd, env=mlflow_env, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    assert f"resuming {run_dir.resolve()} at {saved} transitions" in out.stdout + out.stderr
    client, runs = runs_of(mlflow_env)
    killed = [r for r in runs if r.info.run_name == name]
    assert len(killed) == 1  # the same MLflow run continued
    run = killed[0]
    assert run.info.status == "FINISHED" and run.data.metrics["final/frames"] == 1536
    steps = [m.step for m in client.get_metric_history(run.info.run_id, "train/frames_per_second")]
    assert max(steps) == 1536 and min(steps) <= saved


def test_a_bad_override_names_the_key_or_the_allowed_values(tmp_path, mlflow_env):
    bad_group = subprocess.run(train_command(tmp_path / "a", "agent=huge"), env=mlflow_env,
                               capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert bad_group.returncode != 0
    assert "agent/huge" in bad_group.stderr and "fast" in bad_group.stderr and "paper" in bad_group.stderr
    bad_key = subprocess.run(train_command(tmp_path / "b", "train.total_framez=3"), env=mlflow_env,
                             capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert bad_key.returncode != 0 and "total_framez" in bad_key.stderr
    bad_reward = subprocess.run(train_command(tmp_path / "c", "reward=sparse"), env=mlflow_env,
                                capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert bad_reward.returncode != 0 and "allowed: one of linear, modular" in bad_reward.stderr


@pytest.mark.parametrize("error,status", [(RuntimeError, "FAILED"), (KeyboardInterrupt, "KILLED")])
def test_an_exception_closes_the_mlflow_run_as_failed_or_killed(tmp_path, mlflow_env, error, status):
    from bridge.tracking import MlflowRun

    run = MlflowRun("bridge-tests", tmp_path / "run", mlflow_env["MLFLOW_TRACKING_URI"], run_name="boom")
    with pytest.raises(error):
        with run.marking_failures():
            raise error()
    assert run.client.get_run(run.run_id).info.status == status


def test_a_continued_run_drops_what_stopped_it_before_and_still_groups_with_its_configuration(tmp_path, mlflow_env):
    from bridge.tracking import MlflowRun
    from bridge.tracking.runs import configuration_tags

    run = MlflowRun("bridge-tests", tmp_path / "run", mlflow_env["MLFLOW_TRACKING_URI"], run_name="stopped")
    with pytest.raises(KeyboardInterrupt):
        with run.marking_failures():
            raise KeyboardInterrupt("stopped by Ctrl-C")
    tags = run.client.get_run(run.run_id).data.tags
    assert "KeyboardInterrupt" in tags["error"] and "error" not in configuration_tags(tags)
    again = MlflowRun("bridge-tests", tmp_path / "run", mlflow_env["MLFLOW_TRACKING_URI"])
    assert again.run_id == run.run_id and "error" not in again.client.get_run(run.run_id).data.tags
    again.finish()


def test_jobs_started_together_on_a_new_database_all_open_their_runs(tmp_path):
    """Without the store's lock, one of two jobs opening a new sqlite store at once failed while MLflow created
    its tables (reproduced in three tries of three)."""
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    script = ("import sys; from pathlib import Path; from bridge.tracking import MlflowRun; "
              "MlflowRun('together', Path(sys.argv[1]), sys.argv[2]); print('opened')")
    env = {**os.environ, "MLFLOW_TRACKING_URI": uri}
    jobs = [subprocess.Popen([sys.executable, "-c", script, str(tmp_path / f"job{i}"), uri], env=env, cwd=ROOT,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for i in range(3)]
    results = [job.communicate(timeout=180) for job in jobs]
    assert [job.returncode for job in jobs] == [0, 0, 0], [err[-800:] for _, err in results]
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    experiment = client.get_experiment_by_name("together")
    assert len(client.search_runs([experiment.experiment_id])) == 3
