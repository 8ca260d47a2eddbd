"""The benchmark suite's tiers (conf/suite/): they compose for every entry point that trains, their held-out tasks
never reach training, their shipped certificates agree with the search, and their figures pool gap groups."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bridge.agents.eval_protocols import HeldoutProtocol, LayoutsProtocol, protocol_metrics
from bridge.agents.evaluate import GapEvaluation, check_gap_groups, group_results
from bridge.checks import ConfigError, check_before_work
from bridge.configs import task_settings
from bridge.sim.certificates import LAYOUTS, SOLUTIONS, Certificates, layouts_key, solution_key
from bridge.sim.distribution import HELDOUT, TRAIN, TaskDistribution, task_distribution
from composing import job

ROOT = Path(__file__).resolve().parents[1]
TIERS = sorted(p.stem for p in (ROOT / "conf" / "suite").glob("*.yaml"))
HELD_OUT_TIERS = [t for t in TIERS if t != "report"]


@pytest.fixture
def tier_config(compose):
    """``tier_config(entry_point, tier, *overrides)``: the job config with ``+suite=<tier>`` after any
    ``+experiment=…`` of ``overrides`` (as the docs say to write it) and before the others, as inside the job."""
    def composed(entry, tier, *overrides):
        presets = [o for o in overrides if o.startswith("+experiment=")]
        others = [o for o in overrides if o not in presets]
        return job(compose(entry, *presets, f"+suite={tier}", *others, hydra=True))

    return composed


def test_the_suite_has_the_tiers_the_docs_name():
    assert {"report", "layouts", "friction", "wide"} <= set(TIERS)


@pytest.mark.parametrize("tier", TIERS)
@pytest.mark.parametrize("entry", ["train", "rlhf", "reward_only"])
def test_each_tier_composes_and_passes_every_check(tier_config, tier, entry):
    if entry == "reward_only" and tier == "report":
        pytest.skip("the reward-only mode judges held-out tasks; the report's tier has none")
    cfg = tier_config(entry, tier)
    settings = check_before_work(cfg, entry)  # the shipped certificates: no search here
    assert cfg.suite.name == tier and settings.gaps == tuple(g for group in cfg.suite.gap_groups for g in group)
    if tier != "report":
        assert cfg.final_eval.heldout.heldout_mu == "centres"
        assert task_distribution(settings).holds_out_anything()


def test_a_tiers_run_has_its_own_folder_and_name(compose):
    from hydra.core.hydra_config import HydraConfig

    folders = set()
    for tier in ("layouts", "wide"):
        cfg = compose("train", f"+suite={tier}", hydra=True)
        folders.add(HydraConfig.get().run.dir)
        assert HydraConfig.get().run.dir.endswith(f"train/{tier}/{cfg.name}")
    assert len(folders) == 2


def heldout_tasks(settings):
    distribution = task_distribution(settings)
    return distribution, HeldoutProtocol("centres").tasks(distribution, np.random.default_rng(0))[""]


@pytest.mark.parametrize("tier", HELD_OUT_TIERS)
def test_held_out_tasks_never_appear_in_training_episodes(tier_config, tier):
    settings = task_settings(tier_config("train", tier).sim)
    distribution, held = heldout_tasks(settings)
    held_bands = distribution.friction_bands(HELDOUT)
    assert held and all(t.right_support_x in distribution.layouts(t.gap, HELDOUT)
                        or any(lo <= t.friction <= hi for lo, hi in held_bands) for t in held)
    rng = np.random.default_rng(1)
    for _ in range(3000):  # what an environment's reset draws (bridge.sim.distribution.draw_episode)
        task = distribution.draw(rng, TRAIN)
        assert task.right_support_x not in distribution.layouts(task.gap, HELDOUT)
        assert not any(lo < task.friction < hi for lo, hi in held_bands)
        assert task.right_support_x in distribution.all_layouts(task.gap)


@pytest.mark.parametrize("tier", TIERS)
def test_every_tier_ships_its_certificates(tier_config, tier):
    cfg = tier_config("train", tier)
    settings = task_settings(cfg.sim)
    keys = [layouts_key(settings.grid_size, settings.lowest_friction, settings.max_blocks, g) for g in settings.gaps]
    shipped = json.loads(LAYOUTS.shipped.read_text())
    assert all(k in shipped for k in keys), [k for k in keys if k not in shipped]
    if tier != "report":
        solutions = json.loads(SOLUTIONS.shipped.read_text())
        distribution, held = heldout_tasks(settings)
        training = LayoutsProtocol().tasks(distribution, np.random.default_rng(0))[""]
        missing = [t for t in [*held, *training]
                   if solution_key(settings, t.gap, t.right_support_x, t.friction) not in solutions]
        assert not missing, missing[:5]


def test_shipped_certificates_agree_with_the_search_on_a_sample(tier_config):
    """A seeded sample of the shipped answers of the wide and friction tiers, searched again."""
    from bridge.sim.search import solve_layout

    rng = np.random.default_rng(7)
    solutions = json.loads(SOLUTIONS.shipped.read_text())
    for tier in ("wide", "friction"):
        settings = task_settings(tier_config("train", tier).sim)
        _, held = heldout_tasks(settings)
        for index in rng.choice(len(held), size=2, replace=False):
            t = held[index]
            answer = solutions[solution_key(settings, t.gap, t.right_support_x, t.friction)]
            found = solve_layout(t.gap, settings, t.right_support_x, friction=t.friction)
            assert (found.status, found.fewest_blocks) == (answer["status"], answer["fewest_blocks"]), (tier, t)
            assert found.optimum == pytest.approx(answer["optimum"])
    # and the layouts of one gap of the wide tier: each listed one has a bridge, the others none
    settings = task_settings(tier_config("train", "wide").sim)
    listed = task_distribution(settings).all_layouts(10)
    for x in (listed[0], min(set(range(11, 21)) - set(listed))):
        found = solve_layout(10, settings, x, theta=None)
        assert found.solvable == (x in listed), x


def test_the_report_tier_turns_off_the_held_out_protocols_a_preset_adds(tier_config):
    from bridge.experiment import make_protocols

    cfg = tier_config("rlhf", "report", "+experiment=general_cnn")
    check_before_work(cfg, "rlhf")
    assert set(make_protocols(cfg)) == {"report", "sampled"} and cfg.sim.gap_position == "right"


def test_a_preset_composed_after_the_tier_that_changes_its_task_is_refused(compose):
    with pytest.raises(ConfigError, match=r"^sim\.heldout_fraction=0\.25: allowed: 0\.5, as \+suite=wide sets it; "
                                          r"a preset after \+suite"):
        check_before_work(job(compose("train", "+suite=wide", "+experiment=general", hydra=True)), "train")
    with pytest.raises(ConfigError, match=r"^final_eval\.heldout\.heldout_mu=drawn: allowed: centres"):
        check_before_work(job(compose("rlhf", "+suite=friction", "+experiment=general_cnn", hydra=True)), "rlhf")
    check_before_work(job(compose("train", "+suite=wide", "sim.heldout_fraction=0.25", hydra=True)), "train")


def test_a_tier_with_nothing_held_out_is_refused_in_one_line(tier_config):
    with pytest.raises(ConfigError, match=r"^final_eval\.heldout=heldout: the task holds nothing out") as caught:
        check_before_work(tier_config("train", "wide", "sim.heldout_fraction=0"), "train")
    assert "\n" not in str(caught.value)


def test_gap_groups_that_do_not_split_the_gaps_are_refused(tier_config):
    with pytest.raises(ConfigError, match=r"^final_eval\.heldout\.gap_groups=\[\[1, 2\], \[4, 5, 6, 7\]\]: must put each"):
        check_before_work(tier_config("train", "layouts", "suite.gap_groups=[[1,2],[4,5,6,7]]"), "train")
    for bad in ([[1, 2], [2, 3]], [[2, 1], [3]], [[1], []]):
        with pytest.raises(ValueError, match="gap_groups"):
            check_gap_groups(bad, (1, 2, 3))
    check_gap_groups([[1, 2], [3, 4]], (1, 2, 3))  # a group may name a gap the task (e.g. +debug) leaves out


def _gap(gap, rate, independent):
    return GapEvaluation(gap=gap, episodes=independent, success_rate=rate, mean_return=0.0,
                         mean_discounted_return=0.0, mean_actions=1.0, independent=independent,
                         interval=(0.0, 1.0))


def test_groups_pool_the_independent_episodes_of_their_gaps():
    per_gap = {1: _gap(1, 1.0, 3), 2: _gap(2, 0.5, 2), 3: _gap(3, 0.0, 5)}
    first, second = group_results(per_gap, [[1, 2], [3, 4]])
    assert (first.label, first.independent, first.successes, first.success_rate) == ("1-2", 5, 4.0, 0.8)
    assert first.interval[0] < 0.8 < first.interval[1] and (second.label, second.success_rate) == ("3-4", 0.0)
    assert group_results(per_gap, [[7]]) == []
    metrics = protocol_metrics("heldout", {"": per_gap}, [[1, 2], [3, 4]])
    assert metrics["final/heldout/success_gaps1-2"] == 0.8 and metrics["final/heldout/independent_gaps3-4"] == 5
    assert metrics["final/heldout/success_groups_mean"] == pytest.approx(0.4)
    assert not any("gaps" in k for k in protocol_metrics("heldout", {"": per_gap}))


def test_centred_held_out_frictions_are_the_same_in_every_run(tier_config):
    settings = task_settings(tier_config("train", "friction").sim)
    distribution = TaskDistribution(settings)
    protocol = HeldoutProtocol("centres")
    first = protocol.tasks(distribution, np.random.default_rng(0))[""]
    assert first == protocol.tasks(distribution, np.random.default_rng(99))[""]
    drawn = HeldoutProtocol("drawn")
    assert drawn.tasks(distribution, np.random.default_rng(0)) != drawn.tasks(distribution, np.random.default_rng(9))
    with pytest.raises(ValueError, match="heldout_mu must be one of drawn, centres"):
        HeldoutProtocol("middle")


def test_certificates_are_read_shipped_first_kept_on_the_machine_and_shipped_on_request(tmp_path, monkeypatch):
    monkeypatch.setenv("BRIDGE_CACHE_DIR", str(tmp_path / "machine"))
    (tmp_path / "package").mkdir()
    store = Certificates("answers.json", tmp_path / "package")
    calls = []
    assert store.answer("a", lambda: calls.append(1) or [1, 2]) == [1, 2]
    assert store.answer("a", lambda: calls.append(1) or [9]) == [1, 2] and calls == [1]  # kept on the machine
    assert not store.shipped.exists() and store.ship(["a", "b"]) == 1
    assert json.loads(store.shipped.read_text()) == {"a": [1, 2]}
    store.machine.unlink()
    assert store.get("a") == [1, 2] and store.get("b") is None  # shipped


@pytest.mark.slow
def test_certify_prints_each_gap_and_what_each_group_rests_on(tmp_path):
    env = dict(os.environ, BRIDGE_CACHE_DIR=str(tmp_path / "cache"))
    out = subprocess.run([sys.executable, str(ROOT / "launch" / "certify.py"), "+suite=friction", "sim.gaps=[1,3]",
                          f"hydra.run.dir={tmp_path / 'run'}", "progress=false"],
                         env=env, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "Tier friction: grid 15, μ drawn from [0.35, 0.7]" in out.stdout
    assert "gaps 1–2: 40 (only gap 1 asked for)" in out.stdout and "gaps 3–5: 24 (only gap 3 asked for)" in out.stdout
    tasks = json.loads((tmp_path / "run" / "tasks.json").read_text())
    assert {t["part"] for t in tasks} == {"train", "heldout"} and all(t["fewest_blocks"] for t in tasks)
    # a task family nothing ships (another μ range), searched in two processes and in one: the same answers
    for workers in (2, 1):
        out = subprocess.run([sys.executable, str(ROOT / "launch" / "certify.py"), "+suite=friction", "sim.gaps=[1]",
                              "sim.friction_range=[0.45,0.7]", f"workers={workers}", "progress=false",
                              f"hydra.run.dir={tmp_path / f'w{workers}'}"],
                             env=dict(env, BRIDGE_CACHE_DIR=str(tmp_path / f"cache{workers}")), capture_output=True,
                             text=True, timeout=600, cwd=ROOT)
        assert out.returncode == 0, out.stderr[-2000:]
    assert (tmp_path / "w2" / "tasks.json").read_text() == (tmp_path / "w1" / "tasks.json").read_text()
    searched = json.loads((tmp_path / "cache2" / "task_solutions.json").read_text())
    assert 11 * 7 <= len(searched) <= 11 * 8  # 11 layouts × 8 band centres, less any the package ships
    refused = subprocess.run([sys.executable, str(ROOT / "launch" / "certify.py"), f"hydra.run.dir={tmp_path / 'r2'}"],
                             env=env, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert refused.returncode == 2 and refused.stderr.strip().splitlines()[-1].startswith("error: +suite")


@pytest.mark.slow
def test_a_tiny_run_of_every_tier_finishes_and_logs_its_gap_groups(tmp_path):
    """One sweep over the tiers (forward RL, +debug=train): a finished run each, named and tagged by its tier."""
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    env = dict(os.environ, MLFLOW_TRACKING_URI=uri)
    out = subprocess.run([sys.executable, str(ROOT / "launch" / "train.py"), "-m", f"+suite={','.join(TIERS)}",
                          "+debug=train", "train.total_frames=128", "final_eval.report.episodes_per_gap=2",
                          "final_eval.sampled.episodes_per_gap=2", f"hydra.sweep.dir={tmp_path / 'sweep'}"],
                         env=env, capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    client = MlflowClient(tracking_uri=uri)
    runs = {r.data.tags.get("choice.suite"): r for r in client.search_runs(
        [e.experiment_id for e in client.search_experiments()]) if "choice.suite" in r.data.tags}
    assert set(runs) == set(TIERS)
    for tier, run in runs.items():
        assert run.info.status == "FINISHED" and run.info.run_name.startswith(f"suite={tier} ")
        pooled = "final/success_groups_mean" if tier == "report" else "final/heldout/success_groups_mean"
        assert pooled in run.data.metrics, (tier, sorted(run.data.metrics)[:20])
    assert runs["wide"].data.params["sim.grid_size"] == "21"
    assert "final/heldout/independent_gaps1-4" in runs["wide"].data.metrics
    board = subprocess.run([sys.executable, str(ROOT / "launch" / "report.py"), "--leaderboard", "--parent",
                            str(tmp_path / "sweep"), "--out", str(tmp_path / "board")],
                           env=env, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert board.returncode == 0, board.stderr[-2000:]
    text = (tmp_path / "board" / "leaderboard.md").read_text()
    assert "| method | report | layouts | friction | wide |" in text and (tmp_path / "board" / "leaderboard.png").exists()
    assert text.count("(n = 1)") == len(TIERS)  # one method (forward RL), one seed, every tier
    unknown = subprocess.run([sys.executable, str(ROOT / "launch" / "train.py"), "+suite=nope"],
                             env=env, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert unknown.returncode != 0 and "suite/nope" in unknown.stderr and "wide" in unknown.stderr
    assert "Traceback" not in unknown.stderr


def test_beyond_plays_an_egocentric_policy_on_wider_gaps_of_a_larger_grid(tier_config):
    from bridge.agents.eval_protocols import BeyondProtocol
    from bridge.agents.evaluate import policy_logits
    from bridge.experiment import make_agent

    cfg = tier_config("train", "layouts", "+experiment=general", "+debug=train")
    settings = task_settings(cfg.sim)
    protocol = BeyondProtocol(gaps=[8, 9], gap_groups=[[8, 9]])
    wider = protocol.judged_settings(settings)
    assert (wider.grid_size, wider.gaps, wider.heldout_fraction) == (21, (8, 9), 0.0)
    assert BeyondProtocol().judged_settings(settings).gaps == (3, 4, 5)  # the three past the widest trained (+debug's 2)
    torch_actor = make_agent(cfg, device="cpu").actor
    results = protocol.run(policy_logits(torch_actor), settings, seed=0)[""]
    layouts = task_distribution(wider)
    for gap in (8, 9):  # every layout the search bridges, each once, on the grid of 21
        assert results[gap].independent == len(layouts.all_layouts(gap)) and results[gap].example.grid_size == 21
        assert results[gap].fewest_blocks > 0  # the certified baseline of the wider task
    assert "final/beyond/success_gaps8-9" in protocol_metrics("beyond", {"": results}, protocol.gap_groups)


def test_beyond_a_grid_needs_a_network_that_does_not_read_the_whole_grid(tier_config):
    with pytest.raises(ConfigError, match=r"^final_eval\.beyond\.grid_size=21: allowed: the training grid"):
        check_before_work(tier_config("train", "layouts", "+eval@final_eval.beyond=beyond", "agent=fast"), "train")
    check_before_work(tier_config("train", "layouts", "+eval@final_eval.beyond=beyond", "agent=egocentric"), "train")
    with pytest.raises(ConfigError, match=r"^final_eval\.beyond=BeyondProtocol: gaps \[8, 9, 10\] do not all fit"):
        check_before_work(tier_config("train", "layouts", "+eval@final_eval.beyond=beyond", "agent=egocentric",
                                      "final_eval.beyond.grid_size=10"), "train")  # gaps 9 and 10 do not fit


@pytest.mark.parametrize("entry, method", [("train", ["+experiment=general"]),
                                           ("rlhf", ["+experiment=general", "query=random"]),
                                           ("rlhf", ["+experiment=general", "query=disagreement"]),
                                           ("rlhf", ["+experiment=general_cnn"]), ("rlhf", ["+experiment=person_cnn"])])
def test_every_method_of_the_leaderboard_passes_the_checks_on_every_tier(tier_config, entry, method):
    """The methods `make leaderboard` runs (Makefile), on each tier."""
    for tier in TIERS:
        cfg = tier_config(entry, tier, *method)
        settings = check_before_work(cfg, entry)
        assert cfg.suite.name == tier and settings.grid_size == (21 if tier == "wide" else 15)
