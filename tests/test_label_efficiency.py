"""The label-efficiency preset composes into the sweep it promises, and launch/report.py turns its runs (here
fabricated in a temporary MLflow store) into the figure and the table, with means and standard errors
computed by hand."""

import math
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from bridge.experiment import check_preset
from bridge.study.label_efficiency import MEASURES, labels_of, split_studies
from bridge.study.report import write_report
from bridge.tracking.runs import RunRecord, open_client, select_runs
from composing import job as job_of

ROOT = Path(__file__).resolve().parents[1]
STRATEGIES = ("random", "disagreement", "entropy", "info_gain")
BUDGETS = (25, 100, 400)


@pytest.fixture
def compose_job(compose):
    """``compose_job(*overrides)``: ``+experiment=label_efficiency`` with a job's overrides, as launch/rlhf.py
    composes it (its ``hydra`` node too, the current job's)."""
    return lambda *overrides: compose("rlhf", "+experiment=label_efficiency", *overrides, hydra=True)


def sweep_jobs(cfg, *command_line: str) -> list[list[str]]:
    """The jobs Hydra's basic sweeper makes of the preset's sweep and a command line (which it appends)."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    params = [f"{k}={v}" for k, v in cfg.hydra.sweeper.params.items()] + list(command_line)
    (batch,) = BasicSweeper.split_arguments(OverridesParser.create().parse_overrides(params), None)
    return batch


def test_the_preset_sweeps_budgets_strategies_and_seeds_and_the_command_line_seed_wins(compose_job):
    cfg = compose_job()
    jobs = sweep_jobs(cfg)
    assert len(jobs) == len(BUDGETS) * len(STRATEGIES) * 3
    assert {tuple(j) for j in jobs} >= {("schedule.total_queries=25", "query=info_gain", "seed=2")}
    assert {j[-1] for j in sweep_jobs(cfg, "seed=5,6")} == {"seed=5", "seed=6"}
    assert len(sweep_jobs(cfg, "seed=5,6")) == len(BUDGETS) * len(STRATEGIES) * 2
    assert cfg.hydra.callbacks.mlflow_sweep._target_ == "bridge.tracking.sweep.MlflowSweepCallback"


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_every_job_is_trained_like_general_with_one_ensemble_and_a_name_of_its_own(strategy, compose_job, compose):
    from hydra.utils import instantiate

    from bridge.experiment import ensemble_size, make_ensemble, make_loop_config, make_reward_trainer

    cfg = compose_job(f"query={strategy}", "schedule.total_queries=25", "seed=2")
    check_preset(cfg, "rlhf")
    job = OmegaConf.to_container(job_of(cfg), resolve=True)
    assert job["name"] == f"label_efficiency-{strategy}-q25-seed2"
    assert job["sim"]["gap_position"] == "random" and job["sim"]["heldout_fraction"] == 0.25
    assert set(job["final_eval"]) == {"report", "sampled", "layouts", "heldout"}
    query = instantiate(cfg.query)
    assert ensemble_size(cfg, query) == 3  # launch/rlhf.py's ensemble: the same for all, random's included
    assert cfg.reward_model.ensemble_size == 3 and cfg.reward_model.model._target_.endswith("LinearRewardModel")
    reward = make_reward_trainer(cfg, make_ensemble(cfg, ensemble_size(cfg, query)))
    assert reward.settings.buffer >= max(BUDGETS)  # every label is fitted on
    loop, general = make_loop_config(cfg), make_loop_config(compose("rlhf", "+experiment=general"))
    assert loop.policy_episodes == general.policy_episodes and loop.final == general.final  # the loop's full budget
    assert cfg.agent.name == "egocentric" and "report_row" not in cfg


# Fabricated runs: (strategy, budget) → per seed (heldout success, heldout return, heldout optimum, cosine).
RUNS = {
    ("random", 25): [(0.2, 3.0, 6.0, 0.80), (0.4, 4.5, 6.0, 0.85), (0.9, 6.0, 6.0, 0.90)],
    ("random", 100): [(1.0, 6.0, 6.0, 0.95), (0.8, 4.8, 6.0, 0.93)],
    ("disagreement", 25): [(0.5, 3.0, 5.0, 0.70), (0.7, 4.0, 5.0, 0.74), (None, None, None, 0.78)],
    ("disagreement", 100): [(1.0, 5.0, 5.0, 0.97)],
}
SWEEP_TAGS = {"entry_point": "rlhf", "choice.experiment": "label_efficiency", "choice.reward_model": "linear",
              "choice.feedback": "synthetic", "choice.schedule": "hyperbolic", "choice.agent": "fast",
              "choice.sim": "default", "choice.final_eval.heldout": "heldout"}


def se(values):
    mean = sum(values) / len(values)
    return math.sqrt(sum((v - mean) ** 2 for v in values) / (len(values) - 1) / len(values))


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """A sweep's parent with the runs of RUNS as its children, an older duplicate of one seed, and one
    Table 2 run of a single budget beside them in the same experiment."""
    from mlflow.entities import Metric, Param
    from mlflow.tracking import MlflowClient

    folder = tmp_path_factory.mktemp("store")
    uri = f"sqlite:///{folder / 'mlflow.db'}"
    client = MlflowClient(uri)
    experiment = client.create_experiment("bridge-rlhf", artifact_location=(folder / "art").as_uri())
    parent = client.create_run(experiment, run_name="sweep", tags={"sweep.role": "parent"}).info.run_id

    def run(name, tags, metrics, params, start, child=True):
        extra = {"mlflow.parentRunId": parent, "sweep": parent, "sweep.role": "job"} if child else {}
        run_id = client.create_run(experiment, run_name=name, tags={**tags, **extra}, start_time=start).info.run_id
        client.log_batch(run_id, metrics=[Metric(k, v, 0, 6) for k, v in metrics.items()],
                         params=[Param(k, v) for k, v in params.items()])
        client.set_terminated(run_id)

    run("label_efficiency-random-q25-seed0-older", {**SWEEP_TAGS, "choice.query": "random", "seed": "0",
        "overrides": "schedule.total_queries=25", "schedule.total_queries": "25"},
        {"final/heldout/success_mean": 0.0, "final/cosine_theta": 0.0}, {"schedule.total_queries": "25"}, 1)
    for (strategy, budget), seeds in RUNS.items():
        for seed, (success, ret, optimum, cosine) in enumerate(seeds):
            metrics = {"final/cosine_theta": cosine, "final/success_mean": 1.0, "final/return_mean": 6.0}
            if success is not None:
                metrics.update({"final/heldout/success_mean": success, "final/heldout/return_mean": ret,
                                "final/heldout/optimum_mean": optimum})
            tags = {**SWEEP_TAGS, "choice.query": strategy, "seed": str(seed),
                    "overrides": f"schedule.total_queries={budget}", "schedule.total_queries": str(budget)}
            run(f"label_efficiency-{strategy}-q{budget}-seed{seed}", tags, metrics,
                {"schedule.total_queries": str(budget)}, 10 + seed)
    linear = {**SWEEP_TAGS, "choice.experiment": "rlhf_linear", "choice.query": "random", "seed": "0"}
    run("rlhf_linear-seed0", linear, {"final/return_mean": 6.1, "final/success_mean": 1.0},
        {"schedule.total_queries": "400"}, 20, child=False)
    return {"uri": uri, "client": client, "parent": parent}


@pytest.fixture(scope="module")
def report(store, tmp_path_factory):
    client = open_client(store["uri"])
    return write_report(client, select_runs(client, experiments=["bridge-rlhf"]), tmp_path_factory.mktemp("report"))


def test_each_strategy_is_a_line_of_means_and_standard_errors_over_seeds(report):
    lines = {line.label: line for line in report.label_efficiency}
    assert list(lines) == ["random", "disagreement"]  # the baseline first
    random25, random100 = lines["random"].points
    assert (random25.labels, random25.seeds, random100.labels) == (25, ["0", "1", "2"], 100)
    success, share, cosine = (random25.values[m.key] for m in MEASURES)
    # seed 0's older run (success 0) is replaced by its latest; by hand: 0.2, 0.4, 0.9; shares 0.5, 0.75, 1.0
    assert success.mean == pytest.approx(0.5) and success.se == pytest.approx(math.sqrt(0.13 / 3))
    assert share.mean == pytest.approx(0.75) and share.se == pytest.approx(0.25 / math.sqrt(3))
    assert cosine.mean == pytest.approx(0.85) and cosine.se == pytest.approx(0.05 / math.sqrt(3))
    assert random100.values["return_share"].mean == pytest.approx(0.9)
    assert random100.values["return_share"].se == pytest.approx(se([1.0, 0.8]))
    disagreement25, disagreement100 = lines["disagreement"].points
    # seed 2 has no held-out evaluation: two seeds for success and share, three for the cosine
    assert disagreement25.values["success"].n == 2 and disagreement25.values["success"].mean == pytest.approx(0.6)
    assert disagreement25.values["return_share"].mean == pytest.approx(0.7)
    cosine = disagreement25.values["cosine"]
    assert cosine.n == 3 and cosine.mean == pytest.approx(0.74) and cosine.se == pytest.approx(0.04 / math.sqrt(3))
    assert disagreement100.values["success"].n == 1 and math.isnan(disagreement100.values["success"].se)


def test_the_table_and_the_figure_are_in_the_report_and_the_study_is_kept_out_of_table2(report):
    from PIL import Image

    text = report.files[0].read_text()
    section = text.split("## Label efficiency")[1]
    assert "| random | 25 | 3 | 0.50 ± 0.21 | 0.75 ± 0.14 | 0.85 ± 0.03 |" in section
    assert "| disagreement | 100 | 1 | 1.00 ± – | 1.00 ± – | 0.97 ± – |" in section
    assert "![Label efficiency](label_efficiency.png)" in section
    assert [r.label for r in report.table2] == ["RLHF linear"] and report.table2[0].ret.n == 1  # only rlhf_linear
    notes = " ".join(report.notes)
    assert "10 run(s) of a label-efficiency study" in notes  # the older duplicate of a seed among them
    lacking = "final/heldout/success_mean, final/heldout/return_mean, final/heldout/optimum_mean"
    assert f"1 run(s) without {lacking}: label_efficiency-disagreement-q25-seed2 (seed 2)." in notes
    figure = next(p for p in report.files if p.name == "label_efficiency.png")
    with Image.open(figure) as image:
        assert image.format == "PNG" and image.size[0] > 1000


def test_the_command_on_the_studys_sweep_writes_a_label_efficiency_report_and_logs_it_to_the_parent(store, tmp_path,
                                                                                                     capsys):
    import importlib.util

    spec = importlib.util.spec_from_file_location("report_cli", ROOT / "launch" / "report.py")
    cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cli)
    assert cli.main(["--parent", store["parent"], "--tracking-uri", store["uri"], "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("# Label efficiency") and "## Table 2" not in out  # the sweep holds the study only
    assert "| random | 100 | 2 | 0.90 ± 0.10 | 0.90 ± 0.10 | 0.94 ± 0.01 |" in out
    artifacts = {a.path for a in store["client"].list_artifacts(store["parent"], "report")}
    assert artifacts == {"report/report.md", "report/label_efficiency.png", "report/label_efficiency.csv"}


def test_the_points_written_as_csv_read_back_as_the_same_lines(report, tmp_path):
    from bridge.study.label_efficiency import read_points

    csv_file = next(p for p in report.files if p.name == "label_efficiency.csv")
    again = read_points(csv_file)
    assert [(line.label, line.strategy, line.study) for line in again] == [
        (line.label, line.strategy, line.study) for line in report.label_efficiency]
    for line, back in zip(report.label_efficiency, again):
        for point, read in zip(line.points, back.points, strict=True):
            assert (read.labels, read.seeds, read.runs) == (point.labels, point.seeds, point.runs)
            assert read.source == point.source and read.source.startswith("MLflow runs of 19")  # fabricated starts
            for key, value in point.values.items():
                assert read.values[key].n == value.n
                assert read.values[key].mean == pytest.approx(value.mean, nan_ok=True)
                assert read.values[key].se == pytest.approx(value.se, nan_ok=True)


def test_a_later_sweep_of_one_budget_is_drawn_with_an_earlier_studys_points(report, tmp_path, capsys):
    """A sweep of 50 labels alone is no study; with the earlier report's points it is one: its point goes
    between theirs, and where both have a point (disagreement at 100) the runs' point wins, with a note."""
    import importlib.util

    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path / 'later.db'}"
    client = MlflowClient(uri)
    experiment = client.create_experiment("bridge-rlhf", artifact_location=(tmp_path / "art").as_uri())
    parent = client.create_run(experiment, run_name="sweep", tags={"sweep.role": "parent"}).info.run_id
    later = {("random", 50): [0.6, 0.8], ("disagreement", 100): [0.2, 0.4]}
    for (strategy, budget), successes in later.items():
        for seed, success in enumerate(successes):
            tags = {**SWEEP_TAGS, "choice.query": strategy, "seed": str(seed), "mlflow.parentRunId": parent,
                    "sweep": parent, "sweep.role": "job", "overrides": f"schedule.total_queries={budget}"}
            run_id = client.create_run(experiment, run_name=f"{strategy}-q{budget}-seed{seed}", tags=tags).info.run_id
            for key, value in {"final/heldout/success_mean": success, "final/heldout/return_mean": 3.0,
                               "final/heldout/optimum_mean": 6.0, "final/cosine_theta": 0.9}.items():
                client.log_metric(run_id, key, value)
            client.log_param(run_id, "schedule.total_queries", str(budget))
            client.set_terminated(run_id)
    earlier = next(p for p in report.files if p.name == "label_efficiency.csv")
    spec = importlib.util.spec_from_file_location("report_cli", ROOT / "launch" / "report.py")
    cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cli)
    out = tmp_path / "out"
    assert cli.main(["--parent", parent, "--tracking-uri", uri, "--out", str(out), "--points", str(earlier)]) == 0
    text, err = capsys.readouterr()
    assert text.startswith("# Label efficiency") and "## Table 2" not in text  # one budget, still a study
    assert "| random | 25 | 3 | 0.50 ± 0.21 | 0.75 ± 0.14 | 0.85 ± 0.03 | MLflow runs of 1970-01-01 |" in text
    assert "| random | 50 | 2 | 0.70 ± 0.10 | 0.50 ± 0.00 | 0.90 ± 0.00 | MLflow runs of 20" in text
    assert "| disagreement | 100 | 2 | 0.30 ± 0.10 |" in text and "| disagreement | 100 | 1 |" not in text
    assert "replace those of label_efficiency.csv for disagreement at 100 labels" in err
    from bridge.study.label_efficiency import read_points

    merged = {line.strategy: [p.labels for p in line.points] for line in read_points(out / "label_efficiency.csv")}
    assert merged == {"random": [25, 50, 100], "disagreement": [25, 100]}


