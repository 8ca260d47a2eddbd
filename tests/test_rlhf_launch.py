"""launch/rlhf.py end to end: a subprocess with tiny overrides into a temporary MLflow store."""

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TINY = ["+debug=rlhf"]  # conf/debug/rlhf.yaml: a run of seconds (after any +experiment=..., so that it shrinks it)


def run(tmp_path, *overrides):
    env = dict(os.environ, MLFLOW_TRACKING_URI=f"sqlite:///{tmp_path / 'mlflow.db'}", MLFLOW_DISABLE_TELEMETRY="true",
               MLFLOW_LOGGING_LEVEL="WARNING")
    cmd = [sys.executable, str(ROOT / "launch" / "rlhf.py"), f"hydra.run.dir={tmp_path / 'run'}", *overrides, *TINY]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600, cwd=ROOT), env


def test_rlhf_logs_coefficients_per_round_and_the_final_evaluation(tmp_path):
    started = time.perf_counter()
    out, env = run(tmp_path, "query=disagreement", "feedback.mistake=0.1", "name=smoke")
    minutes = (time.perf_counter() - started) / 60
    assert out.returncode == 0, out.stderr[-3000:]
    assert "comparisons" in out.stdout and "w = (" in out.stdout
    from bridge.benchmarks.rlhf_runs import SUMMARY, phases, sameness  # what benchmarks/bench_rlhf.py reads of a run

    found = SUMMARY.search(out.stdout)
    assert found and int(found["queries"]) == 12 and len(found["success"].split()) == 2
    rounds, final = phases(env["MLFLOW_TRACKING_URI"])
    assert 0 < rounds and 0 < final and rounds + final < minutes  # parts of the run's wall-clock
    assert sameness(env["MLFLOW_TRACKING_URI"], env["MLFLOW_TRACKING_URI"]).startswith("the same run bit for bit")
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=env["MLFLOW_TRACKING_URI"])
    exp = client.get_experiment_by_name("bridge-rlhf")
    (run_,) = client.search_runs([exp.experiment_id])
    assert run_.info.status == "FINISHED" and run_.data.tags["choice.query"] == "disagreement"
    assert run_.data.params["feedback.mistake"] == "0.1" and run_.data.params["schedule.counts"] == "[1, 7, 4]"
    for name in ("action", "closer", "success", "failure", "sides", "opposing"):
        history = client.get_metric_history(run_.info.run_id, f"reward/w_{name}")
        assert [m.step for m in history] == [0, 1, 2]
    w = [run_.data.metrics[f"final/w_{n}"] for n in ("action", "closer", "success", "failure", "sides", "opposing")]
    # The report's normalisation gives each member zero mean and the norm of θ*; the ensemble shows their mean.
    assert abs(sum(w)) < 1e-4 and 0 < sum(v * v for v in w) ** 0.5 <= 5.404 + 1e-3
    for key in ("reward/cosine_theta", "reward/heldout_accuracy", "queries/total", "policy/sampled_return",
                "policy/greedy_success_gap1", "final/success_mean", "final/return_mean"):
        assert key in run_.data.metrics, key
    artifacts = {a.path for a in client.list_artifacts(run_.info.run_id)}
    assert {"preferences", "pairs", "constructions", "reward_model", "config"} <= artifacts
    log = (tmp_path / "run" / "preferences.jsonl").read_text().splitlines()
    assert len(log) == int(run_.data.metrics["final/queries"]) > 0


def test_rlhf_bad_overrides_name_the_key_and_allowed_values(tmp_path):
    bad_query, _ = run(tmp_path, "query=greedy")
    assert bad_query.returncode != 0 and "query/greedy" in bad_query.stderr and "disagreement" in bad_query.stderr
    bad_mistake, _ = run(tmp_path, "feedback.mistake=2")
    # feedback's schema types the value (2 → 2.0) before the rule refuses it
    assert bad_mistake.returncode != 0 and re.search(r"error: feedback\.mistake=2(\.0)?: allowed: a number in \[0, 1\]",
                                                     bad_mistake.stderr)
    bad_norm, _ = run(tmp_path, "reward_model.model.normalisation=unit")
    assert bad_norm.returncode != 0 and "error: reward_model.model.normalisation=unit: allowed: one of report, ball, none" in bad_norm.stderr
    bad_init, _ = run(tmp_path, "reward_model.trainer.init=restart")
    assert bad_init.returncode != 0 and "error: reward_model.trainer.init=restart: allowed: one of continue, fresh" in bad_init.stderr
    bad_patience, _ = run(tmp_path, "final_train.patience=0")
    assert bad_patience.returncode != 0 and "error: final_train.patience=0: allowed: an integer ≥ 1 or null" in bad_patience.stderr
    # Not a number at all: refused by final_train's schema (TrainConfig's) when Hydra composes, naming the key.
    ill_typed, _ = run(tmp_path, "final_train.patience=soon")
    assert ill_typed.returncode != 0 and "full_key: final_train.patience" in ill_typed.stderr and "'soon'" in ill_typed.stderr


