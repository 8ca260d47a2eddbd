"""Task distributions with a held-out part, and the evaluation protocols that can tell memorising from building."""

import math

import numpy as np
import pytest
import torch

from bridge.agents.evaluate import evaluate, wilson_interval
from bridge.agents.eval_protocols import (
    FrictionProtocol,
    HeldoutProtocol,
    LayoutsProtocol,
    ReportProtocol,
    SampledProtocol,
    protocol_metrics,
)
from bridge.envs import BridgeEnv
from bridge.sim import TaskSettings, distribution
from bridge.sim.distribution import HELDOUT, TRAIN, TaskDistribution, task_distribution
from bridge.sim.observation import FRICTION_PLANE, REGION_PLANES, SUPPORT_PLANES

ARCH = (1, 2, 3)  # above the right support, upper-left, lower-left: spans a gap of 1 on any roomy layout
GAP1_LAYOUTS = {1: tuple(range(4, 15))}  # layouts of gap 1 given to the distribution (not searched here)


@pytest.fixture
def given_layouts(monkeypatch):
    """The distribution takes GAP1_LAYOUTS as the solvable layouts, without running the search."""
    monkeypatch.setattr(distribution, "_solvable_layouts", lambda grid, friction, blocks, gap: GAP1_LAYOUTS[gap])
    task_distribution.cache_clear()
    yield
    task_distribution.cache_clear()


def uniform_logits(observation, mask):
    return torch.zeros(mask.shape)


def test_wilson_interval():
    assert wilson_interval(0, 0) == (0.0, 1.0)
    low, high = wilson_interval(10, 10)
    assert high == pytest.approx(1.0) and low == pytest.approx(0.7225, abs=1e-4)
    low, high = wilson_interval(5, 10)
    assert (low, high) == (pytest.approx(0.2366, abs=1e-4), pytest.approx(0.7634, abs=1e-4))
    low, high = wilson_interval(1, 1)  # one episode says little, however it ended
    assert low == pytest.approx(0.2065, abs=1e-4) and high == pytest.approx(1.0)


def test_a_greedy_evaluation_of_one_task_rests_on_one_construction():
    results = ReportProtocol(episodes_per_gap=5).run(uniform_logits, TaskSettings(gaps=(1, 2)), seed=0)[""]
    for gap, r in results.items():
        assert (r.episodes, r.distinct, r.independent) == (5, 1, 1)
        assert r.interval == wilson_interval(r.success_rate, 1)
    metrics = protocol_metrics("report", {"": results})
    assert metrics["final/distinct_gap1"] == 1 and "final/success_low_gap2" not in metrics  # the interval: a table


def test_a_sampled_evaluation_counts_every_episode():
    results = SampledProtocol(episodes_per_gap=30).run(uniform_logits, TaskSettings(gaps=(1,)), seed=0)[""]
    r = results[1]
    assert r.independent == 30 and 1 < r.distinct <= 30
    assert r.interval[0] <= r.success_rate <= r.interval[1] and r.interval[1] - r.interval[0] < 0.5
    assert math.isnan(r.mean_blocks) or r.mean_blocks >= 3  # the fewest blocks that bridge gap 1


def test_the_split_holds_out_layouts_and_friction_bands_between_training_ones(given_layouts):
    settings = TaskSettings(gaps=(1,), gap_position="random", friction_range=(0.5, 0.7), heldout_fraction=0.25)
    dist = task_distribution(settings)
    train, held = dist.layouts(1, TRAIN), dist.layouts(1, HELDOUT)
    assert held and train and not set(train) & set(held) and set(train) | set(held) == set(GAP1_LAYOUTS[1])
    assert len(held) == round(0.25 * len(GAP1_LAYOUTS[1]))
    train_bands, held_bands = dist.friction_bands(TRAIN), dist.friction_bands(HELDOUT)
    assert len(held_bands) == 2 and len(train_bands) == 6
    assert train_bands[0][0] == 0.5 and train_bands[-1][1] == 0.7  # held-out μ lie between training ones
    # The split depends on the seed alone.
    assert TaskDistribution(settings).layouts(1, HELDOUT) == held
    other = TaskDistribution(settings.replace(split_seed=1)).layouts(1, HELDOUT)
    assert isinstance(other, tuple) and len(other) == len(held)