def test_a_file_of_points_that_does_not_read_is_named_with_what_is_wrong(tmp_path):
    from bridge.study.label_efficiency import read_points
    from bridge.tracking.runs import ReportError

    with pytest.raises(ReportError, match="no such file"):
        read_points(tmp_path / "missing.csv")
    (tmp_path / "table.csv").write_text("strategy,labels\nrandom,25\n")
    with pytest.raises(ReportError, match="no column study, seeds, source, runs, success_mean"):
        read_points(tmp_path / "table.csv")
    columns = "study,strategy,labels,seeds,source,runs," + ",".join(
        f"{m.key}_{part}" for m in MEASURES for part in ("mean", "se", "n"))
    (tmp_path / "bad.csv").write_text(columns + "\nx,random,many,0,hand,,0.5,,1,0.5,,1,0.9,,1\n")
    with pytest.raises(ReportError, match="bad.csv, row 2, column labels: invalid literal"):
        read_points(tmp_path / "bad.csv")
    (tmp_path / "nan.csv").write_text(columns + "\nx,random,25,0,hand,,0.5,,1,0.5,,x,0.9,,1\n")
    with pytest.raises(ReportError, match="row 2, column return_share_n"):
        read_points(tmp_path / "nan.csv")
    row = "x,random,25,0,hand,,0.5,,1,0.5,,1,0.9,,1"
    (tmp_path / "short.csv").write_text(columns + "\n" + row[:-6] + "\n")
    with pytest.raises(ReportError, match="short.csv, row 2: too short, no cosine_se, cosine_n"):
        read_points(tmp_path / "short.csv")
    (tmp_path / "twice.csv").write_text("\n".join([columns, row, row]) + "\n")
    with pytest.raises(ReportError, match="row 3: random at 25 labels of x is given twice"):
        read_points(tmp_path / "twice.csv")
    (tmp_path / "bom.csv").write_text("\ufeff" + columns + "\n" + row + "\n")  # as a spreadsheet saves it
    assert [p.labels for p in read_points(tmp_path / "bom.csv")[0].points] == [25]
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "bom.csv").write_text(columns + "\n" + row.replace(",25,", ",50,") + "\n")
    (tmp_path / "again.csv").write_text(columns + "\n" + row + "\n")
    from bridge.study.label_efficiency import read_all_points

    joined = read_all_points([tmp_path / "bom.csv", tmp_path / "other" / "bom.csv"])  # two files of one name
    assert [p.labels for p in joined[0].points] == [25, 50]
    with pytest.raises(ReportError, match="random at 25 labels of x is in both .*bom.csv and .*again.csv"):
        read_all_points([tmp_path / "bom.csv", tmp_path / "again.csv"])


