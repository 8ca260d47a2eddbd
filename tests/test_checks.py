"""Settings refused before any work: one line naming the key, the value and what is allowed; no run left behind.

In-process tests compose each entry point's config as Hydra does and call :func:`check_before_work`; the
end-to-end ones start the real entry points in a fresh folder with ``MLFLOW_TRACKING_URI`` exported and check the
exit status, the one-line message, and that no MLflow run (or store) was created.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient
from omegaconf import OmegaConf

from bridge.checks import ConfigError, check_before_work, check_values
from bridge.rules import list_of, number, whole
from bridge.tracking.mlflow_run import MlflowRun
from composing import job

ROOT = Path(__file__).resolve().parents[1]
ENTRY_POINTS = ["rlhf", "train", "simulate", "solve", "label", "towers_map", "evaluate"]


@pytest.fixture
def composed(compose):
    """``composed(entry_point, *overrides)``: the job config, with Hydra's runtime set (as inside the job)."""
    return lambda entry_point, *overrides: job(compose(entry_point, *overrides, hydra=True))


@pytest.fixture
def refusal(composed):
    """``refusal(entry_point, *overrides)``: the ConfigError that check_before_work raises."""
    def refused(entry_point: str, *overrides: str) -> ConfigError:
        cfg = composed(entry_point, *overrides)
        with pytest.raises(ConfigError) as caught:
            check_before_work(cfg, entry_point)
        return caught.value

    return refused


def test_rules_say_what_they_allow():
    assert whole(1).accepts(3) and not whole(1).accepts(0) and not whole(1).accepts(True) and not whole(1).accepts("3")
    assert number(0, 1, low_open=True).accepts(1) and not number(0, 1, low_open=True).accepts(0)
    assert not number().accepts(float("nan")) and number(optional=True).accepts(None)
    assert list_of(whole(1)).accepts([1, 2]) and not list_of(whole(1)).accepts(3) and not list_of(whole(1)).accepts([])
    with pytest.raises(ConfigError, match=r"^a\.b=-1: allowed: an integer ≥ 0$"):
        check_values({"a": {"b": -1}}, {"a.b": whole(0)})
    with pytest.raises(ConfigError, match=r"^final_eval\.x\.episodes_per_gap=0: "):
        check_values({"final_eval": {"x": {"episodes_per_gap": 0}}}, {"final_eval.*.episodes_per_gap": whole(1)})


@pytest.mark.parametrize("entry_point", ENTRY_POINTS)
def test_every_default_passes(entry_point, composed):
    overrides = {"label": ["run_dir=x"], "evaluate": ["run_dir=x"]}.get(entry_point, [])
    check_before_work(composed(entry_point, *overrides), entry_point)


@pytest.mark.parametrize("preset", sorted(p.stem for p in (ROOT / "conf" / "experiment").glob("*.yaml")))
def test_every_preset_passes(preset, composed):
    entry_point = OmegaConf.load(ROOT / "conf" / "experiment" / f"{preset}.yaml").get("entry_point", "rlhf")
    check_before_work(composed(entry_point, f"+experiment={preset}"), entry_point)


@pytest.mark.parametrize("entry_point, overrides, key", [
    ("rlhf", ["agent.sac.gamma=2"], "agent.sac.gamma"),
    ("rlhf", ["schedule.total_queries=-5"], "schedule.total_queries"),
    ("rlhf", ["seed=abc"], "seed"),
    ("rlhf", ["threads=0"], "threads"),
    ("rlhf", ["envs=0"], "envs"),
    ("rlhf", ["reward_model.trainer.batch_size=0"], "reward_model.trainer.batch_size"),
    ("rlhf", ["reward_model.trainer.init=restart"], "reward_model.trainer.init"),
    ("rlhf", ["reward_model.trainer.lr=2"], "reward_model.trainer.lr"),
    ("rlhf", ["final_train.total_episodes=0"], "final_train.total_episodes"),
    ("rlhf", ["final_train.patience=0"], "final_train.patience"),
    ("rlhf", ["feedback.mistake=2"], "feedback.mistake"),
    ("rlhf", ["feedback=human", "feedback.port=70000"], "feedback.port"),
    ("rlhf", ["query=disagreement", "reward_model.ensemble_size=1"], "reward_model.ensemble_size"),
    ("rlhf", ["reward_model.ensemble_size=0"], "reward_model.ensemble_size"),
    ("rlhf", ["schedule.kind=foo"], "schedule.kind"),
    ("rlhf", ["sim.friction=-1"], "sim.friction"),
    ("rlhf", ["device=tpu"], "device"),
    ("rlhf", ["+experiment=forward_rl"], "+experiment"),
    ("rlhf", ["+experiment=quick", "~eval@final_eval.sampled"], "final_eval.sampled"),
    ("train", ["train.total_frames=-5"], "train.total_frames"),
    ("train", ["train.stop_at_success=2"], "train.stop_at_success"),
    ("train", ["train.eval_every=-1"], "train.eval_every"),
    ("train", ["reward=modularr"], "reward"),
    ("simulate", ["episodes=-3"], "episodes"),
    ("simulate", ["episodes=0"], "episodes"),
    ("solve", ["gaps=3"], "gaps"),
    ("solve", ["sim.friction_range=[0.3,0.5]"], "sim.friction_range"),
    ("label", ["run_dir=x", "port=-1"], "port"),
    ("towers_map", ["block_caps=[0]"], "block_caps"),
])
def test_a_bad_value_is_refused_naming_its_key(entry_point, overrides, key, refusal):
    error = refusal(entry_point, *overrides)
    assert error.key == key and str(error).startswith(key) and "\n" not in str(error)


