"""The reward-only mode (bridge.rlhf.reward_only), its recorded pool (bridge.rlhf.pool) and IDRL's choice of
queries (bridge.rlhf.queries.IDRLQuery)."""

import numpy as np
import pytest
import torch

from bridge.rlhf.judge import ExactJudge
from bridge.rlhf.pool import POOL_FILE, PoolSettings, build_pool, load_pool, recorded_pool, save_pool
from bridge.rlhf.idrl import IDRLQuery, information_directed
from bridge.rlhf.queries import DisagreementQuery, RandomQuery
from bridge.rlhf.reward_models import LinearRewardModel, RewardEnsemble
from bridge.rlhf.reward_only import RewardOnlyConfig, RewardOnlyRun
from bridge.rlhf.reward_training import RewardTrainer, RewardTraining
from bridge.rlhf.teachers import SyntheticTeacher
from bridge.sim import TaskSettings
from bridge.sim.distribution import HELDOUT, TRAIN, task_distribution

GAPS_1_2 = TaskSettings(gaps=(1, 2))
GAMMA = 0.9


def test_increments_reach_every_budget_exactly_and_bad_budgets_are_refused():
    assert RewardOnlyConfig(budgets=(10, 25), labels_per_fit=10).increments() == [10, 10, 5]
    assert RewardOnlyConfig(budgets=(4, 8), labels_per_fit=3).increments() == [3, 1, 3, 1]
    for budgets in ((), (10, 10), (25, 10), (0, 5)):
        with pytest.raises(ValueError, match="reward_only.budgets"):
            RewardOnlyConfig(budgets=budgets)
    with pytest.raises(ValueError, match="reward_only.judge_parts"):
        RewardOnlyConfig(judge_parts=("test",))
    assert RewardOnlyConfig(judge_parts=["heldout"]).judge_parts == ("heldout",)
    with pytest.raises(ValueError, match="pool.policy_frames"):
        PoolSettings(policy_frames=(500, 200))


def test_idrl_asks_about_the_plausible_optima_where_disagreement_asks_about_the_loudest_pair():
    # Four members; in one gap, episodes a and b are each member's best, and the members disagree on which;
    # x and y are far worse for every member, who disagree much more loudly about them.
    a, b = np.array([2.0, 0.0, 2.0, 0.0]), np.array([0.0, 2.0, 0.0, 2.0])
    x, y = np.array([-20.0, -40.0, -40.0, -20.0]), np.array([-40.0, -20.0, -20.0, -40.0])
    returns = np.stack([a, b, x, y], axis=1)  # (M, E)
    gaps = np.array([1, 1, 1, 1])
    pairs = [(2, 3), (0, 1)]
    chosen, variance, explained = information_directed(returns, gaps, pairs, n=1)
    assert chosen == [1] and variance > 0 and 0 < explained < 1
    # Disagreement scores the pair of x and y: its members' P(σ¹ ≻ σ²) are 0 and 1.
    probabilities = torch.sigmoid(torch.from_numpy(np.stack([returns[:, i] - returns[:, j] for i, j in pairs], 1)))
    assert int(torch.argmax(DisagreementQuery().score(probabilities))) == 0
    # A batch does not ask the same pair twice, and takes what is left.
    assert sorted(information_directed(returns, gaps, pairs, n=2)[0]) == [0, 1]


def test_idrl_without_plausible_pairs_asks_where_the_label_is_most_uncertain():
    returns = np.array([[5.0, 0.0, 1.0, -1.0], [5.0, 0.0, -1.0, 1.0]])  # both members rank episode 0 first
    chosen, variance, _ = information_directed(returns, np.array([1, 1, 1, 1]), [(0, 1), (2, 3)], n=1)
    assert chosen == [1] and variance == 0


def random_pool(settings, count, seed=0):
    return build_pool(settings, PoolSettings(random_episodes=count, policy_frames=()), seed, [])


def test_idrl_selects_distinct_pairs_of_real_episodes_and_says_what_it_measured():
    pool = random_pool(GAPS_1_2, 40)
    ensemble = RewardEnsemble([LinearRewardModel(seed=i) for i in range(5)])
    query = IDRLQuery()
    pairs = query.select(pool, 8, ensemble, GAMMA, np.random.default_rng(0))
    assert len(pairs) == 8 and len({i for p in pairs for i in p}) == 16
    assert {"plausible_optima", "delta_variance_reduction", "chosen_p_variance"} <= set(query.statistics)
    with pytest.raises(ValueError, match="reward_model.ensemble_size=1"):
        query.select(pool, 8, RewardEnsemble([LinearRewardModel()]), GAMMA, np.random.default_rng(0))


