"""Sweeps: the presets and launchers compose, the MLflow sweep callback (called directly, since Hydra turns its
exceptions into warnings), and real multiruns of a stand-in job (tests/sweep_app) with joblib and submitit."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from bridge.experiment import check_preset, config_tags
from bridge.tracking.sweep import MlflowSweepCallback

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"


@pytest.fixture(scope="module")
def tracking(tmp_path_factory):
    folder = tmp_path_factory.mktemp("mlflow")
    uri = f"sqlite:///{folder / 'mlflow.db'}"
    env = dict(os.environ, MLFLOW_TRACKING_URI=uri, MLFLOW_DISABLE_TELEMETRY="true", MLFLOW_LOGGING_LEVEL="WARNING")
    return {"uri": uri, "env": env, "client": MlflowClient(uri)}


@pytest.fixture
def compose_hydra(compose):
    """``compose_hydra(config_name, *overrides)``: the config with its ``hydra`` node, the current Hydra job's (as
    inside a task function; undone after the test)."""
    return lambda config_name, *overrides: compose(config_name, *overrides, hydra=True)


def test_the_table2_presets_compose_for_their_entry_points(compose_hydra):
    forward = compose_hydra("train", "+experiment=forward_rl")
    assert forward.reward == "linear" and forward.train.total_episodes == 41_000 and forward.entry_point == "train"
    for row, model, query in (("rlhf_linear", "Linear", "Random"), ("rlhf_disagreement", "Linear", "Disagreement"),
                              ("rlhf_cnn", "CNN", "Random")):
        cfg = compose_hydra("rlhf", f"+experiment={row}")
        assert cfg.reward_model.model._target_.endswith(f"{model}RewardModel")
        assert cfg.query._target_.endswith(f"{query}Query") and cfg.feedback._target_.endswith("SyntheticTeacher")
        assert cfg.schedule.total_queries == 400 and cfg.rlhf.policy_episodes == 1000  # the report's settings
    table2 = compose_hydra("rlhf", "+experiment=table2")
    assert dict(table2.hydra.sweeper.params) == {"experiment": "rlhf_linear,rlhf_disagreement,rlhf_cnn",
                                                 "seed": "0,1,2"}
    assert table2.hydra.callbacks.mlflow_sweep._target_ == "bridge.tracking.sweep.MlflowSweepCallback"


def test_the_cnn_presets_are_the_egocentric_cnn_reward_on_held_out_layouts_taught_by_theta_star_or_the_person(
        compose_hydra):
    for preset, friction, gaps, teacher in (("general_cnn", 0.7, [1, 2, 3, 4, 5, 6, 7], "SyntheticTeacher"),
                                            ("person_cnn", 0.7, [1, 2, 3, 4, 5, 6, 7], "PersonLikeTeacher"),
                                            ("person_cnn_towers", 0.4, [1, 2, 3, 4, 5], "PersonLikeTeacher")):
        cfg = compose_hydra("rlhf", f"+experiment={preset}", "seed=2")
        assert cfg.feedback._target_.endswith(teacher)
        assert cfg.reward_model.model._target_.endswith("CNNRewardModel")
        assert cfg.reward_model.model.network.view_radius == 13 and cfg.agent.name == "egocentric"
        assert cfg.sim.friction == friction and list(cfg.sim.gaps) == gaps and cfg.sim.gap_position == "random"
        assert set(cfg.final_eval) >= {"heldout", "layouts"}
        assert cfg.name == f"{preset.removesuffix('_towers')}-mu{friction}-seed2"
        # a success worth the same on every layout, fitted on every label
        trainer = cfg.reward_model.trainer
        assert cfg.reward_model.model.outcome == "added" and trainer.buffer >= cfg.schedule.total_queries
        assert trainer.outcome_lr > trainer.lr
        # rare endings labelled first; the critic's bound on the learned reward's scale, not θ*'s
        assert cfg.query._target_.endswith("OutcomeQuery") and cfg.agent.sac.target_lower_bound == "lowest_reward"


def test_the_launcher_presets_compose(compose_hydra):
    local = compose_hydra("rlhf", "hydra/launcher=workstation").hydra.launcher
    assert local._target_.endswith("JoblibLauncher") and local.n_jobs == 2
    slurm = compose_hydra("train", "hydra/launcher=slurm", "hydra.launcher.partition=cpu").hydra.launcher
    assert slurm._target_ == "hydra_plugins.bridge_rlhf.SlurmLauncher" and slurm.partition == "cpu"
    # What the default agent needs: its torch threads, and its peak memory with a full buffer (README, Launchers).
    assert slurm.cpus_per_task == 2 and slurm.mem_gb == 6 and slurm.max_num_timeout == 5
    one_thread = compose_hydra("rlhf", "hydra/launcher=slurm", "threads=1").hydra.launcher
    assert one_thread.cpus_per_task == 1


def test_a_preset_for_the_other_entry_point_is_refused_with_a_clear_message(compose_hydra):
    cfg = compose_hydra("rlhf", "+experiment=forward_rl")
    with pytest.raises(ValueError, match=r"^\+experiment=forward_rl: a preset for launch/train.py, not launch/rlhf.py$"):
        check_preset(cfg, "rlhf")
    check_preset(cfg, "train")


def test_the_overrides_tag_keeps_what_changes_a_run_and_drops_seed_groups_and_cosmetics(compose_hydra):
    cfg = compose_hydra("rlhf", "+experiment=rlhf_linear", "query=random", "seed=3", "name=x", "progress=false",
                        "feedback.mistake=0.1", "mlflow.experiment=e")
    tags = config_tags(cfg, "rlhf")
    assert tags["overrides"] == "feedback.mistake=0.1" and tags["seed"] == "3"
    assert tags["choice.experiment"] == "rlhf_linear" and tags["choice.query"] == "random"


def test_the_callback_creates_the_parent_run_and_terminates_it(tmp_path, tracking, compose_hydra):
    sweep_dir = tmp_path / "sweep"
    cfg = compose_hydra("rlhf", "+experiment=table2", f"mlflow.tracking_uri={tracking['uri']}",
                                 f"hydra.sweep.dir={sweep_dir}")
    callback = MlflowSweepCallback()
    callback.on_multirun_start(cfg)
    parent = tracking["client"].get_run(callback.run_id)
    assert (sweep_dir / "mlflow_run_id").read_text() == callback.run_id
    assert parent.info.status == "RUNNING" and parent.info.run_name == "sweep rlhf/table2 over experiment, seed sweep"
    assert parent.data.tags["sweep.role"] == "parent" and parent.data.tags["sweep"] == callback.run_id
    assert parent.data.tags["choice.experiment"] == "table2" and parent.data.tags["entry_point"] == "rlhf"
    assert tracking["client"].get_experiment(parent.info.experiment_id).name == "bridge-rlhf"
    callback.on_multirun_end(cfg)
    assert tracking["client"].get_run(callback.run_id).info.status == "FINISHED"

    again = MlflowSweepCallback()  # rerunning the same sweep folder continues its parent
    again.on_multirun_start(cfg)
    assert again.run_id == callback.run_id
    assert tracking["client"].get_run(again.run_id).info.status == "RUNNING"
    again._fail_if_open()  # what the atexit hook does when a job failed and Hydra skipped on_multirun_end
    assert tracking["client"].get_run(again.run_id).info.status == "FAILED"
    again.on_multirun_end(cfg)  # terminates once only
    assert tracking["client"].get_run(again.run_id).info.status == "FAILED"


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_launching_process_stopped_by_sigterm_or_ctrl_c_marks_the_parent_killed(tmp_path, tracking, signum,
                                                                                  compose_hydra):
    cfg = compose_hydra("train", f"mlflow.tracking_uri={tracking['uri']}", f"hydra.sweep.dir={tmp_path / 'sweep'}")
    before = signal.getsignal(signum)
    callback = MlflowSweepCallback()
    callback.on_multirun_start(cfg)
    try:
        with pytest.raises(KeyboardInterrupt, match=f"the sweep's launching process got {signum.name}"):
            os.kill(os.getpid(), signum)
            time.sleep(10)  # the handler runs in this thread, at the latest when the sleep is interrupted
    finally:
        callback._fail_if_open()  # what the atexit hook does once the KeyboardInterrupt ended the process
    parent = tracking["client"].get_run(callback.run_id)
    assert parent.info.status == "KILLED"
    assert parent.data.tags["choice.final_eval.report"] == "report"  # "eval@final_eval.report": no "@" in a tag
    assert signal.getsignal(signum) is before  # the launching process's own handlers are back


def test_the_callback_resets_what_a_reused_worker_carries_over(tmp_path, tracking, compose_hydra):
    import mlflow
    import numpy as np
    import torch

    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(3)
        mlflow.set_tracking_uri(tracking["uri"])
        mlflow.start_run()
        cfg = compose_hydra("rlhf", "seed=5", "threads=1")
        MlflowSweepCallback().on_job_start(cfg)
        assert torch.get_num_threads() == 1 and mlflow.active_run() is None
        first = (np.random.rand(), torch.rand(1).item())
        MlflowSweepCallback().on_job_start(cfg)
        assert (np.random.rand(), torch.rand(1).item()) == first
    finally:
        torch.set_num_threads(threads)
        while mlflow.active_run():
            mlflow.end_run()


def sweep(tmp_path, tracking, *overrides):
    command = [sys.executable, str(ROOT / "tests" / "sweep_app" / "job.py"), "-m", f"hydra.searchpath=[file://{CONF}]",
               f"hydra.sweep.dir={tmp_path / 'sweep'}", f"mlflow.experiment={tmp_path.name}", *overrides]
    out = subprocess.run(command, env=tracking["env"], capture_output=True, text=True, timeout=300, cwd=ROOT)
    parent_id = (tmp_path / "sweep" / "mlflow_run_id").read_text()
    client = tracking["client"]
    children = client.search_runs([client.get_experiment_by_name(tmp_path.name).experiment_id],
                                  filter_string=f"tags.mlflow.parentRunId = '{parent_id}'")
    return out, client.get_run(parent_id), children


def test_a_joblib_multirun_leaves_one_child_run_per_job_under_one_parent(tmp_path, tracking):
    out, parent, children = sweep(tmp_path, tracking, "seed=0,1,2", "hydra/launcher=workstation")
    assert out.returncode == 0, out.stderr[-3000:]
    assert parent.info.status == "FINISHED"
    assert sorted(r.data.tags["seed"] for r in children) == ["0", "1", "2"]
    assert all(r.info.status == "FINISHED" and r.data.tags["sweep"] == parent.info.run_id for r in children)
    jobs = [json.loads(p.read_text()) for p in sorted((tmp_path / "sweep").glob("*/job.json"))]
    assert len(jobs) == 3 and len({j["pid"] for j in jobs}) < 3  # two workers for three jobs: one was reused
    assert all(j["threads"] == 1 and not j["fluent_run"] for j in jobs)  # ... and started clean
    assert {j["run_id"] for j in jobs} == {r.info.run_id for r in children}


def test_submitits_local_executor_runs_a_sweep_and_a_failed_job_fails_the_parent(tmp_path, tracking):
    out, parent, children = sweep(tmp_path, tracking, "seed=0,1", "fail_on_seed=1", "hydra/launcher=submitit_local")
    assert out.returncode != 0 and "fails on purpose" in out.stderr
    assert parent.info.status == "FAILED"  # not left RUNNING: Hydra skips on_multirun_end after a failed job
    assert [(r.data.tags["seed"], r.info.status) for r in children] == [("0", "FINISHED")]