def test_a_protocol_that_needs_a_held_out_part_is_refused_when_nothing_is_held_out(refusal, composed):
    error = refusal("rlhf", "sim.heldout_fraction=0.25", "+eval@final_eval.heldout=heldout")
    assert error.key == "final_eval.heldout"
    assert "sim.heldout_fraction=0.25" in str(error) and "sim.gap_position=random" in str(error)
    check_before_work(composed("rlhf", "sim.heldout_fraction=0.25", "sim.gap_position=random",
                               "+eval@final_eval.heldout=heldout"), "rlhf")


def run_entry(tmp_path: Path, script: str, *overrides: str):
    store = tmp_path / "store"
    store.mkdir(exist_ok=True)
    uri = f"sqlite:///{store / 'mlflow.db'}"
    env = dict(os.environ, MLFLOW_TRACKING_URI=uri, MLFLOW_DISABLE_TELEMETRY="true")
    out = subprocess.run([sys.executable, str(ROOT / "launch" / f"{script}.py"), *overrides], env=env,
                         capture_output=True, text=True, timeout=300, cwd=tmp_path)
    return out, store


@pytest.mark.parametrize("script, overrides, line", [
    # agent.sac's schema types the value (2 → 2.0) before the rule refuses it
    ("rlhf", ["agent.sac.gamma=2"], "error: agent.sac.gamma=2.0: allowed: a number in (0, 1]"),
    ("train", ["reward=modularr"], "error: reward=modularr: allowed: one of linear, modular"),
    ("solve", ["gaps=3"], "error: gaps=3: allowed: a non-empty list of integers ≥ 1, e.g. [1, 2]"),
])
@pytest.mark.slow
def test_the_entry_points_refuse_in_one_line_with_status_2_and_no_run(tmp_path, script, overrides, line):
    out, store = run_entry(tmp_path, script, *overrides)
    assert out.returncode == 2 and out.stderr.strip().splitlines()[-1] == line and "Traceback" not in out.stderr
    assert not (store / "mlflow.db").exists()  # no MLflow run, not even a store, was created


@pytest.mark.slow
def test_a_sweep_with_a_bad_value_creates_no_job_run(tmp_path):
    out, store = run_entry(tmp_path, "rlhf", "-m", "seed=0,1", "agent.sac.gamma=2",
                           f"hydra.sweep.dir={tmp_path / 'sweep'}")
    assert out.returncode == 2 and "error: agent.sac.gamma=2" in out.stderr and "Traceback" not in out.stderr
    client = MlflowClient(f"sqlite:///{store / 'mlflow.db'}")
    runs = client.search_runs([e.experiment_id for e in client.search_experiments()])
    assert all(r.data.tags.get("sweep.role") == "parent" and r.info.status == "FAILED" for r in runs)


def test_a_failure_after_the_run_exists_marks_it_failed_with_the_error_in_its_description(tmp_path):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    tracker = MlflowRun("x", tmp_path / "run", uri)
    tracker.summary = "What the run is."
    with pytest.raises(RuntimeError), tracker.marking_failures():
        raise RuntimeError("the solver gave up\nsecond line")
    run = MlflowClient(uri).get_run(tracker.run_id)
    assert run.info.status == "FAILED" and run.data.tags["error"] == "RuntimeError: the solver gave up"
    assert run.data.tags["mlflow.note.content"] == ("The run failed before its final evaluation: RuntimeError: the "
                                                    "solver gave up. What the run is.")
    killed = MlflowRun("x", tmp_path / "killed", uri)
    with pytest.raises(KeyboardInterrupt), killed.marking_failures():
        raise KeyboardInterrupt
    assert MlflowClient(uri).get_run(killed.run_id).info.status == "KILLED"


def test_a_corrected_rerun_of_a_folder_with_nothing_trained_starts_a_new_run(tmp_path):
    from bridge.experiment import check_resumed_config
    from bridge.tracking.mlflow_run import RUN_ID_FILE

    cfg = OmegaConf.create({"name": "n", "feedback": {"mistake": 0.3}})
    check_resumed_config(cfg, tmp_path)
    (tmp_path / RUN_ID_FILE).write_text("abc")  # its run was created, then failed before any checkpoint
    check_resumed_config(cfg, tmp_path)
    assert (tmp_path / RUN_ID_FILE).exists()  # the same settings: the same run continues
    check_resumed_config(OmegaConf.merge(cfg, {"feedback": {"mistake": 0.2}}), tmp_path)
    assert not (tmp_path / RUN_ID_FILE).exists()  # other settings: a new run, whose parameters say 0.2


@pytest.mark.slow
def test_a_labelling_port_in_use_is_refused_before_the_run_exists(tmp_path):
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        out, store = run_entry(tmp_path, "rlhf", "feedback=human", f"feedback.port={port}")
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert out.stderr.strip().splitlines()[-1].startswith(f"error: feedback.port={port}: the labelling page cannot be "
                                                          f"served there")
    assert not (store / "mlflow.db").exists()
