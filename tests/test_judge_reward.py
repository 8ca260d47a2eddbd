"""launch/judge_reward.py end to end: a tiny RLHF run, then its learned reward judged on every episode of its tasks."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def judge(run_dir: Path, env: dict, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "launch" / "judge_reward.py"), str(run_dir), *args], env=env,
                          capture_output=True, text=True, timeout=600, cwd=ROOT)


def test_a_runs_reward_is_judged_per_gap_logged_into_its_run_and_bad_input_is_one_line(tmp_path):
    env = dict(os.environ, MLFLOW_TRACKING_URI=f"sqlite:///{tmp_path / 'mlflow.db'}", MLFLOW_DISABLE_TELEMETRY="true",
               MLFLOW_LOGGING_LEVEL="WARNING")
    run_dir = tmp_path / "run"
    trained = subprocess.run([sys.executable, str(ROOT / "launch" / "rlhf.py"), f"hydra.run.dir={run_dir}",
                              "+debug=rlhf"], env=env, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert trained.returncode == 0, trained.stderr[-3000:]

    out = judge(run_dir, env, "--pictures", "8")
    assert out.returncode == 0, out.stderr[-3000:]
    table = out.stdout.split("judged on every episode of 2 tasks (γ 0.9):\n", 1)[1].splitlines()
    assert table[0].split()[:4] == ["part", "gap", "tasks", "bridged"]
    assert [line.split()[:3] for line in table[1:3]] == [["train", "1", "1"], ["train", "2", "1"]]
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=env["MLFLOW_TRACKING_URI"])
    (run_,) = client.search_runs([client.get_experiment_by_name("bridge-rlhf").experiment_id])
    assert run_.info.status == "FINISHED"  # put back as it was
    logged = run_.data.metrics
    assert set(logged) >= {"final/reward_exact/train_success", "final/reward_exact/train_regret",
                           "final/reward_exact/train_success_gap1", "final/reward_exact/train_tau_gap2"}
    assert 0.0 <= logged["final/reward_exact/train_success"] <= 1.0 and logged["final/reward_exact/train_regret"] >= 0
    # A picture for each task whose learned optimum is not θ*'s (its name says which task).
    pictures = {p.name for p in run_dir.glob("reward_exact/*.png")}
    assert pictures <= {"gap1_x14_mu0.7.png", "gap2_x14_mu0.7.png"}

    for args, message in ((("--part", "heldout"), "the run's task holds nothing out"),):
        refused = judge(run_dir, env, *args)
        assert refused.returncode == 2 and refused.stderr.strip().count("\n") == 0, refused.stderr
        assert message in refused.stderr
    missing = judge(tmp_path / "nothing", env)
    assert missing.returncode == 2 and missing.stderr.strip() == f"judge_reward.py: error: no run folder {tmp_path / 'nothing'}"
