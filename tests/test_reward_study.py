"""launch/report.py on runs of launch/reward_only.py: the reward study's figure, table and paired tests (here on
fabricated MLflow runs, whose metric histories hold the judge at every budget)."""

import math

import pytest

from bridge.study.report import write_report
from bridge.study.reward_study import holm_adjusted, pair_tests, reward_studies
from bridge.tracking.runs import open_client, select_runs

# strategy → seed → budget → held-out exact success; regret is 1 − success.
SUCCESS = {
    "random": {0: {10: 0.2, 25: 0.9}, 1: {10: 0.3, 25: 1.0}, 2: {10: 0.25, 25: 0.8}, 3: {10: 0.1, 25: 0.9}},
    "idrl": {0: {10: 0.7, 25: 0.8}, 1: {10: 0.9, 25: 1.0}, 2: {10: 0.8, 25: 0.9}, 3: {10: 0.7, 25: 0.9}},
    "entropy": {0: {10: 0.3, 25: 0.9}, 1: {10: 0.1, 25: 0.9}, 2: {10: 0.35, 25: 0.8}, 3: {10: 0.2, 25: 1.0}},
}
TAGS = {"entry_point": "reward_only", "choice.experiment": "reward_study", "choice.reward_model": "linear",
        "choice.feedback": "synthetic", "choice.agent": "egocentric", "choice.sim": "default"}


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    from mlflow.entities import Metric
    from mlflow.tracking import MlflowClient

    folder = tmp_path_factory.mktemp("store")
    uri = f"sqlite:///{folder / 'mlflow.db'}"
    client = MlflowClient(uri)
    experiment = client.create_experiment("bridge-reward-only", artifact_location=(folder / "art").as_uri())
    parent = client.create_run(experiment, run_name="sweep", tags={"sweep.role": "parent"}).info.run_id
    for strategy, seeds in SUCCESS.items():
        for seed, budgets in seeds.items():
            tags = {**TAGS, "choice.strategy": strategy, "seed": str(seed), "mlflow.parentRunId": parent,
                    "sweep": parent, "sweep.role": "job"}
            if (strategy, seed) == ("random", 1):  # stopped once, then continued to its end: the same study
                tags["error"] = "stopped by Ctrl-C (KeyboardInterrupt)"
            run = client.create_run(experiment, run_name=f"reward_study-{strategy}-seed{seed}", tags=tags,
                                    start_time=10 + seed).info.run_id
            metrics = []
            for budget, success in budgets.items():
                metrics += [Metric("reward_exact/heldout_success", success, 0, budget),
                            Metric("reward_exact/heldout_regret", 1 - success, 0, budget),
                            Metric("reward_exact/train_success", 1.0, 0, budget)]
            client.log_batch(run, metrics=metrics)
            client.set_terminated(run)
    return {"uri": uri, "client": client, "parent": parent}


def test_the_study_reads_every_budget_of_every_seed_from_the_runs_histories(store):
    client = open_client(store["uri"])
    selection = select_runs(client, parents=[store["parent"]])
    (name, curves), = reward_studies(client, selection.runs, {}, []).items()
    assert [c.strategy for c in curves] == ["random", "entropy", "idrl"]  # the baseline first, then in order
    idrl = curves[2]
    assert idrl.budgets == [10, 25] and idrl.seeds == ["0", "1", "2", "3"]
    assert idrl.estimate("success", 10).mean == pytest.approx(0.775)
    assert idrl.estimate("regret", 25).mean == pytest.approx(0.1)


def test_two_studies_that_read_alike_are_both_kept(store):
    import dataclasses

    client = open_client(store["uri"])
    runs = select_runs(client, parents=[store["parent"]]).runs
    other = [dataclasses.replace(r, tags={**r.tags, "choice.feedback": "person"}) for r in runs]  # not in the name
    studies = reward_studies(client, [*runs, *other], {}, [])
    assert len(studies) == 2 and all(len(curves) == 3 for curves in studies.values())


def test_pairs_are_tested_seed_by_seed_and_only_a_consistent_difference_is_shown(store):
    client = open_client(store["uri"])
    (curves,) = reward_studies(client, select_runs(client, parents=[store["parent"]]).runs, {}, []).values()
    tests = {(t.budget, t.a, t.b): t for t in pair_tests(curves)}
    assert len(tests) == 6  # three pairs at each of two budgets
    assert tests[10, "random", "idrl"].differs and tests[10, "random", "idrl"].difference.mean == pytest.approx(-0.5625)
    assert not tests[10, "random", "entropy"].differs
    assert not any(t.differs for (budget, *_), t in tests.items() if budget == 25)


def test_holm_adjusts_each_p_by_its_rank_and_keeps_their_order():
    assert holm_adjusted([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert holm_adjusted([0.5, 0.9]) == pytest.approx([1.0, 1.0])


def test_the_report_of_the_sweep_draws_tables_and_tests_the_study(store, tmp_path):
    client = open_client(store["uri"])
    report = write_report(client, select_runs(client, parents=[store["parent"]]), tmp_path)
    text = (tmp_path / "report.md").read_text()
    assert text.startswith("# The reward study") and "## Table 2" not in text
    assert "![The reward study](reward_study.png)" in text
    mean = sum(SUCCESS["idrl"][s][10] for s in range(4)) / 4
    se = math.sqrt(sum((SUCCESS["idrl"][s][10] - mean) ** 2 for s in range(4)) / 3 / 4)
    assert f"| idrl | 4 | {mean:.2f} ± {se:.2f} |" in text
    assert "- 10 labels: random − idrl = -0.56" in text
    assert "- 25 labels: no difference shown between any of the 3 pairs" in text
    assert (tmp_path / "reward_study.png").stat().st_size > 10_000 and tmp_path / "reward_study.png" in report.files