def test_training_episodes_never_see_the_held_out_part(given_layouts):
    settings = TaskSettings(gaps=(1,), gap_position="random", friction_range=(0.5, 0.7), heldout_fraction=0.25)
    dist = task_distribution(settings)
    held_layouts, held_bands = set(dist.layouts(1, HELDOUT)), dist.friction_bands(HELDOUT)
    env = BridgeEnv(batch_size=(32,), settings=settings, seed=0)
    seen_layouts, frictions = set(), []
    for _ in range(10):
        td = env.reset()
        for sim, planes in zip(env.sims, td["observation"]):
            seen_layouts.add(sim.right_support_x)
            frictions.append(sim.friction)
            # μ reaches the observation, as a constant plane.
            assert torch.allclose(planes[FRICTION_PLANE], torch.tensor(sim.friction, dtype=torch.float32))
    assert not seen_layouts & held_layouts and len(seen_layouts) > 3
    assert all(0.5 <= m <= 0.7 for m in frictions)
    assert not any(low <= m <= high for m in frictions for low, high in held_bands)


def test_the_heldout_protocol_plays_only_held_out_tasks(given_layouts):
    settings = TaskSettings(gaps=(1,), gap_position="random", friction_range=(0.5, 0.7), heldout_fraction=0.25)
    dist = task_distribution(settings)
    tasks = HeldoutProtocol().tasks(dist, np.random.default_rng(0))[""]
    held_layouts, held_bands = set(dist.layouts(1, HELDOUT)), dist.friction_bands(HELDOUT)
    assert tasks and all(t.right_support_x in held_layouts or any(lo <= t.friction <= hi for lo, hi in held_bands)
                         for t in tasks)
    layouts = LayoutsProtocol().tasks(dist, np.random.default_rng(0))[""]
    assert {t.right_support_x for t in layouts} == set(dist.layouts(1, TRAIN))