def record(run_id, query, tags=None):
    return RunRecord(run_id, run_id, "FINISHED", 0, {"entry_point": "rlhf", "choice.query": query, "seed": "0",
                                                     **(tags or {})}, {})


def test_a_study_is_one_strategy_at_several_numbers_of_labels_read_from_the_logged_parameters():
    runs = [record("a", "random"), record("b", "random"), record("c", "entropy"),
            record("d", "random", {"choice.experiment": "other"}), record("e", "random", {"entry_point": "train"})]
    params = {"a": {"schedule.total_queries": "50"}, "b": {"schedule.total_queries": "100"},
              "c": {"schedule.total_queries": "50"}, "d": {"schedule.total_queries": "50"}, "e": {}}
    (study,), others = split_studies(runs, params)
    assert sorted(r.run_id for r in study) == ["a", "b", "c"] and [r.run_id for r in others] == ["d", "e"]
    assert {r.tags["schedule.total_queries"] for r in study} == {"50", "100"}  # the grouping tells them apart
    assert labels_of(record("f", "random", {"schedule.total_queries": "25"}), {}) == 25  # a tag, without parameters
    assert split_studies(runs[:1] + runs[2:], params)[0] == []  # one number of labels per strategy: no study


def test_points_of_another_study_are_drawn_as_they_are_with_a_note():
    from bridge.study.estimates import Estimate
    from bridge.study.label_efficiency import Line, Point, merge_points

    def line(study, labels):
        values = {m.key: Estimate(0.5, 0.1, 3) for m in MEASURES}
        return Line("random", "random", [Point(n, ["0", "1", "2"], values, "here") for n in labels], study)

    notes = []
    merged = merge_points([line("experiment=label_efficiency", [25, 100])],
                          [line("experiment=label_efficiency, agent=egocentric", [50])], notes, "old.csv")
    assert [(m.label, [p.labels for p in m.points]) for m in merged] == [
        ("random (experiment=label_efficiency)", [25, 100]),
        ("random (experiment=label_efficiency, agent=egocentric)", [50])]  # two studies: named apart
    assert notes == ["no run of this report is of the study experiment=label_efficiency, agent=egocentric of "
                     "old.csv: its points are drawn as they are."]
