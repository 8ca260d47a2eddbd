"""Replaying a patience over finished runs' probes (bridge.agents.plateau, launch/plateaus.py)."""

import importlib.util
from pathlib import Path

import pytest

from bridge.agents.plateau import replay

ROOT = Path(__file__).resolve().parents[1]


def load_tool():
    spec = importlib.util.spec_from_file_location("plateaus_cli", ROOT / "launch" / "plateaus.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_replay_stops_where_the_trainer_would_and_says_what_came_after():
    # A final training from 100 000 transitions, probed every 10 000: best 0.6 at its second probe.
    probes = [(110_000, 0.5), (120_000, 0.6), (130_000, 0.6), (140_000, 0.4), (150_000, 0.6), (160_000, 0.8)]
    stopped = replay(probes, start=100_000, patience=30_000)
    assert (stopped.stopped_at, stopped.probe_at_stop) == (50_000, 0.6)  # 30 000 after the best, none above it
    assert stopped.best_after_stop == 0.8 and stopped.cut_an_improvement and stopped.saved == 10_000
    patient = replay(probes, start=100_000, patience=40_000)
    assert patient.stopped_at is None and not patient.cut_an_improvement and patient.saved == 0
    assert patient.trained == 60_000 and patient.last_probe == 0.8


def test_a_probe_that_passed_on_every_gap_ends_the_replay_as_solved():
    probes = [(10_000, 0.9), (20_000, 0.9), (30_000, 0.9), (40_000, 0.9)]
    assert replay(probes, 0, 20_000, per_gap_min=[0.6, 0.6, 0.6, 0.6]).stopped_at == 30_000
    assert replay(probes, 0, 20_000, per_gap_min=[0.6, 0.96, 0.6, 0.6]).stopped_at is None  # solved first


def test_a_replay_refuses_what_it_cannot_replay():
    with pytest.raises(ValueError, match="no probes"):
        replay([], 0, 10_000)
    with pytest.raises(ValueError, match="2 per-gap minima for 1 probes"):
        replay([(1, 0.5)], 0, 10_000, per_gap_min=[0.5, 0.5])


def test_the_tool_replays_the_runs_of_a_store(tmp_path, capsys):
    from mlflow.tracking import MlflowClient

    plateaus = load_tool()
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(uri)
    experiment = client.create_experiment("bridge-rlhf")
    for name, means in (("stuck", [0.7, 0.7, 0.7, 0.7, 0.7]), ("rising", [0.3, 0.5, 0.7, 0.9, 1.0])):
        run = client.create_run(experiment, run_name=name).info.run_id
        for k, frames in enumerate((4000, 8000)):  # two rounds of 4 000 transitions, then the final training
            client.log_metric(run, "policy/frames", frames, step=k)
        for i, mean in enumerate(means):
            step = 8000 + 10_000 * (i + 1)
            client.log_metric(run, "probe/success_mean", mean, step=step)
            client.log_metric(run, "probe/success_gap1", mean, step=step)
        client.set_terminated(run)
    assert plateaus.main(["--tracking-uri", uri, "--patience", "30000"]) == 0
    out = capsys.readouterr().out
    stuck = next(line.split() for line in out.splitlines() if line.startswith("stuck"))
    rising = next(line.split() for line in out.splitlines() if line.startswith("rising"))
    assert stuck[1:6] == ["30000", "5", "50000", "40000", "0.70"]  # trained 50 000, stopped 30 000 after its best
    assert rising[4] == "-"  # a new best at every probe
    assert "2 runs with two probes or more; over the patiences replayed, 1 stops, 0 of which cut an improvement" in out


def test_the_tool_refuses_a_store_that_does_not_exist(tmp_path, capsys):
    plateaus = load_tool()
    assert plateaus.main(["--tracking-uri", f"sqlite:///{tmp_path / 'none.db'}"]) == 2
    assert "no MLflow database" in capsys.readouterr().err and not (tmp_path / "none.db").exists()
    with pytest.raises(SystemExit):
        plateaus.main(["--patience", "0"])
