"""launch/reward_only.py end to end: a tiny run logs the judge at every budget, records its pool, resumes from it,
and a setting the mode cannot honour is refused in one line before any run exists."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def launch(env: dict, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "launch" / "reward_only.py"), *args, "+debug=reward_only"],
                          env=env, capture_output=True, text=True, timeout=600, cwd=ROOT)


def test_a_tiny_reward_only_run_is_judged_at_every_budget_resumes_from_its_pool_and_refuses_in_one_line(tmp_path):
    from mlflow.tracking import MlflowClient

    env = dict(os.environ, MLFLOW_TRACKING_URI=f"sqlite:///{tmp_path / 'mlflow.db'}", MLFLOW_DISABLE_TELEMETRY="true",
               MLFLOW_LOGGING_LEVEL="WARNING", BRIDGE_CACHE_DIR=str(tmp_path / "cache"))
    run_dir = tmp_path / "run"
    first = launch(env, f"hydra.run.dir={run_dir}", "query=idrl", "reward_model.ensemble_size=3")
    assert first.returncode == 0, first.stderr[-3000:]
    assert "8 labels from a pool of 60 episodes" in first.stdout
    client = MlflowClient(tracking_uri=env["MLFLOW_TRACKING_URI"])
    experiment = client.get_experiment_by_name("bridge-reward-only").experiment_id
    (run,) = client.search_runs([experiment])
    assert run.info.status == "FINISHED" and run.data.tags["entry_point"] == "reward_only"
    judged = client.get_metric_history(run.info.run_id, "reward_exact/train_success")
    assert sorted(m.step for m in judged) == [4, 8] and all(0 <= m.value <= 1 for m in judged)
    assert run.data.metrics["pool/episodes"] == 60 and run.data.metrics["labels/used"] == 8
    assert {a.path for a in client.list_artifacts(run.info.run_id)} >= {"pool", "preferences", "reward_model"}
    pool = (run_dir / "pool.jsonl").read_text()

    (tmp_path / "cache" / "pools").rename(tmp_path / "cache" / "elsewhere")  # no cached pool any more: only the run's
    again = launch(env, f"hydra.run.dir={run_dir}", "query=idrl", "reward_model.ensemble_size=3")
    assert again.returncode == 0, again.stderr[-3000:]
    logged = again.stdout + again.stderr
    assert "the 60 recorded episodes of" in logged and "forward RL on θ*" not in logged
    assert (run_dir / "pool.jsonl").read_text() == pool and len(client.search_runs([experiment])) == 1

    for args, key in ((("reward_model.trainer.buffer=5",), "reward_model.trainer.buffer=5: allowed: ≥ the last"),
                      (("feedback=human",), "feedback=human: allowed: synthetic or person"),
                      (("query=idrl", "reward_model.ensemble_size=1"), "reward_model.ensemble_size=1: allowed: ≥ 2"),
                      (("reward_only.budgets=[8,4]",), "reward_only.budgets=[8, 4]: allowed: increasing")):
        refused = launch(env, f"hydra.run.dir={tmp_path / 'refused'}", *args)
        assert refused.returncode == 2 and refused.stderr.strip().count("\n") == 0, refused.stderr
        assert key in refused.stderr, refused.stderr
    assert len(client.search_runs([experiment])) == 1  # no run for a refused setting
