"""A sweep's jobs: each in the store the user named, each in a folder and a run of its own, named by what it varies.

The end-to-end tests run the real ``launch/rlhf.py -m`` with tiny settings (the basic and the workstation
launcher; the Slurm launcher's are in tests/test_slurm.py), with ``MLFLOW_TRACKING_URI`` exported and the working
directory a fresh folder, so that a run that fell back to the default store would show as ``outputs/mlflow.db``.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from bridge.tracking.sweep_jobs import job_key, job_run_name, swept_keys, swept_values

ROOT = Path(__file__).resolve().parents[1]
# conf/debug/rlhf.yaml: jobs of seconds. After +experiment=... on the command line, so that it shrinks the preset.
TINY = ["+debug=rlhf"]


def test_the_folder_key_depends_on_what_a_job_computes_not_on_cosmetics_or_order():
    assert job_key(["seed=0", "feedback.mistake=0.1"]) == job_key(["feedback.mistake=0.1", "seed=0", "threads=1",
                                                                    "progress=false", "mlflow.experiment=x"])
    assert job_key(["seed=0", "feedback.mistake=0.1"]) != job_key(["seed=0", "feedback.mistake=0"])
    assert job_key(["seed=0"]) != job_key(["seed=1"]) and len(job_key([])) == 8


def test_swept_keys_are_the_sweep_overrides_and_the_sweeper_params():
    overrides = ["+experiment=quick", "seed=0,1", "feedback.mistake=0,0.1", "agent.sac.lr=range(1,3)", "threads=1"]
    assert swept_keys(overrides) == ["seed", "feedback.mistake", "agent.sac.lr"]
    assert swept_keys(["seed=3"], {"experiment": "a,b", "seed": "0,1"}) == ["experiment", "seed"]


def test_a_run_name_starts_with_the_swept_values_and_says_ambiguous_keys_whole():
    values = swept_values(["+experiment=quick", "feedback.mistake=0.1", "seed=1"], ["seed", "feedback.mistake"])
    assert values == ["seed=1", "feedback.mistake=0.1"]
    assert job_run_name("quick-seed1", values) == "seed=1 mistake=0.1 quick-seed1"
    assert job_run_name("x", ["agent.sac.lr=1", "reward_model.trainer.lr=2"]) == "agent.sac.lr=1 reward_model.trainer.lr=2 x"
    assert job_run_name("x", []) == "x"


def real_sweep(tmp_path, *overrides):
    """``launch/rlhf.py -m`` in ``tmp_path`` (its working directory) with ``MLFLOW_TRACKING_URI`` exported."""
    store = tmp_path / "store"
    store.mkdir()
    uri = f"sqlite:///{store / 'mlflow.db'}"
    env = dict(os.environ, MLFLOW_TRACKING_URI=uri, MLFLOW_DISABLE_TELEMETRY="true", MLFLOW_LOGGING_LEVEL="WARNING")
    work = tmp_path / "work"
    work.mkdir()
    command = [sys.executable, str(ROOT / "launch" / "rlhf.py"), "-m", "+experiment=quick", *TINY,
               f"hydra.sweep.dir={work / 'sweep'}", *overrides]
    out = subprocess.run(command, env=env, capture_output=True, text=True, timeout=600, cwd=work)
    assert out.returncode == 0, out.stderr[-3000:]
    client = MlflowClient(uri)
    parent_id = (work / "sweep" / "mlflow_run_id").read_text()
    experiment = client.get_experiment_by_name("bridge-rlhf").experiment_id
    children = client.search_runs([experiment], filter_string=f"tags.mlflow.parentRunId = '{parent_id}'")
    return work, client.get_run(parent_id), children


@pytest.mark.parametrize("launcher", ["basic", "workstation"])
def test_every_job_of_a_sweep_lands_in_the_exported_store_and_nothing_in_outputs(tmp_path, launcher):
    work, parent, children = real_sweep(tmp_path, "seed=0,1", f"hydra/launcher={launcher}",
                                        *(["hydra.launcher.n_jobs=2", "threads=1"] if launcher == "workstation" else []))
    assert parent.info.status == "FINISHED"
    assert sorted((r.data.tags["seed"], r.info.status) for r in children) == [("0", "FINISHED"), ("1", "FINISHED")]
    assert not (work / "outputs").exists()  # no job fell back to the default store (outputs/mlflow.db)
    # The parent summarises its seeds: one configuration, so summary/<name> is the mean and summary/<name>_se its SE.
    client = MlflowClient(f"sqlite:///{tmp_path / 'store' / 'mlflow.db'}")
    successes = [r.data.metrics["summary/success"] for r in children]
    assert parent.data.metrics["summary/success"] == pytest.approx(sum(successes) / 2)
    assert "summary/success_se" in parent.data.metrics and parent.data.params["sweep.swept"] == "seed"
    per_seed = client.load_table(parent.info.experiment_id, "summary/per_seed.json", run_ids=[parent.info.run_id])
    assert sorted(map(str, per_seed["seed"])) == ["0", "1"] and set(per_seed["status"]) == {"FINISHED"}
    assert parent.data.tags["mlflow.note.content"].startswith("**Result** — mean ± standard error over seeds")


def test_a_sweep_over_a_key_that_is_no_group_choice_gives_each_job_its_folder_and_its_run(tmp_path):
    work, parent, children = real_sweep(tmp_path, "feedback.mistake=0,0.1")
    assert sorted(r.data.params["feedback.mistake"] for r in children) == ["0.0", "0.1"]  # typed by feedback's schema
    assert sorted(r.info.run_name for r in children) == ["mistake=0 quick-linear-random-synthetic-seed0",
                                                         "mistake=0.1 quick-linear-random-synthetic-seed0"]
    folders = sorted(p.name for p in (work / "sweep").iterdir() if p.is_dir())
    assert len(folders) == 2 and all(f.startswith("quick-linear-random-synthetic-seed0-") for f in folders)
    assert parent.info.run_name.startswith("sweep rlhf/quick over feedback.mistake")
    assert {"summary/success/mistake:0.0", "summary/success/mistake:0.1"} <= set(parent.data.metrics)  # as logged
    assert "no difference shown" in parent.data.tags["mlflow.note.content"]  # one seed each: no interval
