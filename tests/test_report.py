"""launch/report.py on a synthetic MLflow store with known values: means, standard errors, counts, curves,
files and artifacts, and a clear message (not a traceback) for bad input."""

import importlib.util
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bridge.study.curves import cumulative_episodes
from bridge.study.estimates import estimate
from bridge.study.report import write_report
from bridge.tracking.runs import ReportError, open_client, publishable_uri, select_runs

ROOT = Path(__file__).resolve().parents[1]
FEATURES = ("action", "closer", "success", "failure", "sides", "opposing")
FORWARD = {"entry_point": "train", "choice.agent": "fast", "choice.sim": "default", "choice.experiment": "forward_rl",
           "overrides": ""}
LINEAR = {"entry_point": "rlhf", "choice.agent": "fast", "choice.sim": "default", "choice.reward_model": "linear",
          "choice.query": "random", "choice.feedback": "synthetic", "choice.schedule": "hyperbolic",
          "choice.experiment": "rlhf_linear", "overrides": ""}
CNN = {**LINEAR, "choice.reward_model": "cnn", "choice.experiment": "rlhf_cnn"}
DISAGREEMENT = {**LINEAR, "choice.query": "disagreement", "choice.experiment": "rlhf_disagreement"}
# Known values: forward RL seeds 0-2, linear RLHF seeds 0-3, CNN seeds 0-1.
FORWARD_RETURN, FORWARD_SUCCESS = [6.0, 6.2, 5.8], [1.0, 1.0, 0.9]
LINEAR_RETURN, LINEAR_SUCCESS = [6.1, 6.3, 5.9, 6.5], [1.0, 1.0, 1.0, 1.0]
LINEAR_W = np.array([[-0.8, 0.7, 3.4, -2.8, -0.2, -0.3], [-0.9, 0.8, 3.5, -2.7, -0.1, -0.4],
                     [-0.7, 0.6, 3.3, -2.9, -0.3, -0.2], [-1.0, 0.9, 3.6, -2.6, 0.0, -0.5]])
CNN_RETURN, CNN_SUCCESS = [-1.0, -1.6], [0.0, 0.2]


def sampled_return(seed: int, k: int) -> float:
    return 0.5 * k + 0.1 * seed  # Figure 8: per round