def memoriser(training_layouts):
    """A policy that learnt the arch on the training layouts only: on any other layout it builds to the right."""
    def logits(observation, mask):
        supports = observation[:, SUPPORT_PLANES].amax(dim=(1, 3))  # (B, x): a support cell in column x
        right_support = supports.shape[1] - 1 - torch.argmax(supports.flip(1), dim=1)
        occupied = (observation[:, REGION_PLANES] != -0.5) & (observation[:, SUPPORT_PLANES] == 0)
        blocks = (occupied.sum(dim=(1, 2, 3)) // 6).tolist()
        out = torch.zeros(mask.shape)
        for i, (x, b) in enumerate(zip(right_support.tolist(), blocks)):
            wanted = ARCH[b] if x in training_layouts and b < len(ARCH) else 0
            out[i, wanted] = 10.0
        return out

    return logits


def test_a_policy_that_memorised_its_layouts_scores_lower_held_out(given_layouts):
    settings = TaskSettings(gaps=(1,), gap_position="random", heldout_fraction=0.25)
    dist = task_distribution(settings)
    policy = memoriser(set(dist.layouts(1, TRAIN)))
    report = ReportProtocol(episodes_per_gap=20).run(policy, settings, seed=0)[""][1]
    layouts = LayoutsProtocol().run(policy, settings, seed=0)[""][1]
    heldout = HeldoutProtocol().run(policy, settings, seed=0)[""][1]
    assert report.success_rate == layouts.success_rate == 1.0
    assert heldout.success_rate == 0.0 and heldout.independent == len(dist.layouts(1, HELDOUT))
    assert layouts.distinct == len(dist.layouts(1, TRAIN))


def test_the_friction_sweep_has_one_condition_per_friction(given_layouts):
    settings = TaskSettings(gaps=(1,), gap_position="random")
    results = FrictionProtocol(frictions=(0.1, 0.7)).run(memoriser(set(GAP1_LAYOUTS[1])), settings, seed=0)
    assert set(results) == {"mu0.1", "mu0.7"}
    assert results["mu0.7"][1].success_rate == 1.0 > results["mu0.1"][1].success_rate
    metrics = protocol_metrics("friction", results)
    assert "final/friction/mu0.1/success_gap1" in metrics and "final/friction/mu0.7/distinct_gap1" in metrics


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: TaskSettings(friction_range=(0.7, 0.5)), r"0 < low ≤ high"),
        (lambda: TaskSettings(friction_range=(0.0, 0.5)), r"0 < low ≤ high"),
        (lambda: TaskSettings(friction_range=(0.5,)), r"two numbers"),
        (lambda: TaskSettings(heldout_fraction=1.0), r"heldout_fraction must be in \[0, 1\)"),
        (lambda: FrictionProtocol(frictions=(0.5, 0.0)), r"numbers > 0"),
        (lambda: ReportProtocol(episodes_per_gap=0), r"episodes_per_gap must be ≥ 1"),
        (lambda: HeldoutProtocol().run(uniform_logits, TaskSettings(), seed=0), r"eval=heldout needs a task with "
                                                                                 r"a held-out part"),
    ],
)
def test_bad_distributions_and_protocols_are_clear_errors(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_a_gap_without_a_bridgeable_layout_is_a_clear_error(monkeypatch):
    monkeypatch.setattr(distribution, "_solvable_layouts", lambda grid, friction, blocks, gap: ())
    dist = TaskDistribution(TaskSettings(gaps=(3,), gap_position="random", friction=0.1))
    with pytest.raises(ValueError, match=r"no layout of gap 3 can be bridged at μ = 0.1 with at most 14 blocks"):
        dist.draw(np.random.default_rng(0))


def test_certified_layouts_are_kept_on_disk_between_processes(monkeypatch, tmp_path):
    monkeypatch.setenv("BRIDGE_CACHE_DIR", str(tmp_path))
    calls = []

    def fake_search(settings):
        calls.append(settings.gaps)
        return {g: (5, 6) for g in settings.gaps}

    import bridge.sim.solvable_layouts

    monkeypatch.setattr(bridge.sim.solvable_layouts, "solvable_layouts", fake_search)
    distribution._solvable_layouts.cache_clear()
    try:
        assert distribution._solvable_layouts(9, 0.33, 15, 2) == (5, 6)
        distribution._solvable_layouts.cache_clear()  # a new process: only the file remains
        assert distribution._solvable_layouts(9, 0.33, 15, 2) == (5, 6) and calls == [(2,)]
        assert "grid 9, friction 0.33, max_blocks 15, gap 2" in (tmp_path / "solvable_layouts.json").read_text()
    finally:
        distribution._solvable_layouts.cache_clear()


def test_evaluate_draws_from_the_training_part_only(given_layouts):
    settings = TaskSettings(gaps=(1,), gap_position="random", heldout_fraction=0.25)
    held = set(task_distribution(settings).layouts(1, HELDOUT))
    results = evaluate(uniform_logits, settings, episodes_per_gap=40, greedy=False, seed=3)
    assert results[1].independent == 40
    from bridge.agents.evaluate import play_episodes

    sims = play_episodes(uniform_logits, [1] * 40, greedy=True, seed=3, settings=settings)
    assert not {s.right_support_x for s in sims} & held


def shipped(friction, gap):
    import json

    return tuple(json.loads(distribution.SHIPPED_LAYOUTS.read_text())[
        f"grid 15, friction {friction!r}, max_blocks 15, gap {gap}"])


def test_the_shipped_layouts_agree_with_the_search():
    from bridge.sim.solvable_layouts import solvable_layouts

    assert solvable_layouts(TaskSettings(gaps=(2,)))[2] == shipped(0.7, 2) == tuple(range(4, 15))


@pytest.mark.slow
@pytest.mark.parametrize("friction", [0.7, 0.5])
def test_every_shipped_layout_agrees_with_the_search(friction):
    from bridge.sim.solvable_layouts import solvable_layouts

    found = solvable_layouts(TaskSettings(friction=friction))
    assert all(found[g] == shipped(friction, g) for g in found)


def test_the_report_protocol_shows_the_exact_optimum_and_fewest_blocks_beside_the_policy():
    results = ReportProtocol(episodes_per_gap=2).run(uniform_logits, TaskSettings(gaps=(1, 3)), seed=0)[""]
    assert (results[1].optimum, results[1].fewest_blocks) == (pytest.approx(5.0), 3)
    assert (results[3].optimum, results[3].fewest_blocks) == (pytest.approx(5.9), 5)
    metrics = protocol_metrics("report", {"": results})
    assert metrics["final/optimum_mean"] == pytest.approx((5.0 + 5.9) / 2)
    assert metrics["final/return_mean"] <= metrics["final/optimum_mean"]


def test_every_protocol_says_how_many_layouts_it_left_out():
    results = ReportProtocol(episodes_per_gap=3).run(uniform_logits, TaskSettings(gaps=(1, 3), gap_position="random"),
                                                     seed=0)[""]
    assert (results[1].excluded_layouts, results[3].excluded_layouts) == (2, 3)  # x = 2, 3; x = 4, 5, 6
    assert all(sim_x not in (2, 3) for sim_x in [results[1].example.right_support_x])
    from bridge.tracking.results import evaluation_table

    assert list(evaluation_table({"": results})["layouts left out"]) == [2, 3]
