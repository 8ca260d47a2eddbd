"""launch/rounds.py reads one RLHF run's rounds back from MLflow (here a run fabricated in a temporary store) as a
table with a row per round, the per-gap metrics one cell each."""

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """Two runs of one name (the later one with three rounds, the second one's sampled return missing) in
    another experiment than the default."""
    from mlflow.tracking import MlflowClient

    folder = tmp_path_factory.mktemp("rounds")
    uri = f"sqlite:///{folder / 'mlflow.db'}"
    client = MlflowClient(uri)
    experiment = client.create_experiment("bridge-rlhf", artifact_location=(folder / "art").as_uri())
    older = client.create_run(experiment, run_name="person_cnn-seed0", start_time=1).info.run_id
    quoted = client.create_run(experiment, run_name="Anna's run").info.run_id
    client.log_metric(quoted, "queries/round", 7, step=0)
    client.log_metric(older, "queries/round", 99, step=0)
    run_id = client.create_run(experiment, run_name="person_cnn-seed0", start_time=2).info.run_id
    for step, (labels, ret, greedy) in enumerate([(40, -1.0, (1.0, 0.0)), (26, None, (1.0, 0.5)),
                                                  (25, 2.5, (1.0, 1.0))]):
        client.log_metric(run_id, "queries/round", labels, step=step)
        if ret is not None:
            client.log_metric(run_id, "policy/sampled_return", ret, step=step)
        for gap, success in enumerate(greedy, start=1):
            client.log_metric(run_id, f"policy/greedy_success_gap{gap}", success, step=step)
        client.log_metric(run_id, "reward/loss", 0.7 - 0.1 * step, step=step)
    client.log_metric(run_id, "final/success_mean", 1.0, step=30000)  # not a round's metric
    return {"uri": uri, "run": run_id, "older": older}


def cli():
    spec = importlib.util.spec_from_file_location("rounds_cli", ROOT / "launch" / "rounds.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_run_named_is_its_latest_and_each_round_is_a_row(store, capsys):
    assert cli().main(["person_cnn-seed0", "--tracking-uri", store["uri"], "--metric", "reward/loss"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"# person_cnn-seed0 ({store['run']})")
    rows = [line for line in out.splitlines() if line.startswith("| ")]
    assert rows[0] == "| round | labels | sampled return | reward/loss | greedy success per gap |"
    assert rows[1:] == ["| 0 | 40 | -1.00 | 0.70 | 1.00 0.00 |", "| 1 | 26 | – | 0.60 | 1.00 0.50 |",
                        "| 2 | 25 | 2.50 | 0.50 | 1.00 1.00 |"]


def test_an_unknown_run_or_metric_is_one_line_naming_it(store, capsys):
    assert cli().main(["no-such-run", "--tracking-uri", store["uri"]]) == 2
    assert "no MLflow run with the id or name 'no-such-run'" in capsys.readouterr().err
    assert cli().main([store["run"], "--tracking-uri", store["uri"], "--metric", "reward/los"]) == 2
    err = capsys.readouterr()
    assert "logged no metric 'reward/los'" in err.err and err.out == ""
    assert cli().main([store["run"], "--tracking-uri", store["uri"], "--metric", "final/success_mean"]) == 2
    assert "'final/success_mean': logged at no round's step (a round's metrics are logged at steps 0–2" in (
        capsys.readouterr().err)
    assert cli().main([store["older"], "--tracking-uri", store["uri"]]) == 0  # by id: that run, not the latest
    assert "| 0 | 99 |" in capsys.readouterr().out
    assert cli().main(["Anna's run", "--tracking-uri", store["uri"]]) == 0  # a quote in the name
    assert "| 0 | 7 |" in capsys.readouterr().out


def test_the_first_round_each_gap_was_reached_is_printed_below_the_table(store, capsys):
    from mlflow.tracking import MlflowClient

    from bridge.study.rounds import first_rounds
    from bridge.tracking.runs import ReportError

    client = MlflowClient(store["uri"])
    # Gap 1 at 1.00 from round 0; gap 2 above 0 from round 1, at 1.00 from round 2.
    assert first_rounds(client, store["run"], "policy/greedy_success_gap") == {1: 0, 2: 1}
    assert first_rounds(client, store["run"], "policy/greedy_success_gap", reached=1.0) == {1: 0, 2: 2}
    assert first_rounds(client, store["run"], "policy/greedy_success_gap", reached=1.5) == {1: None, 2: None}
    with pytest.raises(ReportError, match="logged no metric policy/sampled_success_gap<gap>"):
        first_rounds(client, store["run"])
    assert cli().main([store["run"], "--tracking-uri", store["uri"]]) == 0
    out = capsys.readouterr().out
    assert "first round with greedy success 1.00, gaps 1–2: 0 2" in out
    assert "a bridge in the sampled episodes" not in out  # the run logged no sampled success: no line