def training_points(seed: int, gap: int, restart_every: int | None):
    """(step, episodes, success) for Figure 9: success = episodes / 1000 · gap-dependent slope."""
    rows = []
    for i in range(1, 21):
        episodes = 50 * i  # cumulative truth
        logged = episodes if restart_every is None else episodes - restart_every * ((i - 1) // (restart_every // 50))
        rows.append((64 * i, logged, min(1.0, episodes / 1000 * (8 - gap) / 7 + 0.01 * seed)))
    return rows


def make_run(client, experiment_id, name, tags, metrics, status="FINISHED", rounds=0, restart=None,
             parent=None, start=0):
    from mlflow.entities import Metric

    all_tags = {**tags, "seed": str(metrics.pop("seed"))}
    if parent:
        all_tags.update({"mlflow.parentRunId": parent, "sweep": parent, "sweep.role": "job"})
    run = client.create_run(experiment_id, run_name=name, tags=all_tags, start_time=1_000_000 + start)
    seed = int(all_tags["seed"])
    points = [Metric(k, float(v), 0, 99) for k, v in metrics.items()]
    points += [Metric("policy/sampled_return", sampled_return(seed, k), 0, k) for k in range(rounds)]
    for gap in (1, 6):
        for step, episodes, success in training_points(seed, gap, restart):
            points += [Metric(f"train/success_gap{gap}", success, 0, step), Metric("train/episodes", episodes, 0, step)]
    client.log_batch(run.info.run_id, metrics=points)
    client.set_terminated(run.info.run_id, status=status)
    return run.info.run_id


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """A sqlite store: a forward-RL experiment and an RLHF experiment whose runs are children of a sweep."""
    folder = tmp_path_factory.mktemp("store")
    uri = f"sqlite:///{folder / 'mlflow.db'}"
    from mlflow.tracking import MlflowClient

    client = MlflowClient(uri)
    forward = client.create_experiment("bridge-forward-rl", artifact_location=(folder / "art").as_uri())
    rlhf = client.create_experiment("bridge-rlhf", artifact_location=(folder / "art").as_uri())
    client.create_experiment("empty")
    sweep_dir = folder / "sweep"
    sweep_dir.mkdir()
    parent = client.create_run(rlhf, run_name="sweep rlhf/table2", tags={"sweep.role": "parent"}).info.run_id
    (sweep_dir / "mlflow_run_id").write_text(parent)
    make_run(client, forward, "forward-old-seed0", FORWARD, {"seed": 0, "final/return_mean": -9.0,
                                                               "final/success_mean": 0.0}, start=0)
    for seed, (r, s) in enumerate(zip(FORWARD_RETURN, FORWARD_SUCCESS)):
        make_run(client, forward, f"forward-seed{seed}", FORWARD,
                 {"seed": seed, "final/return_mean": r, "final/success_mean": s}, start=10 + seed)
    make_run(client, forward, "forward-running", FORWARD, {"seed": 7}, status="RUNNING", start=20)
    for seed, (r, s) in enumerate(zip(LINEAR_RETURN, LINEAR_SUCCESS)):
        metrics = {"seed": seed, "final/return_mean": r, "final/success_mean": s, "final/cosine_theta": 0.9,
                   "final/success_gap3": s, "final/heldout/success_gap3": s, "final/heldout/distinct_gap3": 2}
        metrics.update({f"final/w_{f}": w for f, w in zip(FEATURES, LINEAR_W[seed])})
        make_run(client, rlhf, f"linear-seed{seed}", LINEAR, metrics, rounds=5, restart=250, parent=parent, start=30)
    for seed, (r, s) in enumerate(zip(CNN_RETURN, CNN_SUCCESS)):
        make_run(client, rlhf, f"cnn-seed{seed}", CNN, {"seed": seed, "final/return_mean": r, "final/success_mean": s},
                 rounds=4 + seed, parent=parent, start=40)
    make_run(client, rlhf, "disagreement-seed0", DISAGREEMENT, {"seed": 0, "final/success_mean": 1.0}, parent=parent,
             start=50)
    return {"uri": uri, "client": client, "parent": parent, "sweep_dir": sweep_dir, "folder": folder}


def se(values):
    return float(np.std(values, ddof=1) / math.sqrt(len(values)))


@pytest.fixture(scope="module")
def report(store, tmp_path_factory):
    client = open_client(store["uri"])
    selection = select_runs(client, experiments=["bridge-forward-rl", "bridge-rlhf"])
    return write_report(client, selection, tmp_path_factory.mktemp("report"))


def test_estimate_is_the_mean_and_the_standard_error_over_seeds():
    e = estimate([1.0, 2.0, 4.0])
    assert e.n == 3 and e.mean == pytest.approx(7 / 3) and e.se == pytest.approx(se([1, 2, 4]))
    assert math.isnan(estimate([3.0]).se) and str(estimate([3.0])) == "3.00 ± –" and estimate([]).n == 0


def test_table2_has_means_standard_errors_and_seed_counts_beside_the_report(report):
    rows = {r.label: r for r in report.table2}
    assert list(rows) == ["forward RL (θ*)", "RLHF linear", "RLHF disagreement", "RLHF CNN"]
    forward = rows["forward RL (θ*)"]  # the older duplicate of seed 0 (return −9) and the running run are out
    assert forward.ret.n == 3 and forward.ret.mean == pytest.approx(6.0) and forward.ret.se == pytest.approx(se(FORWARD_RETURN))
    assert forward.success.mean == pytest.approx(np.mean(FORWARD_SUCCESS))
    assert forward.success.se == pytest.approx(se(FORWARD_SUCCESS)) and forward.published == (6.03, 1.0)
    linear = rows["RLHF linear"]
    assert linear.ret.n == 4 and linear.ret.mean == pytest.approx(np.mean(LINEAR_RETURN))
    assert linear.ret.se == pytest.approx(se(LINEAR_RETURN)) and linear.success.se == pytest.approx(0.0)
    cnn = rows["RLHF CNN"]
    assert (cnn.ret.n, cnn.published) == (2, (-1.32, 0.0)) and cnn.ret.se == pytest.approx(se(CNN_RETURN))
    assert rows["RLHF disagreement"].ret.n == 0 and rows["RLHF disagreement"].success.n == 1
    text = (report.files[0]).read_text()
    assert "| forward RL (θ*) | 3 | 6.00 ± 0.12 | 6.03 | 0.97 ± 0.03 | 1.00 |" in text
    assert f"| RLHF CNN | 2 | -1.30 ± {se(CNN_RETURN):.2f} | -1.32 |" in text


def test_notes_name_the_runs_left_out_and_why(report):
    notes = " ".join(report.notes)
    assert "forward-running (RUNNING)" in notes
    assert "1 earlier run(s) of an already counted seed" in notes
    assert "left out of Table 2: 1 run(s) without final/return_mean: disagreement-seed0 (seed 0)." in notes


def test_table3_has_the_coefficients_mean_and_se_beside_the_report(report):
    (row,) = report.table3
    label, weights, cosine = row.label, row.weights, row.cosine
    assert label == "RLHF linear" and cosine.mean == pytest.approx(0.9) and row.initial is None  # none logged
    assert [w.n for w in weights] == [4] * 6
    np.testing.assert_allclose([w.mean for w in weights], LINEAR_W.mean(0))
    np.testing.assert_allclose([w.se for w in weights], LINEAR_W.std(0, ddof=1) / 2)
    text = report.files[0].read_text()
    assert "| θ* − mean | | -0.74 | -0.14 | 4.46 | -2.54 | -0.49 | -0.54 | |" in text
    assert "| *report: RLHF linear* | 1 | *-0.84* | *0.74* | *3.44* | *-2.80* | *-0.18* | *-0.36* | |" in text


def test_figure8_is_the_mean_and_se_per_round(report):
    curves = {c.label: c for c in report.figure8}
    assert set(curves) == {"RLHF linear", "RLHF CNN"}  # forward RL has no rounds
    linear = curves["RLHF linear"]
    np.testing.assert_allclose(linear.x, range(5))
    np.testing.assert_allclose(linear.mean, [0.5 * k + 0.15 for k in range(5)])
    np.testing.assert_allclose(linear.se, se([0.0, 0.1, 0.2, 0.3]))
    cnn = curves["RLHF CNN"]  # seed 1 logged one round more: n drops to 1 there, without an SE
    assert list(cnn.n) == [2, 2, 2, 2, 1] and math.isnan(cnn.se[-1]) and cnn.mean[-1] == pytest.approx(2.1)


def test_figure9_is_training_success_over_cumulative_episodes(report):
    panels = dict(report.figure9)
    assert set(panels) == {"forward RL (θ*)", "RLHF linear", "RLHF CNN", "RLHF disagreement"}
    linear = {c.label: c for c in panels["RLHF linear"]}
    assert set(linear) == {"gap 1", "gap 6"}
    gap6 = linear["gap 6"]  # per-round restarts of train/episodes made cumulative again: x reaches 1000
    assert gap6.x[-1] == pytest.approx(1000) and gap6.n[-1] == 4
    expected = np.mean([min(1.0, gap6.x[100] / 1000 * 2 / 7 + 0.01 * s) for s in range(4)])
    assert gap6.mean[100] == pytest.approx(expected, abs=1e-9)
    assert gap6.se[100] == pytest.approx(se([0.01 * s for s in range(4)]))


def test_cumulative_episodes_undoes_restarts():
    np.testing.assert_allclose(cumulative_episodes([5, 10, 3, 8, 2]), [5, 10, 13, 18, 20])


def test_the_figures_are_pngs(report):
    from PIL import Image

    names = {p.name for p in report.files}
    assert names == {"report.md", "figure8.png", "figure9.png"}
    for path in report.files[1:]:
        with Image.open(path) as image:
            assert image.format == "PNG" and image.size[0] > 600


def load_cli():
    spec = importlib.util.spec_from_file_location("report_cli", ROOT / "launch" / "report.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_command_reads_a_sweep_folder_and_logs_the_report_to_its_parent(store, tmp_path, capsys):
    cli = load_cli()
    assert cli.main(["--parent", str(store["sweep_dir"]), "--tracking-uri", store["uri"], "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "| RLHF linear | 4 |" in out and "forward RL" not in out.split("## Table 3")[0]  # only the sweep's runs
    artifacts = {a.path for a in store["client"].list_artifacts(store["parent"], "report")}
    assert artifacts == {"report/report.md", "report/figure8.png", "report/figure9.png"}


@pytest.mark.parametrize("argv, message", [
    (["--experiment", "empty"], "the MLflow experiment 'empty' has no runs"),
    (["--experiment", "nope"], "no MLflow experiment named 'nope'"),
    (["--parent", "0123456789abcdef"], "no MLflow run '0123456789abcdef'"),
])
def test_bad_input_gets_one_clear_line(store, tmp_path, capsys, argv, message):
    cli = load_cli()
    assert cli.main([*argv, "--tracking-uri", store["uri"], "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and err.count("\n") == 1


def test_a_parent_without_children_a_missing_database_and_unfinished_runs_are_explained(store, tmp_path, capsys):
    client = store["client"]
    lonely = client.create_run(client.create_experiment("lonely"), run_name="lonely").info.run_id
    with pytest.raises(ReportError, match="has no child runs yet"):
        select_runs(client, parents=[lonely])
    with pytest.raises(ReportError, match="not a sweep folder"):
        select_runs(client, parents=[str(tmp_path)])
    with pytest.raises(ReportError, match="none of the 1 runs has finished yet"):
        select_runs(client, experiments=["lonely"])  # its one run is still RUNNING
    with pytest.raises(ReportError, match="no MLflow database at"):
        open_client(f"sqlite:///{tmp_path / 'missing.db'}")
    assert not (tmp_path / "missing.db").exists()


def test_runs_without_any_report_metric_get_a_message_not_a_traceback(store, tmp_path):
    env = dict(os.environ, MLFLOW_DISABLE_TELEMETRY="true", MLFLOW_LOGGING_LEVEL="WARNING")
    client = store["client"]
    experiment = client.create_experiment("unrelated")
    run = client.create_run(experiment, run_name="other", tags={"seed": "0"})
    client.log_metric(run.info.run_id, "loss", 1.0)
    client.set_terminated(run.info.run_id)
    out = subprocess.run([sys.executable, str(ROOT / "launch" / "report.py"), "--experiment", "unrelated",
                          "--tracking-uri", store["uri"], "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=120, env=env, cwd=ROOT)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert "none of the 1 runs logged final/return_mean" in out.stderr


def test_a_configuration_off_the_reports_settings_is_flagged(store, tmp_path):
    client = store["client"]
    experiment = client.create_experiment("reduced")
    make_run(client, experiment, "short", {**FORWARD, "overrides": "train.total_episodes=4000"},
             {"seed": 0, "final/return_mean": 5.0, "final/success_mean": 1.0})
    report = write_report(client, select_runs(client, experiments=["reduced"]), tmp_path)
    text = report.files[0].read_text()
    assert "| forward RL (θ*) † | 1 | 5.00 ± – | 6.03 |" in text and "† not the report's settings" in text
    assert "overrides=train.total_episodes=4000" in text


def composed(preset: str, *overrides: str):
    """``(cfg, tags, params)`` of ``+experiment=preset`` as its entry point composes, tags and logs it."""
    from omegaconf import OmegaConf

    from bridge.experiment import check_preset, config_tags
    from bridge.tracking import flatten_config
    from composing import compose, forget_hydra_config, job

    entry_point = OmegaConf.load(ROOT / "conf" / "experiment" / f"{preset}.yaml").get("entry_point", "rlhf")
    cfg = compose(entry_point, f"+experiment={preset}", "seed=1", *overrides, hydra=True)
    try:
        check_preset(cfg, entry_point)
        tags = config_tags(cfg, entry_point)
        seen = job(cfg)  # what the job sees
        params = flatten_config(OmegaConf.to_container(seen, resolve=True))
    finally:
        forget_hydra_config()
    return seen, tags, params


# The report's Table 2 rows at its annex A.2 exactly: (preset, overrides) → row.
REPORT_ROWS = {("report_forward_rl", ()): "forward RL (θ*)", ("report", ()): "RLHF linear",
               ("report", ("query=disagreement",)): "RLHF disagreement",
               ("report", ("reward_model=cnn_report",)): "RLHF CNN"}


def test_the_row_presets_are_the_conf_experiment_files_that_name_a_row(tmp_path):
    from bridge.study.rows import ROW_PRESETS, ROWS, row_presets

    assert dict(ROW_PRESETS) == {"forward_rl": "forward RL (θ*)", "rlhf_linear": "RLHF linear",
                                 "rlhf_disagreement": "RLHF disagreement", "rlhf_cnn": "RLHF CNN",
                                 "report_forward_rl": "forward RL (θ*)"}
    for preset, row in ROW_PRESETS.items():  # the key composes into the entry point's config, which ignores it
        cfg, tags, _ = composed(preset)
        assert cfg.report_row == row and tags["choice.experiment"] == preset and tags["overrides"] == ""
    (tmp_path / "longer.yaml").write_text("# @package _global_\nreport_row: RLHF linear\nfinal_train:\n  total_episodes: 9\n")
    (tmp_path / "other.yaml").write_text("# @package _global_\nseed: 3\n")
    assert row_presets(tmp_path) == {"longer": "RLHF linear"}  # a new preset is one file
    (tmp_path / "typo.yaml").write_text("report_row: RLHF linaer\n")
    with pytest.raises(ValueError, match="none of the report's rows"):
        row_presets(tmp_path)
    assert {row for _, row in ROW_PRESETS.items()} <= {name for name, _ in ROWS}


@pytest.mark.parametrize("preset, overrides, row", [(p, o, row) for (p, o), row in REPORT_ROWS.items()],
                         ids=list(REPORT_ROWS.values()))
def test_the_report_presets_are_the_reports_settings_and_build(preset, overrides, row):
    from hydra.utils import instantiate

    from bridge.experiment import make_loop_config
    from bridge.rlhf.reward_training import RewardTraining, make_optimizer
    from bridge.study.rows import ROWS
    from bridge.study.report_settings import differences

    cfg, tags, params = composed(preset, *overrides)
    assert next(name for name, matches in ROWS if matches(tags)) == row
    assert differences(row, [params]) == ([], [])  # every setting the annex gives, and given as the annex does
    if tags["entry_point"] == "rlhf":
        loop, training = make_loop_config(cfg), RewardTraining(**cfg.reward_model.trainer)  # the keys still exist
        assert (training.batch_size, loop.policy_episodes, loop.final.stop_at_success) == (1, 1000, None)
        model = instantiate(cfg.reward_model.model, seed=0)
        assert make_optimizer(model, training).__class__.__name__ == "NAdam"


def test_the_project_presets_differ_from_the_report_where_the_readme_says():
    from bridge.study.report_settings import differences

    _, _, params = composed("rlhf_linear")
    found, unlogged = differences("RLHF linear", [params])
    assert unlogged == []
    by_key = {d.key: (d.values, d.report) for d in found}
    assert by_key["agent.sac.batch_size"] == (("128",), "512")
    assert by_key["agent.sac.updates_per_step"] == (("0.15",), "1.0")
    assert by_key["reward_model.trainer.lr"] == (("0.01",), "0.0001")
    assert by_key["reward_model.trainer.batch_size"] == (("32",), "1") and "agent.sac.gamma" not in by_key
    _, _, cnn = composed("rlhf_cnn")
    cnn_keys = {d.key for d in differences("RLHF CNN", [cnn])[0]}
    assert cnn_keys >= {"reward_model.model.network.channels", "reward_model.model.network.conv_layers",
                        "agent.sac.batch_size", "reward_model.trainer.batch_size"}
    assert "reward_model.trainer.lr" not in cnn_keys  # cnn_small has the report's optimiser settings


def params_run(client, experiment, name, preset, *overrides, seed=0, metrics=None):
    """A finished run as launch/*.py logs it: tags and parameters of the composed preset, and ``metrics``."""
    _, tags, params = composed(preset, *overrides)
    run = client.create_run(experiment, run_name=name, tags={**tags, "seed": str(seed)})
    client.log_batch(run.info.run_id, params=[__import__("mlflow").entities.Param(k, v[:6000])
                                              for k, v in params.items()])
    for key, value in (metrics or {}).items():
        client.log_metric(run.info.run_id, key, value, step=0)
    client.set_terminated(run.info.run_id)


def test_dagger_comes_from_the_resolved_configuration_and_lists_what_differs(store, tmp_path):
    client = store["client"]
    experiment = client.create_experiment("settings")
    done = {"final/return_mean": 6.0, "final/success_mean": 1.0}
    # At the report's settings, even with an override that changes none of them: no †.
    params_run(client, experiment, "exact", "report", "rlhf.eval_episodes=3", metrics=done)
    # The project's CPU preset, with no override at all: †, and the reasons listed.
    linear = {**done, **{f"final/w_{f}": 1.0 for f in FEATURES}, "final/cosine_theta": 0.5,
              **{f"initial/w_{f}": float(i) for i, f in enumerate(FEATURES)}, "initial/cosine_theta": 0.1}
    for seed in (0, 1):
        params_run(client, experiment, f"cpu{seed}", "rlhf_linear", seed=seed, metrics=linear)
    report = write_report(client, select_runs(client, experiments=["settings"]), tmp_path)
    by_label = {c.label: c for c in report.configurations}
    exact = next(c for c in report.configurations if c.tags.get("choice.experiment") == "report")
    cpu = next(c for c in report.configurations if c.tags.get("choice.experiment") == "rlhf_linear")
    assert exact.tags["overrides"] == "rlhf.eval_episodes=3" and exact.differences == [] and not exact.modified
    assert cpu.tags["overrides"] == "" and cpu.modified and len(by_label) == 2
    text = report.files[0].read_text()
    assert f"| {exact.label} | 1 | 6.00 ± – | 6.17 |" in text and f"| {cpu.label} † | 2 |" in text
    listed = text.split("## Settings off the report's")[1]
    assert f"**{exact.label}**: the report's settings." in listed
    assert "agent.sac.batch_size = 128 (report: 512)" in listed
    assert "reward_model.trainer.lr = 0.01 (report: 0.0001)" in listed
    # Table 3: the coefficients before the first fit, beside the report's (its Table 1).
    assert f"| {cpu.label}: initial coefficients | 2 | 0.00 ± 0.00 | 1.00 ± 0.00 |" in text
    assert "| *report: RLHF linear, initial coefficients* | 1 | *-2.80* | *3.46* |" in text
    (row,) = report.table3
    assert row.modified and [e.mean for e in row.initial] == [0, 1, 2, 3, 4, 5] and row.initial_cosine.mean == 0.1


def test_the_report_names_its_store_relative_to_the_project_or_not_at_all(report, store):
    root = Path("/home/someone/bridge")
    assert publishable_uri("sqlite:////home/someone/bridge/outputs/mlflow.db", root) == "sqlite:///outputs/mlflow.db"
    assert publishable_uri("sqlite:////scratch/x/mlflow.db", root) == "sqlite:///…/mlflow.db"
    assert publishable_uri("sqlite:///outputs/mlflow.db", root) == "sqlite:///outputs/mlflow.db"
    assert publishable_uri("file:///home/someone/bridge/mlruns", root) == "mlruns"
    assert publishable_uri("https://user:secret@mlflow.example.org:5000", root) == "https://mlflow.example.org:5000"
    text = report.files[0].read_text()
    assert str(store["folder"]) not in text and "at sqlite:///…/mlflow.db;" in text  # the test store is elsewhere


def test_table2_shows_the_exact_optimum_and_the_heldout_protocol_beside_the_reports_where_runs_have_them():
    from bridge.study.estimates import estimate
    from bridge.study.tables import Table2Row, markdown_table2

    plain = Table2Row("forward RL (θ*)", estimate([6.1, 6.0]), estimate([1.0, 1.0]), (6.03, 1.0))
    assert "held-out" not in markdown_table2([plain])
    general = Table2Row("forward RL (θ*), random layouts", estimate([6.1, 6.0]), estimate([1.0, 1.0]), None,
                        optimum=estimate([6.157, 6.157]), heldout=estimate([1.0, 0.857]))
    text = markdown_table2([plain, general])
    assert "| exact optimum under θ* | held-out success |" in text
    assert "| forward RL (θ*), random layouts | 2 | 6.05 ± 0.05 | – | 1.00 ± 0.00 | – | 6.16 ± 0.00 | 0.93 ± 0.07 |" in text
    assert "| forward RL (θ*) | 2 | 6.05 ± 0.05 | 6.03 | 1.00 ± 0.00 | 1.00 | – | – |" in text


def test_table2_shows_the_final_rewards_exact_success_beside_the_policys_where_runs_logged_it():
    from bridge.study.estimates import estimate
    from bridge.study.tables import Table2Row, markdown_table2

    cnn = Table2Row("RLHF CNN", estimate([3.0, 6.1]), estimate([0.43, 1.0]), (6.06, 1.0),
                    reward_exact=estimate([0.43, 1.0]))
    linear = Table2Row("RLHF linear", estimate([6.1, 6.1]), estimate([1.0, 1.0]), None)
    text = markdown_table2([cnn, linear])
    assert "| greedy success rate | report | the reward's exact success |" in text and "held-out" not in text
    assert "| RLHF CNN | 2 | 4.55 ± 1.55 | 6.06 | 0.71 ± 0.28 | 1.00 | 0.71 ± 0.28 |" in text
    assert "| RLHF linear | 2 | 6.10 ± 0.00 | – | 1.00 ± 0.00 | – | – |" in text
    assert "exact success" not in markdown_table2([linear])


def test_whose_failure_puts_each_gap_the_policy_fails_on_the_reward_or_the_policy():
    from bridge.study.rows import ReportConfiguration
    from bridge.study.tables import markdown_whose_failures, whose_failures
    from bridge.tracking.runs import RunRecord

    def run(seed, policy, reward):
        metrics = {f"final/success_gap{g}": p for g, p in enumerate(policy, 1)}
        metrics.update({f"final/reward_exact/train_success_gap{g}": r for g, r in enumerate(reward, 1)})
        return RunRecord(f"id{seed}", f"cnn-seed{seed}", "FINISHED", seed, {"seed": str(seed)}, metrics)

    cnn = ReportConfiguration({}, [run(1, [1, 0, 0], [1, 1, 0]), run(0, [1, 1, 0], [0, 1, 0.5])], label="RLHF CNN")
    unjudged = ReportConfiguration({}, [RunRecord("x", "x", "FINISHED", 0, {"seed": "0"}, {"final/success_gap1": 0})],
                                   label="linear")
    rows = whose_failures([cnn, unjudged])
    assert [(r.label, r.seed) for r in rows] == [("RLHF CNN", "0"), ("RLHF CNN", "1")]  # seed order; unjudged out
    assert rows[0].reward_failures == [3] and rows[0].policy_failures == [] and rows[0].beyond_reward == [1]
    assert rows[1].reward_failures == [3] and rows[1].policy_failures == [2]
    text = markdown_whose_failures(rows)
    assert "| RLHF CNN | 0 | 1 1 0 | 0 1 0.50 | 3 | – |" in text and "| RLHF CNN | 1 | 1 0 0 | 1 1 0 | 3 | 2 |" in text
    assert "(2 seeds, 6 (seed, gap) cells): 3 failed, 2 the reward's" in text and "1 the policy's" in text
    assert "on 1 the policy bridges where the reward's optimum does not" in text


def test_success_per_gap_is_a_table_per_protocol_with_what_each_rate_rests_on(tmp_path):
    from bridge.study.rows import ReportConfiguration
    from bridge.study.tables import markdown_success_per_gap, success_per_gap
    from bridge.tracking.runs import RunRecord

    def run(seed, metrics):
        return RunRecord(f"id{seed}", f"person-seed{seed}", "FINISHED", seed, {"seed": str(seed)}, metrics)

    heldout = [{"final/heldout/success_gap1": 1.0, "final/heldout/success_gap6": s6, "final/heldout/distinct_gap1": 3,
                "final/heldout/distinct_gap6": 1, "final/success_gap1": 1.0, "final/sampled/success_gap1": 0.7 + s6 / 10,
                "final/friction/mu0.4/success_gap1": 0.5}
               for s6 in (1.0, 0.0, 1.0)]
    person = ReportConfiguration({}, [run(i, m) for i, m in enumerate(heldout)], label="RLHF CNN, person")
    other = ReportConfiguration({}, [run(9, {"final/success_gap1": 0.0, "final/success_gap2": 1.0})], label="other")
    tables = {t.protocol: t for t in success_per_gap([person, other])}
    assert list(tables) == ["report", "heldout", "sampled", "friction/mu0.4"]
    assert tables["report"].gaps == [1, 2] and [r.label for r in tables["report"].rows] == ["RLHF CNN, person", "other"]
    assert [r.label for r in tables["heldout"].rows] == ["RLHF CNN, person"] and tables["heldout"].gaps == [1, 6]
    row = tables["heldout"].rows[0]
    assert row.success[6].n == 3 and row.success[6].mean == pytest.approx(2 / 3)
    assert row.success[6].se == pytest.approx(se([1.0, 0.0, 1.0])) and row.distinct == {1: 3, 6: 1}
    text = markdown_success_per_gap(tables["heldout"])
    assert "| configuration | seeds | gap 1 | gap 6 |" in text
    assert f"| RLHF CNN, person | 3 | 1.00 ± 0.00 (3) | 0.67 ± {se([1.0, 0.0, 1.0]):.2f} (1) |" in text
    assert "| other | 1 | 0.00 ± – | 1.00 ± – |" in markdown_success_per_gap(tables["report"])


def test_the_report_shows_success_per_gap_under_each_protocol_its_runs_logged(report):
    text = report.files[0].read_text()
    assert [t.protocol for t in report.success_per_gap] == ["report", "heldout"]
    assert "### Success per gap under protocol `heldout`" in text and "(greedy actions)" in text
    rows = {r.label: r for r in report.success_per_gap[1].rows}
    assert list(rows) == ["RLHF linear"] and rows["RLHF linear"].success[3].mean == pytest.approx(np.mean(LINEAR_SUCCESS))


def test_configurations_told_apart_by_an_override_are_labelled_by_it_once():
    from bridge.study.rows import report_configurations
    from bridge.tracking.runs import RunRecord

    def run(i, friction, seed, with_key_tags=True):
        tags = {**FORWARD, "seed": str(seed), "overrides": f"sim.friction={friction}"}
        if with_key_tags:
            tags["sim.friction"] = str(friction)
        return RunRecord(f"r{i}", f"run{i}", "FINISHED", i, tags, {"final/success_mean": 1.0})

    configs = report_configurations([run(0, 0.4, 0), run(1, 0.4, 1), run(2, 0.3, 0)])
    assert sorted(c.label for c in configs) == ["forward RL (θ*) (sim.friction=0.3)", "forward RL (θ*) (sim.friction=0.4)"]
    older = report_configurations([run(0, 0.4, 0, False), run(1, 0.3, 0, False)])  # only the overrides line
    assert sorted(c.label for c in older) == ["forward RL (θ*) (overrides=sim.friction=0.3)",
                                              "forward RL (θ*) (overrides=sim.friction=0.4)"]


def test_seeds_run_on_different_machines_or_requeued_are_one_configuration():
    from bridge.study.rows import report_configurations
    from bridge.tracking.runs import RunRecord

    def run(i, seed, cpu, capability):
        tags = {**FORWARD, "seed": str(seed), "machine.cpu": cpu, "machine.cpu_capability": capability}
        return RunRecord(f"r{i}", f"run{i}", "FINISHED", i, tags, {"final/success_mean": 1.0})

    requeued = run(2, 2, "AMD EPYC (cpu family 26, model 2)", "AVX512")
    requeued.tags["preempted"] = "SIGTERM at round 3: requeued by Slurm"  # a seed Slurm stopped and restarted
    configs = report_configurations([run(0, 0, "AMD EPYC (cpu family 26, model 2)", "AVX512"),
                                     run(1, 1, "Intel Xeon (cpu family 6, model 85)", "AVX2"), requeued])
    assert len(configs) == 1 and len(configs[0].runs) == 3


def test_two_runs_are_compared_value_for_value_timings_aside(tmp_path):
    from mlflow.tracking import MlflowClient

    from bridge.tracking.runs import compare_runs

    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    experiment = client.create_experiment("bridge-rlhf")

    def run(name, loss_at_3=0.25, extra=False):
        run_id = client.create_run(experiment, run_name=name).info.run_id
        for step in range(5):
            client.log_metric(run_id, "train/loss_qvalue", loss_at_3 if step == 3 else 1.0 / (step + 1), step=step)
            client.log_metric(run_id, "time/round_s", 10.0 + step + len(name), step=step)  # a timing: never compared
        if extra:
            client.log_metric(run_id, "final/success_mean", 1.0, step=5)
        return run_id

    first, again, other, longer = run("a"), run("again"), run("b", loss_at_3=0.2500001), run("c", extra=True)
    same = compare_runs(client, first, client, again)
    assert same.same and same.values == 5 and "bit for bit (5 metric values" in same.sentence()
    parted = compare_runs(client, first, client, other)
    assert parted.first == (3, "train/loss_qvalue", 0.25, 0.2500001) and parted.differing == 1
    assert parted.sentence().startswith("the runs part at step 3, train/loss_qvalue: 0.25 against 0.2500001")
    assert compare_runs(client, first, client, longer).first == (5, "final/success_mean", None, 1.0)


def _tier_run(i, tier, method, seed, groups, minutes=10.0, queries=None):
    """A run of a suite tier: ``groups`` maps a gap group to (success, independent episodes)."""
    from bridge.tracking.runs import RunRecord

    prefix = "final/" if tier == "report" else "final/heldout/"
    metrics = {f"{prefix}success_groups_mean": sum(s for s, _ in groups.values()) / len(groups),
               f"{prefix}return_mean": 4.0, f"{prefix}optimum_mean": 5.0}
    for label, (success, independent) in groups.items():
        metrics[f"{prefix}success_gaps{label}"] = success
        metrics[f"{prefix}independent_gaps{label}"] = independent
    if queries is not None:
        metrics["final/queries"] = queries
    tags = {"choice.suite": tier, "seed": str(seed), "entry_point": method[0], "choice.experiment": method[1],
            f"choice.final_eval.{'report' if tier == 'report' else 'heldout'}": "x"}
    return RunRecord(f"r{i}", f"run{i}", "FINISHED", i * 1000, tags, metrics, end_time=i * 1000 + int(minutes * 60_000))


def test_the_leaderboard_puts_methods_against_tiers_and_says_which_pairs_differ():
    from bridge.study.leaderboard import leaderboard, markdown_leaderboard, tier_differences

    runs, i = [], 0
    for seed in range(3):
        for tier, good, bad in (("wide", 0.9, 0.2), ("layouts", 0.95, 0.9)):
            i += 1
            runs.append(_tier_run(i, tier, ("train", "general"), seed, {"1-4": (good, 30), "5-10": (good, 30)}))
            i += 1
            runs.append(_tier_run(i, tier, ("rlhf", "general_cnn"), seed,
                                  {"1-4": (bad + 0.01 * seed, 30), "5-10": (bad, 30)}, queries=400))
    from bridge.tracking.runs import RunRecord

    runs.append(RunRecord("x", "untiered", "FINISHED", 0, {"seed": "0"}, {}))
    notes = []
    board = leaderboard(runs, notes)
    assert list(board.cells) == ["train general", "rlhf general_cnn"] and board.tiers == ["layouts", "wide"]
    assert any("without a suite tier" in n for n in notes)
    cell = board.cells["rlhf general_cnn"]["wide"]
    assert cell.seeds == 3 and cell.episodes == 180 and cell.success.mean == pytest.approx(0.205)
    low, high = cell.pooled
    assert low < 0.205 < high and cell.labels.mean == 400 and cell.return_share.mean == pytest.approx(0.8)
    assert cell.minutes.mean == pytest.approx(10.0)
    verdicts = {d.tier: d.shown for d in tier_differences(board)}
    assert verdicts == {"wide": True, "layouts": True}
    text = markdown_leaderboard(board)
    assert "| train general | 0.95 ± 0.00" in text and "| rlhf general_cnn | wide | 3 | 180 |" in text
    with pytest.raises(ValueError, match=r"\+suite=<tier>"):
        leaderboard(runs[-1:], [])


def test_pairs_whose_intervals_overlap_show_no_difference():
    from bridge.study.leaderboard import leaderboard, markdown_differences, tier_differences

    runs = [_tier_run(10 * s + k, "friction", method, s, {"1-2": (v, 40)})
            for s in range(3) for k, (method, v) in enumerate(((("train", "a"), 0.5 + 0.2 * s),
                                                              (("train", "b"), 0.6 - 0.1 * s)))]
    (difference,) = tier_differences(leaderboard(runs, []))
    assert not difference.shown and "no difference shown" in markdown_differences([difference])
