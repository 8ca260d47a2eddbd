"""The exact judge of a learned reward (bridge.rlhf.judge) on every episode of small tasks."""

import itertools

import numpy as np
import pytest
import torch

from bridge.agents.evaluate import wilson_interval
from bridge.rlhf.judge import judge_tree, node_rewards, preference_accuracy, summarise
from bridge.rlhf.preferences import EpisodeBatch
from bridge.rlhf.reward_models import CNNRewardModel, LinearRewardModel, RewardEnsemble
from bridge.sim import THETA_STAR, BridgeSim, Feature, TaskSettings
from bridge.sim.episode import Episode
from bridge.sim.episode_tree import episode_tree
from bridge.sim.observation import observation_planes

SMALL = TaskSettings(grid_size=7, max_blocks=6, gaps=(1, 2, 3))
GAMMA = 0.9


@pytest.fixture(scope="module")
def trees():
    """Every layout of gaps 1–3 on a 7-wide grid with at most 5 hexagons."""
    return [episode_tree(g, SMALL, x) for g in SMALL.gaps for x in range(g + 1, SMALL.grid_size)]


def linear(w) -> RewardEnsemble:
    model = LinearRewardModel(normalisation="none")
    with torch.no_grad():
        model.w.copy_(torch.tensor(w, dtype=torch.float32))
    return RewardEnsemble([model])


def test_theta_star_judged_by_itself_has_no_regret_and_bridges_every_task_that_has_a_bridge(trees):
    reward = linear(THETA_STAR)
    judged = [judge_tree(t, node_rewards(reward, t), GAMMA) for t in trees]
    solvable = [j for j in judged if j.fewest is not None]
    assert solvable and len(solvable) < len(judged)  # the small grid has tasks with and without a bridge
    assert all(j.regret == 0 and j.bridged for j in solvable)
    # The same ranking up to float32 rounding of the learned returns (θ* ties broken either way).
    assert all(j.tau > 0.99 and j.accuracy > 0.999 for j in solvable)
    assert all(s.success == 1.0 and s.regret == 0.0 for s in summarise(judged))


def test_a_reward_that_prefers_falling_never_bridges_and_regrets_it(trees):
    w = np.zeros(6)
    w[Feature.FAILURE], w[Feature.SUCCESS] = 10.0, -10.0
    reward = linear(w)
    judged = [judge_tree(t, node_rewards(reward, t), GAMMA) for t in trees if t.success.any()]
    assert judged and not any(j.bridged for j in judged)
    assert all(j.regret > 0 for j in judged)
    assert all(s.success == 0.0 and s.success_interval[1] < 1 for s in summarise(judged))
    reversed_ = linear(-np.asarray(THETA_STAR))
    assert all(judge_tree(t, node_rewards(reversed_, t), GAMMA).tau < -0.99 for t in trees if t.success.any())


def every_episode(gap: int, x: int):
    """Brute force: every sequence of directions the simulator accepts, played from scratch."""
    def extend(prefix):
        sim = BridgeSim(gap, SMALL.replace(gap_position="right"), right_support_x=x)
        for d in prefix:
            sim.step(d)
        if sim.done:
            yield Episode.from_sim(sim)
            return
        for d in np.flatnonzero(sim.valid_directions()):
            yield from extend((*prefix, int(d)))

    return list(extend(()))


def test_the_judges_optimum_is_the_best_of_every_episode_played_from_scratch():
    rng = np.random.default_rng(0)
    w = rng.normal(size=6)
    tree = episode_tree(2, SMALL, 4)
    episodes = every_episode(2, 4)
    returns = [float(sum(GAMMA**t * np.dot(w, f) for t, f in enumerate(e.features))) for e in episodes]
    judged = judge_tree(tree, node_rewards(linear(w), tree), GAMMA)
    assert judged.episodes == len(episodes)
    assert {e.directions for e in episodes} == {tree.directions(int(leaf)) for leaf in tree.leaves}
    best = episodes[int(np.argmax(returns))]
    assert judged.directions == best.directions and judged.bridged == best.success