def test_a_run_folder_refuses_to_continue_with_other_settings(tmp_path):
    import pytest
    from omegaconf import OmegaConf

    from bridge.experiment import check_resumed_config

    cfg = OmegaConf.create({"seed": 0, "schedule": {"rounds": 5}, "progress": True, "train": {"total_frames": 10}})
    check_resumed_config(cfg, tmp_path)  # first start: remembered
    check_resumed_config(OmegaConf.merge(cfg, {"schedule": {"rounds": 6}}), tmp_path)  # no checkpoint yet: fine
    check_resumed_config(cfg, tmp_path)
    (tmp_path / "checkpoint").mkdir()
    check_resumed_config(OmegaConf.merge(cfg, {"progress": False, "train": {"total_frames": 99}}), tmp_path)
    check_resumed_config(OmegaConf.merge(cfg, {"entry_point": "rlhf", "rlhf": {"checkpoint_every": 5}}), tmp_path)
    check_resumed_config(OmegaConf.merge(cfg, {"final_train": {"eval_episodes": 20}}), tmp_path)  # a resumable change
    with pytest.raises(ValueError, match=r"schedule.rounds: 5 → 7\); rerunning continues a run"):
        check_resumed_config(OmegaConf.merge(cfg, {"schedule": {"rounds": 7}}), tmp_path)


def test_a_run_started_before_a_setting_existed_goes_on_with_the_value_it_had(tmp_path):
    import pytest
    from omegaconf import OmegaConf

    from bridge.experiment import check_resumed_config

    before = OmegaConf.create({"seed": 0, "reward_model": {"trainer": {"lr": 3e-5}}})
    check_resumed_config(before, tmp_path)
    (tmp_path / "checkpoint").mkdir()
    check_resumed_config(OmegaConf.merge(before, {"reward_model": {"model": {"outcome": "joined"}}}), tmp_path)
    with pytest.raises(ValueError, match=r"reward_model.model.outcome: joined → added"):
        check_resumed_config(OmegaConf.merge(before, {"reward_model": {"model": {"outcome": "added"}}}), tmp_path)