def test_a_pool_holds_only_training_tasks_and_is_recorded_and_read_back_without_being_made_again(tmp_path):
    settings = TaskSettings(gaps=(1, 2, 3, 4), gap_position="random", heldout_fraction=0.25, split_seed=0)
    pool = random_pool(settings, 120)
    distribution = task_distribution(settings)
    assert all(e.right_support_x in distribution.layouts(e.gap, TRAIN) for e in pool)
    assert not any(e.right_support_x in distribution.layouts(e.gap, HELDOUT) for e in pool)
    save_pool(pool, tmp_path / POOL_FILE)
    again = load_pool(tmp_path / POOL_FILE)
    assert [(e.gap, e.directions, e.right_support_x) for e in again] == [(e.gap, e.directions, e.right_support_x)
                                                                          for e in pool]

    def never():
        raise AssertionError("a recorded pool is read back, not made again")

    settings_ = PoolSettings(random_episodes=120, policy_frames=())
    assert len(recorded_pool(settings, settings_, 0, tmp_path, never, "")) == 120
    with pytest.raises(ValueError, match="another pool"):
        recorded_pool(settings, PoolSettings(random_episodes=50, policy_frames=()), 0, tmp_path, never, "")


def tiny_run(run_dir, pool, query=None, size=2, budgets=(8, 16), judge=None, seed=3):
    torch.manual_seed(0)
    reward = RewardTrainer(RewardEnsemble([LinearRewardModel(seed=i) for i in range(size)]),
                           RewardTraining(lr=1e-2, epochs=30, batch_size=8, buffer=1000))
    cfg = RewardOnlyConfig(budgets=budgets, labels_per_fit=4, gamma=GAMMA)
    return RewardOnlyRun(pool, query or RandomQuery(), SyntheticTeacher(), reward, cfg, GAPS_1_2, run_dir,
                         judge=judge, seed=seed)


@pytest.fixture(scope="module")
def pool():
    return random_pool(GAPS_1_2, 200)


@pytest.fixture(scope="module")
def judge():
    return ExactJudge(GAPS_1_2, GAMMA)


def test_labels_teach_the_reward_what_theta_star_prefers(tmp_path, pool, judge, recorder):
    run = tiny_run(tmp_path, pool, budgets=(4, 60), judge=judge)
    untrained = judge.judge(run.ensemble)
    run.tracker = recorder
    run.run()
    taus = {step: m["reward_exact/train_tau"] for step, m in recorder.logged if "reward_exact/train_tau" in m}
    assert sorted(taus) == [4, 60]
    assert all(m["reward_exact/train_tasks"] == 2 for _, m in recorder.logged if "reward_exact/train_tau" in m)
    assert taus[60] > np.mean([j.tau for j in untrained]) + 0.2
    assert recorder.logged[-1][1]["labels/used"] == 60 and "final/reward_exact/train_success" in recorder.logged[-1][1]


def test_killed_between_increments_a_run_resumes_and_ends_as_an_uninterrupted_one(tmp_path, pool, judge):
    whole = tiny_run(tmp_path / "a", pool, IDRLQuery(), size=3, judge=judge)
    whole.run()
    killed = tiny_run(tmp_path / "b", pool, IDRLQuery(), size=3, judge=judge)
    killed.run_increment(0), killed.run_increment(1)
    resumed = tiny_run(tmp_path / "b", pool, IDRLQuery(), size=3, judge=judge)
    assert resumed.load_checkpoint() and resumed.next_increment == 2 and 8 in resumed.judgements
    resumed.run()
    assert [(c.first.directions, c.second.directions, c.label) for c in whole.preferences.comparisons] == \
        [(c.first.directions, c.second.directions, c.label) for c in resumed.preferences.comparisons]
    for x, y in zip(whole.ensemble.state_dict().values(), resumed.ensemble.state_dict().values()):
        assert torch.equal(x, y)
    assert whole.judgements == resumed.judgements


class NoJudge:
    def judge(self, ensemble):
        return []


def test_the_judge_measures_and_changes_nothing_the_reward_learns(tmp_path, pool, judge):
    judged, blind = tiny_run(tmp_path / "a", pool, IDRLQuery(), 3, judge=judge), \
        tiny_run(tmp_path / "b", pool, IDRLQuery(), 3, judge=NoJudge())
    judged.run(), blind.run()
    assert judged.judgements[16] and not blind.judgements[16]
    assert [c.label for c in judged.preferences.comparisons] == [c.label for c in blind.preferences.comparisons]
    for x, y in zip(judged.ensemble.state_dict().values(), blind.ensemble.state_dict().values()):
        assert torch.equal(x, y)


def test_the_rlhf_loop_asks_its_queries_with_idrl(tmp_path, recorder):
    from test_rlhf import tiny_loop

    loop = tiny_loop(tmp_path, rounds=2)
    loop.query, loop.tracker = IDRLQuery(), recorder
    loop.run()
    rounds = [m for _, m in recorder.logged if "queries/plausible_optima" in m]
    assert len(rounds) == 2 and all(m["queries/plausible_optima"] >= 1 for m in rounds)
    assert len(loop.preferences) == 8 and len({(c.round, c.index) for c in loop.preferences.comparisons}) == 8