def test_returns_along_the_tree_are_the_reward_models_returns_of_the_episodes():
    tree = episode_tree(1, SMALL, 3, observations=True)
    torch.manual_seed(0)
    cnn = CNNRewardModel(seed=0, grid_size=SMALL.grid_size,
                         network=dict(conv_layers=1, channels=4, fc_layers=1, fc_width=8, batch_norm=False))
    cnn.eval()
    ensemble = RewardEnsemble([cnn])
    along = tree.returns(node_rewards(ensemble, tree, needs_observations=True), GAMMA)
    leaves = tree.leaves[:: max(1, len(tree.leaves) // 25)]
    episodes = [Episode.from_sim(_replay(tree, int(leaf))) for leaf in leaves]
    with torch.no_grad():
        expected = cnn.returns(EpisodeBatch.of(episodes, GAMMA, with_observations=True)).double().numpy()
    np.testing.assert_allclose(along[leaves], expected, rtol=1e-3, atol=1e-3)  # float16 planes, float32 sums
    with pytest.raises(ValueError, match="observations=True"):
        node_rewards(ensemble, episode_tree(1, SMALL, 3), needs_observations=True)


@pytest.mark.parametrize("network", [dict(conv_layers=1, channels=4, fc_layers=1, fc_width=8, batch_norm=False),
                                     dict(conv_layers=2, channels=4, fc_layers=1, fc_width=8, batch_norm=True),
                                     dict(conv_layers=1, channels=4, fc_layers=1, fc_width=8, batch_norm=False,
                                          view_radius=4)], ids=["plain", "batch_norm", "egocentric"])
def test_the_members_evaluated_in_one_batched_pass_give_the_ensembles_mean(network, monkeypatch):
    tree = episode_tree(2, SMALL, 5, observations=True)
    members = [CNNRewardModel(seed=s, grid_size=SMALL.grid_size, network=network, step_features=["success", "failure"],
                              outcome="added") for s in range(3)]
    ensemble = RewardEnsemble(members)
    for m in members:  # weights apart from their initial ones, and batch norm's statistics moved off 0 and 1
        m.train()
        with torch.no_grad():
            m(torch.from_numpy(tree.features[tree.row_nodes()[:64]]),
              torch.from_numpy(tree.observations[:64].astype(np.float32)))
            for p in m.parameters():
                p.add_(0.1 * torch.randn_like(p))
        m.eval()
    one_by_one = node_rewards(ensemble, tree, needs_observations=True)
    batched = node_rewards(ensemble.stacked_mean, tree, needs_observations=True)
    np.testing.assert_allclose(batched, one_by_one, rtol=1e-5, atol=1e-5)
    import bridge.rlhf.reward_models as reward_models

    monkeypatch.setattr(reward_models, "STACKED_ROWS", 10)  # chunks of 3 rows × 3 members: the same numbers
    np.testing.assert_allclose(node_rewards(ensemble.stacked_mean, tree, needs_observations=True), batched,
                               rtol=1e-6, atol=1e-6)
    calls = []
    for m in members:
        m.register_forward_hook(lambda *_: calls.append(1))
    node_rewards(ensemble.stacked_mean, tree, needs_observations=True)
    assert not calls  # one batched pass: no member was called on its own
    node_rewards(ensemble, tree, needs_observations=True)
    assert calls
    assert np.ptp(one_by_one) > 0.1  # a reward that tells steps apart
    # A lone member, or members in training mode, take the plain path: the same numbers bit for bit.
    alone = RewardEnsemble(members[:1])
    assert np.array_equal(node_rewards(alone.stacked_mean, tree, needs_observations=True),
                          node_rewards(alone, tree, needs_observations=True))


def test_a_cnn_reward_is_judged_on_planes_walked_once_per_machine_and_kept_within_their_budget(monkeypatch, tmp_path):
    import bridge.rlhf.judge as judge_module
    import bridge.sim.episode_tree as tree_module

    monkeypatch.setenv("BRIDGE_CACHE_DIR", str(tmp_path))
    walks, reads = [], []
    walk, read = tree_module.episode_tree, tree_module._read
    monkeypatch.setattr(tree_module, "episode_tree", lambda *a, **k: walks.append(k) or walk(*a, **k))
    monkeypatch.setattr(tree_module, "_read", lambda path, names: reads.append(path.name) or read(path, names))
    cnn = CNNRewardModel(seed=0, grid_size=SMALL.grid_size,
                         network=dict(conv_layers=1, channels=4, fc_layers=1, fc_width=8, batch_norm=False))
    cnn.eval()
    ensemble = RewardEnsemble([cnn])
    judge = judge_module.ExactJudge(SMALL, GAMMA)
    first = judge.judge(ensemble)
    assert len(walks) == len(judge.tasks) == 3 and all(k["observations"] for k in walks)
    reads.clear()
    assert judge.judge(ensemble) == first and len(walks) == 3 and not reads  # kept in memory: not even read
    # Another process (a new judge) reads the planes from disk: nothing walked again, the same judgement.
    assert judge_module.ExactJudge(SMALL, GAMMA).judge(ensemble) == first and len(walks) == 3
    assert sum(name.endswith("-observations.npz") for name in reads) == 3
    monkeypatch.setattr(judge_module, "KEEP_PLANES_BYTES", 0)
    reads.clear()
    tight = judge_module.ExactJudge(SMALL, GAMMA)
    assert tight.judge(ensemble) == first and tight.judge(ensemble) == first and len(walks) == 3
    assert sum(name.endswith("-observations.npz") for name in reads) == 6  # no room: read again each time


def test_a_tree_keeps_each_distinct_step_once_and_every_node_reads_its_own():
    tree = episode_tree(2, SMALL, 5, observations=True)
    nodes = tree.node_observations()
    assert len(tree.observations) < len(tree)  # the same blocks in another order: steps that look alike
    first = tree.row_nodes()
    assert np.array_equal(tree.observation_row[first], np.arange(len(tree.observations)))
    # Every node's planes are the ones a replay of its episode sees; nodes that share a row share features too.
    for node in np.random.default_rng(0).choice(len(tree), size=40, replace=False):
        sim = _replay(tree, int(node))
        np.testing.assert_array_equal(nodes[node], observation_planes(sim).astype(np.float16))
        np.testing.assert_array_equal(tree.features[node], tree.features[first[tree.observation_row[node]]])


def _replay(tree, node: int) -> BridgeSim:
    """The simulator after the actions from the root to ``node``."""
    sim = BridgeSim(tree.gap, SMALL.replace(gap_position="right"), right_support_x=tree.right_support_x)
    for d in tree.directions(node):
        sim.step(d)
    return sim


def test_preference_accuracy_counts_ties_as_half_and_only_strict_pairs():
    truth = np.array([0.0, 1.0, 2.0, 2.0])
    assert preference_accuracy(truth, truth, np.random.default_rng(0)) == (1.0, 5)
    assert preference_accuracy(-truth, truth, np.random.default_rng(0)) == (0.0, 5)
    assert preference_accuracy(np.zeros(4), truth, np.random.default_rng(0)) == (0.5, 5)
    low, high = wilson_interval(3, 3)
    assert 0.4 < low < 0.5 and high == 1.0
    assert list(itertools.islice(iter(wilson_interval(0, 3)), 1)) == [0.0]


def test_the_judge_measures_every_round_and_changes_nothing_the_loop_trains(tmp_path, recorder):
    from test_rlhf import tiny_loop

    judged, plain = tiny_loop(tmp_path / "on", rounds=2, judge=True), tiny_loop(tmp_path / "off", rounds=2, judge=False)
    judged.tracker = recorder
    judged.run(), plain.run()
    rounds = [metrics for step, metrics in recorder.logged if "reward_exact/train_success" in metrics]
    assert len(rounds) == 2 and all(0 <= m["reward_exact/train_success_gap1"] <= 1 for m in rounds)
    assert any("final/reward_exact/train_regret" in metrics for _, metrics in recorder.logged)
    assert [(c.first.directions, c.second.directions, c.label) for c in judged.preferences.comparisons] == \
        [(c.first.directions, c.second.directions, c.label) for c in plain.preferences.comparisons]
    for a, b in zip(judged.ensemble.state_dict().values(), plain.ensemble.state_dict().values()):
        assert torch.equal(a, b)
    for a, b in zip(judged.agent.actor.parameters(), plain.agent.actor.parameters()):
        assert torch.equal(a, b)
    assert judged.state.frames == plain.state.frames


def test_the_judges_benchmark_prints_both_ways_and_their_ratio(tmp_path):
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, str(root / "benchmarks" / "bench_judge.py"), "--gap", "1", "--layout", "2",
                          "--members", "2"], capture_output=True, text=True, timeout=600, cwd=root,
                         env={**os.environ, "BRIDGE_CACHE_DIR": str(tmp_path)})
    assert out.returncode == 0, out.stderr
    assert "gap 1, layout 2:" in out.stdout and "distinct steps" in out.stdout
    rows = [line.split() for line in out.stdout.splitlines() if line.startswith("cnn_")]
    assert [r[:2] for r in rows] == [["cnn_small", "2"], ["cnn_egocentric", "2"]]
    assert all(float(r[-1]) < 1e-4 and float(r[-2]) > 0 for r in rows)  # the same rewards; a ratio


@pytest.mark.parametrize("preset", ["general_cnn", "person_cnn"])
def test_the_cnn_presets_judge_every_held_out_task_and_a_fixed_sample_of_training_ones(compose, preset):
    from bridge.configs import task_settings
    from bridge.rlhf.judge import ExactJudge, family_tasks
    from bridge.sim.distribution import HELDOUT, TRAIN

    cfg = compose("rlhf", f"+experiment={preset}")
    settings = task_settings(cfg.sim)
    tasks = family_tasks(settings, (TRAIN, HELDOUT))
    judged = ExactJudge(settings, cfg.rlhf.gamma, cfg.rlhf.judge_tasks, seed=settings.split_seed).tasks
    held_out = [t for t in tasks if t[0] == HELDOUT]
    assert [t for t in judged if t[0] == HELDOUT] == held_out and len(held_out) <= cfg.rlhf.judge_tasks
    training = [t for t in judged if t[0] == TRAIN]
    assert len(training) == cfg.rlhf.judge_tasks < len([t for t in tasks if t[0] == TRAIN])
    again = ExactJudge(settings, cfg.rlhf.gamma, cfg.rlhf.judge_tasks, seed=settings.split_seed).tasks
    assert again == judged  # the same sample every round and every run of the family