def test_rlhf_with_the_person_like_teacher_and_random_layouts_logs_its_metrics(tmp_path, capsys):
    out, env = run(tmp_path, "feedback=person", "sim.gap_position=random", "sim.heldout_fraction=0.25",
                   "+eval@final_eval.heldout=heldout", "name=person")
    assert out.returncode == 0, out.stderr[-3000:]
    assert "heldout: success per gap" in out.stdout
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=env["MLFLOW_TRACKING_URI"])
    (run_,) = client.search_runs([client.get_experiment_by_name("bridge-rlhf").experiment_id])
    assert run_.data.tags["choice.feedback"] == "person" and run_.data.tags["choice.final_eval.heldout"] == "heldout"
    for key in ("reward/cosine_theta", "final/heldout/success_gap1", "final/heldout/distinct_gap2",
                "final/success_by_gap", "summary/success", "summary/heldout_success", "summary/labels"):
        assert key in run_.data.metrics, key
    sources = {line.split('"source": "')[1].split('"')[0]
               for line in (tmp_path / "run" / "preferences.jsonl").read_text().splitlines()}
    assert sources == {"person-like"}
    audit = subprocess.run([sys.executable, str(ROOT / "launch" / "audit_reward.py"), str(tmp_path / "run")],
                           capture_output=True, text=True, timeout=600, cwd=ROOT)  # is it the reward or the policy?
    assert audit.returncode == 0, audit.stderr[-3000:]
    lines = audit.stdout.splitlines()
    assert lines[0].startswith("run, its learned reward:"), lines[0]
    assert any(line.startswith("train ") for line in lines) and any(line.startswith("heldout ") for line in lines)
    assert "bridgeable layouts; on" in lines[-1] and lines[-2].startswith("labels: episodes on ")
    script = [sys.executable, str(ROOT / "launch" / "audit_reward.py"), str(tmp_path / "run")]
    (tmp_path / "run" / "reward_model.pt").rename(tmp_path / "reward_model.pt")  # as if the run were still going
    going = subprocess.run(script, capture_output=True, text=True, timeout=600, cwd=ROOT)
    (tmp_path / "reward_model.pt").rename(tmp_path / "run" / "reward_model.pt")
    assert going.returncode == 0, going.stderr[-3000:]
    assert going.stdout.splitlines()[0].startswith("run, not finished: the reward and policy of its last checkpoint, after its ")
    assert going.stdout.splitlines()[1:] == lines[1:]  # the last checkpoint holds the final reward and policy
    refit = subprocess.run(script + ["--refit", "first:8", "--sampled", "2", "reward_model.trainer.epochs=5"],
                           capture_output=True, text=True, timeout=600, cwd=ROOT)  # what would another fit learn?
    assert refit.returncode == 0, refit.stderr[-3000:]
    assert "a reward refitted on 8 of its labels (first:8, reward_model.trainer.epochs=5), 5 epochs" in refit.stdout
    assert len(refit.stdout.splitlines()) == len(lines) + (1 if "sampled episodes:" in refit.stdout else 0)
    fresh = subprocess.run(script + ["--new-policy", "final_train.total_episodes=12"], capture_output=True, text=True,
                           timeout=600, cwd=ROOT)  # what does the run's reward teach a new agent?
    assert fresh.returncode == 0, fresh.stderr[-3000:]
    assert "its learned reward; the policy a new agent (seed 0) learned from it alone: " in fresh.stdout
    probes = [line for line in fresh.stdout.splitlines() if line.startswith("  new policy, probe at ")]
    assert probes and len(fresh.stdout.splitlines()) == len(lines) + len(probes)  # a line per probe, then the audit
    # Bad input, in this process (the same main as the command line; a process each would only add start-ups).
    import importlib.util

    import torch

    spec = importlib.util.spec_from_file_location("audit_reward_cli", ROOT / "launch" / "audit_reward.py")
    audit_cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(audit_cli)
    threads = torch.get_num_threads()
    for bad, message in ((["--refit", "first:8", "reward_model.model.nope=1"], "the run's config has no reward_model.model.nope"),
                         (["reward_model.trainer.epochs=5"], "overrides change a refit or a new policy's training: add --refit"),
                         (["--refit", "first:99"], "--refit first:99, but the run has 12 labels"),
                         (["--refit", "middle:3"], "expected first:N, last:N or all")):
        with pytest.raises(SystemExit) as stopped:
            audit_cli.main([str(tmp_path / "run"), *bad])
        said = capsys.readouterr().err + (stopped.value.code if isinstance(stopped.value.code, str) else "")
        assert stopped.value.code != 0 and message in said, (bad, said[-2000:])
    torch.set_num_threads(threads)


def test_the_audit_names_where_an_unfinished_runs_checkpoint_stands():
    from bridge.tracking.run_folders import checkpoint_stage

    between = {"next_round": 7, "frames": 5000, "finished": False, "stopped": None}
    assert checkpoint_stage(between, 21) == "the reward and policy of its last checkpoint, after 7 of 21 rounds, 5000 transitions"
    inside = dict(between, stopped={"stage": 7, "progress": {"episodes": 120, "frames": 900}})
    assert checkpoint_stage(inside, 21).endswith("120 episodes into round 7's policy training (21 rounds), 5900 transitions")
    final = dict(between, next_round=21, stopped={"stage": 21, "progress": {"episodes": 3851, "frames": 30000}})
    assert "3851 episodes into the final training (21 rounds), 35000 transitions" in checkpoint_stage(final, 21)
    assert "after its 21 rounds and its final training" in checkpoint_stage(dict(between, finished=True), 21)
