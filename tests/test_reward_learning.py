"""Reward learning that tests what the report meant: ensembles whose members disagree (bootstrap), their spread
in MLflow, information-gain queries, the CNN reward's inputs and presets, and clear errors for bad input."""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from bridge.agents.networks import NetworkSpec
from bridge.agents.sac import SACAgent, SACConfig
from bridge.envs import BridgeEnv
from bridge.agents.training import TrainConfig
from bridge.rlhf.teachers import SyntheticTeacher
from bridge.rlhf.loop import RLHFConfig, RLHFLoop
from bridge.rlhf.preferences import Comparison, EpisodeBatch, bradley_terry_loss
from bridge.rlhf.queries import (DisagreementQuery, EntropyQuery, InfoGainQuery, OutcomeQuery, RandomQuery,
                                 ensemble_size)
from bridge.rlhf.reward_models import CNNRewardModel, LinearRewardModel, RewardEnsemble, RewardModel, preference_variance
from bridge.rlhf.reward_training import RewardTrainer, RewardTraining, make_optimizer
from bridge.rlhf.step_table import StepTable
from bridge.sim import FEATURE_NAMES, BridgeSim, Feature, StabilityCache, TaskSettings, play_random_episode
from bridge.sim.episode import Episode
from bridge.sim.observation import NUM_PLANES
from bridge.sim.search import solve_layout

ROOT = Path(__file__).resolve().parents[1]
CACHE = StabilityCache()
TINY_CNN = {"conv_layers": 1, "channels": 4, "fc_layers": 1, "fc_width": 8, "batch_norm": False}
# What a CNN member was fitted with before its training moved to reward_model.trainer: NAdam, weight decay 1e-4.
CNN_NADAM = {"optimizer": "nadam", "lr": 3e-5, "weight_decay": 1e-4}


def random_episodes(n, seed):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        sim = BridgeSim(gap=int(rng.choice(range(1, 8))), cache=CACHE)
        play_random_episode(sim, rng)
        out.append(Episode.from_sim(sim))
    return out


def labelled(episodes, seed=0):
    """Consecutive episodes paired and labelled by the θ* teacher."""
    rng, teacher = np.random.default_rng(seed), SyntheticTeacher()
    return [Comparison(0, i, a, b, teacher.preference(a, b, rng), "synthetic", 0.0)
            for i, (a, b) in enumerate(zip(episodes[::2], episodes[1::2]))]


def linear_members(bootstrap=None, n=3, lr=1e-2, **training):
    """``n`` linear members with their trainer (Adam at ``lr``; ``training``: the rest of RewardTraining)."""
    return RewardTrainer(RewardEnsemble([LinearRewardModel(seed=i) for i in range(n)]),
                         RewardTraining(lr=lr, bootstrap=bootstrap, **training))


def cnn_trainer(*members, **training):
    """CNN ``members`` with their trainer (CNN_NADAM, ``training`` overriding it)."""
    return RewardTrainer(RewardEnsemble(list(members)), RewardTraining(**{**CNN_NADAM, **training}))


def final(episodes, **changes):
    """The loop's final training as it was set by ``rlhf.final_*``: ``episodes`` SAC episodes, 64 transitions a
    batch, one probe episode a gap, a checkpoint every 10 000 transitions (``changes``: the rest)."""
    return TrainConfig(**{"total_frames": None, "total_episodes": episodes, "frames_per_batch": 64, "eval_every": 0,
                          "eval_episodes": 1, "checkpoint_every": 10_000, "stop_at_success": None, **changes})


@pytest.fixture(scope="module")
def comparisons():
    return labelled(random_episodes(200, seed=0))


@pytest.fixture(scope="module")
def fitted(comparisons):
    """Three linear members fitted on the same 100 pairs as a round does (1000 epochs, batches of 32, lr 1e-2),
    with and without their own bootstrap resamples."""
    out = {}
    for bootstrap in (True, False):
        trainer = linear_members(bootstrap, epochs=1000, batch_size=32)
        trainer.fit(comparisons, 0.9, np.random.default_rng(1))
        out[bootstrap] = trainer.ensemble
    return out


# ------------------------------------------------------------------ §1: an ensemble that disagrees
def test_bootstrap_is_on_for_ensembles_and_off_for_one_model():
    assert linear_members().bootstrap and not linear_members(False).bootstrap
    assert not RewardTrainer(RewardEnsemble([LinearRewardModel()])).bootstrap


def test_after_a_fit_on_the_same_pairs_bootstrapped_members_still_differ(fitted):
    # Measured: the largest per-feature standard deviation over members is 0.28 with bootstrap and 0.10 without
    # (2.95 at initialisation); without it, the members converge to one optimum.
    spread = {b: e.member_coefficients.std(0).max() for b, e in fitted.items()}
    assert spread[True] > 0.2 and spread[True] > 2 * spread[False]
    metrics = fitted[True].coefficient_metrics()
    assert max(metrics[f"member_std_{name}"] for name in FEATURE_NAMES) == pytest.approx(spread[True])
    assert "member_std_action" not in RewardEnsemble([LinearRewardModel()]).coefficient_metrics()


def test_a_refit_keeps_bootstrapped_members_apart_and_without_bootstrap_they_collapse(fitted, comparisons):
    spread = {}
    for bootstrap, ensemble in fitted.items():
        again = linear_members(bootstrap, epochs=1000, batch_size=32)
        again.ensemble.load_state_dict(ensemble.state_dict())
        again.fit(comparisons, 0.9, np.random.default_rng(2))
        spread[bootstrap] = again.ensemble.member_coefficients.std(0).max()
    assert spread[True] > 0.1 and spread[False] < 0.05 and spread[True] > 5 * spread[False]


def test_disagreement_picks_pairs_whose_variance_is_above_the_candidates_median(fitted):
    episodes = random_episodes(160, seed=9)  # not the training pairs
    variances = {}
    for bootstrap, ensemble in fitted.items():
        query = DisagreementQuery(oversampling=2)
        chosen = query.select(episodes, 40, ensemble, 0.9, np.random.default_rng(4))
        candidates = query.candidates(len(episodes), np.random.default_rng(4))
        variance = preference_variance(query.probabilities(episodes, candidates, ensemble, 0.9))
        median = variance.median()
        assert all(variance[candidates.index(p)] > median for p in chosen)
        assert query.statistics["candidate_p_variance"] == pytest.approx(float(variance.mean()))
        assert query.statistics["chosen_p_variance"] > query.statistics["candidate_p_variance"]
        variances[bootstrap] = float(variance.mean())
    assert variances[True] > 5 * variances[False]  # the ranking is of disagreement, not of numerical noise


def test_bootstrap_is_reproducible_from_the_generator(comparisons):
    a, b = linear_members(epochs=5, batch_size=8), linear_members(epochs=5, batch_size=8)
    for trainer in (a, b):
        trainer.fit(comparisons[:30], 0.9, np.random.default_rng(7))
    np.testing.assert_array_equal(a.ensemble.member_coefficients, b.ensemble.member_coefficients)


# ------------------------------------------------------------------ §2: information-gain queries
def test_info_gain_is_the_mutual_information_between_the_label_and_the_member():
    p = torch.tensor([[0.99, 0.5, 0.9, 0.7], [0.01, 0.5, 0.9, 0.7], [0.99, 0.5, 0.9, 0.1]])

    def h(x):
        return -(x * math.log(x) + (1 - x) * math.log(1 - x))

    scores = InfoGainQuery().score(p)
    for k in range(4):
        column = p[:, k].tolist()
        assert scores[k].item() == pytest.approx(h(np.mean(column)) - np.mean([h(x) for x in column]), abs=1e-5)
    # Sure members that disagree: the most to learn; agreeing members, sure or not: nothing (where entropy peaks).
    assert scores[0] > scores[3] > 0 and scores[1] == pytest.approx(0, abs=1e-6)
    assert scores[2] == pytest.approx(0, abs=1e-6)
    entropy = EntropyQuery().score(p)
    assert entropy[1] > entropy[0]


def test_info_gain_selects_its_best_candidates_and_composes(fitted, compose):
    episodes = random_episodes(40, seed=11)
    query = InfoGainQuery(oversampling=2)
    chosen = query.select(episodes, 10, fitted[True], 0.9, np.random.default_rng(5))
    candidates = query.candidates(len(episodes), np.random.default_rng(5))
    scores = query.score(query.probabilities(episodes, candidates, fitted[True], 0.9))
    best = {candidates[int(k)] for k in torch.argsort(scores, descending=True)[:10]}
    assert set(chosen) == best and len(set(i for pair in chosen for i in pair)) == 20
    cfg = compose("rlhf", "query=info_gain")
    composed = instantiate(cfg.query)
    assert type(composed) is InfoGainQuery and ensemble_size(cfg.reward_model.ensemble_size, composed) == 3


# ------------------------------------------------------------------ outcome queries
def failures_on(gap, n, seed):
    rng, out = np.random.default_rng(seed), []
    while len(out) < n:
        sim = BridgeSim(gap=gap, cache=CACHE)
        play_random_episode(sim, rng)
        if not sim.success:
            out.append(Episode.from_sim(sim))
    return out


def test_outcome_queries_label_a_rare_bridge_that_uniform_pairs_mostly_miss():
    bridge = Episode.from_sim(solve_layout(3, theta=None).replay())
    assert bridge.success
    pool = failures_on(3, 79, seed=1) + [bridge]  # one gap-3 episode in 80 bridged, as a policy's rare find
    outcomes, uniform = OutcomeQuery(oversampling=10), RandomQuery()
    assert outcomes.episodes_needed(4) == 80
    found = {"outcomes": 0, "random": 0}
    for seed in range(20):
        order = np.random.default_rng(seed).permutation(len(pool))
        episodes = [pool[i] for i in order]
        at = int(np.flatnonzero(order == len(pool) - 1)[0])
        for name, query in (("outcomes", outcomes), ("random", uniform)):
            chosen = query.select(episodes, 4, None, 0.9, np.random.default_rng(100 + seed))
            assert len(chosen) == 4 and len({i for pair in chosen for i in pair}) == 8
            found[name] += any(at in pair for pair in chosen)
        assert outcomes.statistics["chosen_bridged"] == pytest.approx(1 / 8)
        assert outcomes.statistics["candidate_bridged"] == pytest.approx(1 / 80)
        assert outcomes.statistics["candidate_bridges_gap3"] == outcomes.statistics["chosen_bridges_gap3"] == 1
    # Every round's labels hold the bridge; uniform pairs show it in 4 of 40 candidate pairs' worth of rounds.
    assert found["outcomes"] == 20 and found["random"] <= 8


def test_rare_endings_come_first_and_the_rest_are_uniform_pairs():
    bridge1 = Episode.from_sim(solve_layout(1, theta=None).replay())
    fell = failures_on(1, 1, seed=2) + failures_on(3, 30, seed=3)
    episodes = [bridge1] * 9 + fell  # gap 1 mostly bridges: its one failure is rare; gap 3 mostly falls
    share = OutcomeQuery.shares(episodes)
    assert share[:9].tolist() == [0.9] * 9 and share[9] == pytest.approx(0.1)
    ends = [e.failure_reason for e in fell[1:]]
    assert share[10:].tolist() == [ends.count(r) / 30 for r in ends]
    query = OutcomeQuery(oversampling=3, rare_share=0.1)
    uniform = RandomQuery()
    for seed in range(5):
        candidates = query.candidates(len(episodes), np.random.default_rng(seed))
        score = [min(share[i] for i in pair) for pair in candidates]
        rare = sorted((p for p, s in zip(candidates, score) if s <= 0.1), key=lambda p: min(share[i] for i in p))
        rest = [p for p, s in zip(candidates, score) if s > 0.1]
        chosen = query.select(episodes, 6, None, 0.9, np.random.default_rng(seed))
        assert chosen == (rare + rest)[:6] and len(rare) >= 1  # the gap-1 failure, or a rare way of failing gap 3
        assert query.statistics["chosen_rare"] == pytest.approx(len(rare[:6]) / 6)
        # With no rare ending at all, the pairs are random's.
        plain = [bridge1] * 20
        assert query.select(plain, 4, None, 0.9, np.random.default_rng(seed)) == \
            uniform.select(plain, 4, None, 0.9, np.random.default_rng(seed))


def test_outcome_queries_compose_and_refuse_bad_settings(compose):
    cfg = compose("rlhf", "query=outcomes")
    query = instantiate(cfg.query)
    assert type(query) is OutcomeQuery and query.oversampling == 10 and query.rare_share == 0.1
    assert cfg.reward_model.ensemble_size is None and ensemble_size(None, query) == 1  # one model, as random's
    with pytest.raises(ValueError, match="query.oversampling must be ≥ 1"):
        OutcomeQuery(oversampling=0.5)
    with pytest.raises(ValueError, match=r"reward_model\.ensemble_size=0"):
        ensemble_size(0, query)
    with pytest.raises(ValueError, match=r"query.rare_share must be in \(0, 1\]"):
        OutcomeQuery(rare_share=0)


# ------------------------------------------------------------------ §3: the CNN reward
def with_outcome(episode, success):
    """The same moves (so the same planes), ending in success or in failure."""
    features = episode.features.copy()
    features[-1, Feature.SUCCESS], features[-1, Feature.FAILURE] = float(success), float(not success)
    return dataclasses.replace(episode, features=features, success=success)


def outcome_pairs(episodes, seed):
    rng = np.random.default_rng(seed)
    pairs = []
    for i, e in enumerate(episodes):
        won, lost = with_outcome(e, True), with_outcome(e, False)
        first_wins = bool(rng.integers(2))
        pairs.append(Comparison(0, i, won if first_wins else lost, lost if first_wins else won,
                                float(first_wins), "synthetic", 0.0))
    return pairs


def batches(pairs):
    return EpisodeBatch.of([c.first for c in pairs], 0.9, True), EpisodeBatch.of([c.second for c in pairs], 0.9, True)


def accuracy(ensemble, pairs):
    return ensemble.preference_metrics(*batches(pairs), torch.tensor([c.label for c in pairs]))["accuracy"]


@pytest.mark.parametrize("outcome", CNNRewardModel.OUTCOMES)
def test_the_cnn_learns_success_and_failure_that_the_planes_alone_do_not_show(outcome):
    episodes = random_episodes(24, seed=3)
    train, test = outcome_pairs(episodes[:16], seed=0), outcome_pairs(episodes[16:], seed=1)
    results = {}
    for step_features in (("success", "failure"), ()):
        trainer = cnn_trainer(CNNRewardModel(seed=0, network=TINY_CNN, step_features=step_features, outcome=outcome),
                              lr=3e-3, epochs=60, batch_size=8)
        ensemble = trainer.ensemble
        before = accuracy(ensemble, test)
        trainer.fit(train, 0.9, np.random.default_rng(0))
        results[step_features] = (before, accuracy(ensemble, test), ensemble.preference_probabilities(*batches(test)))
        if step_features:
            ensemble_with_outcome = ensemble
    before, after, _ = results[("success", "failure")]
    assert after == 1.0 and after > before
    if outcome == "added":  # what a success and a failure are worth, as MLflow shows them per round
        worth = ensemble_with_outcome.coefficient_metrics()
        assert set(worth) == {"outcome_success", "outcome_failure"}
        assert worth["outcome_success"] > 0 > worth["outcome_failure"]
    # The planes alone: identical planes, equal returns, P = 0.5 on every pair whatever the fit.
    torch.testing.assert_close(results[()][2], torch.full((1, len(test)), 0.5))


def test_an_added_outcome_is_worth_the_same_on_every_picture_and_a_joined_one_is_not():
    batch = EpisodeBatch.of(random_episodes(6, seed=4), 0.9, with_observations=True)
    features, observations = batch.features[batch.mask], batch.observations[batch.mask]
    won, lost = features.clone(), features.clone()
    won[:, Feature.SUCCESS], won[:, Feature.FAILURE] = 1.0, 0.0
    lost[:, Feature.SUCCESS], lost[:, Feature.FAILURE] = 0.0, 1.0
    added = CNNRewardModel(seed=0, network=TINY_CNN, outcome="added")
    with torch.no_grad():
        added.outcome_weight.copy_(torch.tensor([2.0, -3.0]))
        gain = added(won, observations) - added(lost, observations)
        torch.testing.assert_close(gain, torch.full_like(gain, 5.0))
        joined = CNNRewardModel(seed=0, network=TINY_CNN)
        assert float((joined(won, observations) - joined(lost, observations)).std()) > 1e-3


def test_the_added_weights_learn_at_their_own_rate():
    pairs = outcome_pairs(random_episodes(8, seed=5), seed=0)
    moved = {}
    for outcome_lr in (None, 1e-2):
        trainer = cnn_trainer(CNNRewardModel(seed=0, network=TINY_CNN, outcome="added"), outcome_lr=outcome_lr,
                              epochs=5, batch_size=4)
        trainer.fit(pairs, 0.9, np.random.default_rng(0))
        moved[outcome_lr] = float(trainer.ensemble.members[0].outcome_weight.detach().abs().max())
    # NAdam moves a weight by about its learning rate a step: 10 steps at 3e-5, then at 1e-2
    assert moved[None] < 10 * 3e-5 * 1.5 and moved[1e-2] > 100 * moved[None]


def test_the_cnn_reads_the_step_features_in_every_layout_the_loop_uses():
    model = CNNRewardModel(seed=0, network=TINY_CNN)
    batch = EpisodeBatch.of(random_episodes(3, seed=4), 0.9, with_observations=True)
    assert model(batch.features, batch.observations).shape == batch.mask.shape  # (E, T): fitting
    flat = model(batch.features.reshape(-1, 6), batch.observations.flatten(0, 1))  # relabel, env
    torch.testing.assert_close(flat, model(batch.features, batch.observations).reshape(-1))
    success = batch.features.clone()
    success[..., Feature.SUCCESS] = 1 - success[..., Feature.SUCCESS]
    assert not torch.equal(model(success, batch.observations), model(batch.features, batch.observations))


@pytest.mark.parametrize("choice, conv, channels, fc_layers, batch_norm", [
    ("cnn", 1, 8, 1, False), ("cnn_small", 1, 8, 1, False), ("cnn_report", 5, 64, 3, True),
])
def test_the_cnn_presets_are_named_for_what_they_are_and_not_the_policys(choice, conv, channels, fc_layers,
                                                                       batch_norm, compose):
    cfg = compose("rlhf", f"reward_model={choice}", "agent=small")
    model = instantiate(cfg.reward_model.model, seed=0)
    convolutions = [m for m in model.encoder if isinstance(m, torch.nn.Conv2d)]
    assert len(convolutions) == conv and convolutions[0].out_channels == channels
    assert sum(isinstance(m, torch.nn.Linear) for m in model.head) == fc_layers + 1
    assert any(isinstance(m, torch.nn.BatchNorm2d) for m in model.encoder) == batch_norm
    assert model.step_index == [Feature.SUCCESS, Feature.FAILURE]
    optimizer = make_optimizer(model, RewardTraining(**cfg.reward_model.trainer))
    assert optimizer.__class__.__name__ == "NAdam" and optimizer.param_groups[0]["lr"] == 3e-5
    assert optimizer.param_groups[0]["weight_decay"] == 1e-4


# ------------------------------------------------------------------ §1, §4: the loop logs spread and the start
def test_the_loop_logs_the_initial_coefficients_and_the_members_spread(tmp_path, recorder):
    torch.manual_seed(0)
    settings = TaskSettings(gaps=(1, 2))
    agent = SACAgent(NUM_PLANES, 16, NetworkSpec(conv_layers=1, channels=4, fc_layers=1, fc_width=16, batch_norm=False),
                     SACConfig(batch_size=16, warmup=32, buffer_capacity=5000, updates_per_step=0.25))
    reward = linear_members(epochs=10, batch_size=4)
    initial = reward.ensemble.coefficients
    cfg = RLHFConfig(policy_episodes=8, final=final(8), eval_episodes=1, heldout_pairs=10)
    loop = RLHFLoop(agent, reward, DisagreementQuery(), SyntheticTeacher(), [4, 4],
                    lambda seed, reward: BridgeEnv(batch_size=(4,), settings=settings, reward=reward, seed=seed),
                    cfg, settings, run_dir=tmp_path, tracker=recorder, seed=3)
    loop.run_round(0)
    loop.run_round(1)
    (step, first), *rounds = [(s, m) for s, m in recorder.logged if "reward/loss" in m or "initial/w_action" in m]
    assert step == 0 and "reward/loss" not in first  # logged before the first fit
    np.testing.assert_allclose([first[f"initial/w_{n}"] for n in FEATURE_NAMES], initial, rtol=1e-6)
    assert first["initial/member_std_sides"] > 0.5 and "initial/cosine_theta" in first
    assert [s for s, _ in rounds] == [0, 1] and sum("initial/w_action" in m for _, m in recorder.logged) == 1
    for _, metrics in rounds:
        assert all(f"reward/member_std_{n}" in metrics for n in FEATURE_NAMES)
        assert metrics["reward/heldout_p_variance"] >= 0 and 0 <= metrics["reward/heldout_accuracy"] <= 1
        assert metrics["queries/chosen_p_variance"] >= metrics["queries/candidate_p_variance"] > 0


def test_a_round_with_outcome_queries_logs_the_bridges_it_saw_and_labelled(tmp_path, recorder):
    torch.manual_seed(0)
    settings = TaskSettings(gaps=(1, 2))
    agent = SACAgent(NUM_PLANES, 16, NetworkSpec(conv_layers=1, channels=4, fc_layers=1, fc_width=16, batch_norm=False),
                     SACConfig(batch_size=16, warmup=32, buffer_capacity=5000, updates_per_step=0.25,
                               target_lower_bound="lowest_reward"))
    cfg = RLHFConfig(policy_episodes=8, final=final(8), eval_episodes=1, heldout_pairs=10)
    reward = RewardTrainer(RewardEnsemble([LinearRewardModel(seed=0)]), RewardTraining(lr=1e-4, epochs=10, batch_size=4))
    loop = RLHFLoop(agent, reward, OutcomeQuery(oversampling=10),
                    SyntheticTeacher(), [4], lambda seed, reward: BridgeEnv(batch_size=(4,), settings=settings,
                                                                            reward=reward, seed=seed),
                    cfg, settings, run_dir=tmp_path, tracker=recorder, seed=3)
    metrics = loop.run_round(0)
    played = loop.generate(loop.query.episodes_needed(4), seed=0)
    assert len(played) == 80 and len(loop.preferences) == 4
    for gap in (1, 2):
        assert 0 <= metrics[f"queries/chosen_bridges_gap{gap}"] <= metrics[f"queries/candidate_bridges_gap{gap}"]
    assert metrics["queries/candidate_bridges_gap1"] > 0  # an untrained policy bridges gap 1 now and then
    labelled = sum(e.success for c in loop.preferences.comparisons for e in (c.first, c.second))
    assert labelled == metrics["queries/chosen_bridges_gap1"] + metrics["queries/chosen_bridges_gap2"]
    # the critic's bound is the lowest reward the buffer holds under the fitted reward, and it is logged
    stored = agent.buffer.storage._storage.get(("next", "reward"))[: len(agent.buffer)]
    assert metrics["policy/target_lower_bound"] == pytest.approx(float(stored.min()))


def test_a_random_query_measures_an_ensembles_spread_and_not_a_single_models(fitted):
    episodes = random_episodes(20, seed=12)
    query = RandomQuery()
    query.select(episodes, 10, fitted[True], 0.9, np.random.default_rng(0))
    assert query.statistics["candidate_p_variance"] == query.statistics["chosen_p_variance"] > 0
    query.select(episodes, 10, RewardEnsemble([LinearRewardModel()]), 0.9, np.random.default_rng(0))
    assert query.statistics == {}


# ------------------------------------------------------------------ §6: bad input
@pytest.mark.parametrize("strategy", [DisagreementQuery, EntropyQuery, InfoGainQuery])
def test_an_ensemble_query_of_one_model_names_the_key(strategy):
    assert ensemble_size(None, strategy()) == 3 and ensemble_size(2, strategy()) == 2  # null: the strategy's own
    with pytest.raises(ValueError, match=r"^reward_model\.ensemble_size=1: allowed: ≥ 2 .*query=random"):
        ensemble_size(1, strategy())
    with pytest.raises(ValueError, match=r"^reward_model\.ensemble_size=1: allowed: ≥ 2"):
        strategy().select(random_episodes(8, seed=1), 2, RewardEnsemble([LinearRewardModel()]), 0.9,
                          np.random.default_rng(0))


def test_bootstrap_on_one_model_is_ignored_with_a_warning(comparisons):
    with pytest.warns(UserWarning, match=r"reward_model\.trainer\.bootstrap=true is ignored for a single reward model"):
        asked = linear_members(True, n=1, epochs=20, batch_size=32)
    plain = linear_members(n=1, epochs=20, batch_size=32)
    for trainer in (asked, plain):
        trainer.fit(comparisons, 0.9, np.random.default_rng(0))
    assert not asked.bootstrap
    np.testing.assert_array_equal(asked.ensemble.coefficients, plain.ensemble.coefficients)  # every comparison


@pytest.mark.parametrize("make, match", [
    (lambda: RewardTraining(optimizer="sgd"), r"reward_model\.trainer\.optimizer='sgd': allowed are 'adam', 'nadam'"),
    (lambda: RewardTraining(init="restart"), r"reward_model\.trainer\.init='restart': allowed are 'continue', 'fresh'"),
    (lambda: LinearRewardModel(normalisation="unit"), r"unknown normalisation 'unit'; allowed: report, ball, none"),
    (lambda: CNNRewardModel(network=TINY_CNN, step_features=["win"]),
     r"step_features: unknown feature\(s\) 'win'; allowed: action, closer"),
    (lambda: CNNRewardModel(network=TINY_CNN, outcome="sum"), r"outcome: 'sum' is not one of joined, added"),
    (lambda: DisagreementQuery(oversampling=0.5), r"query\.oversampling must be ≥ 1"),
    (lambda: RewardTraining(validation=1.0), r"reward_model\.trainer\.validation=1\.0: allowed: a share in \[0, 1\)"),
    (lambda: RewardTraining(patience=5), r"reward_model\.trainer\.patience=5: allowed: null, or ≥ 1 epochs with "
                                         r"reward_model\.trainer\.validation > 0"),
    (lambda: RewardTraining(validation=0.2, patience=0), r"reward_model\.trainer\.patience=0: allowed"),
])
def test_bad_reward_settings_name_the_key_and_what_is_allowed(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_make_ensemble_bootstraps_ensembles_unless_switched_off(compose):
    from bridge.experiment import ensemble_size as size_of, make_ensemble, make_reward_trainer

    cfg = compose("rlhf", "query=disagreement")
    trainer = make_reward_trainer(cfg, make_ensemble(cfg, size_of(cfg, instantiate(cfg.query))))
    assert len(trainer.ensemble.members) == 3 and trainer.bootstrap
    assert len({tuple(m.coefficients) for m in trainer.ensemble.members}) == 3  # their own initialisations
    off = compose("rlhf", "query=disagreement", "reward_model.trainer.bootstrap=false")
    assert not make_reward_trainer(off, make_ensemble(off, 3)).bootstrap
    cfg = compose("rlhf")
    assert not make_reward_trainer(cfg, make_ensemble(cfg, 1)).bootstrap


def test_the_linear_report_preset_is_nadam_at_1e_4_a_step_per_pair(compose):
    cfg = compose("rlhf", "reward_model=linear_report")
    optimizer = make_optimizer(instantiate(cfg.reward_model.model, seed=0), RewardTraining(**cfg.reward_model.trainer))
    assert optimizer.__class__.__name__ == "NAdam" and optimizer.param_groups[0]["lr"] == 1e-4
    assert cfg.reward_model.trainer.batch_size == 1
    cfg = compose("rlhf")
    optimizer = make_optimizer(instantiate(cfg.reward_model.model, seed=0), RewardTraining(**cfg.reward_model.trainer))
    assert optimizer.__class__.__name__ == "Adam"


# ------------------------------------------------------------------ helpers
def instantiate(node, **kwargs):
    from hydra.utils import instantiate as hydra_instantiate

    return hydra_instantiate(node, **kwargs)


# ------------------------------------------------------------------ the vectorised linear fit
@pytest.mark.parametrize("normalisation, bootstrap, n", [("report", True, 3), ("ball", None, 1), ("none", False, 2)])
def test_the_vectorised_linear_fit_takes_the_general_path_s_steps(comparisons, monkeypatch, normalisation,
                                                                   bootstrap, n):
    """Linear members under Adam are fitted in one vectorised pass; it gives what the per-member autograd loop
    gives: the same coefficients, loss and Adam state, over two fits (the second continuing the first's state)."""
    def members():
        return RewardTrainer(RewardEnsemble([LinearRewardModel(seed=i, normalisation=normalisation) for i in range(n)]),
                             RewardTraining(lr=1e-2, bootstrap=bootstrap, epochs=50, batch_size=32))

    fast, general = members(), members()
    assert fast._fits_linear_in_closed_form()
    monkeypatch.setattr(general, "_fits_linear_in_closed_form", lambda: False)
    for part, seed in ((comparisons[:40], 3), (comparisons[30:100], 4)):
        losses = [t.fit(part, 0.9, np.random.default_rng(seed)) for t in (fast, general)]
        assert losses[0] == pytest.approx(losses[1], rel=1e-4)
        np.testing.assert_allclose(fast.ensemble.member_coefficients, general.ensemble.member_coefficients, atol=2e-5)
        for a, b in zip(fast.optimizers, general.optimizers):
            (sa,), (sb,) = a.state.values(), b.state.values()
            assert float(sa["step"]) == float(sb["step"])
            torch.testing.assert_close(sa["exp_avg"], sb["exp_avg"], atol=1e-5, rtol=1e-4)
            torch.testing.assert_close(sa["exp_avg_sq"], sb["exp_avg_sq"], atol=1e-6, rtol=1e-4)
    assert float(next(iter(fast.optimizers[0].state.values()))["step"]) == 50 * 2 + 50 * 3


def test_nadam_linear_members_keep_the_general_path():
    trainer = RewardTrainer(RewardEnsemble([LinearRewardModel()]), RewardTraining(optimizer="nadam"))
    assert not trainer._fits_linear_in_closed_form()


def test_reward_model_ensemble_size_sets_the_members_of_every_strategy_and_null_is_the_strategy_s_own(compose):
    from bridge.experiment import ensemble_size as size_of

    for query, default in (("random", 1), ("outcomes", 1), ("disagreement", 3), ("entropy", 3), ("info_gain", 3)):
        cfg = compose("rlhf", f"query={query}", "reward_model.ensemble_size=5")
        assert size_of(cfg, instantiate(cfg.query)) == 5
        cfg = compose("rlhf", f"query={query}")
        assert cfg.reward_model.ensemble_size is None and size_of(cfg, instantiate(cfg.query)) == default
    with pytest.raises(Exception, match="query.ensemble_size"):  # the one key: no other sets the number
        compose("rlhf", "query=disagreement", "query.ensemble_size=5")


def test_the_cnn_reads_only_real_transitions_and_gets_the_padded_batch_s_returns_and_gradients():
    episodes = random_episodes(12, seed=5)
    assert len({len(e) for e in episodes}) > 1  # padding to the longest episode happens
    batch = EpisodeBatch.of(episodes, 0.9, with_observations=True)
    model = CNNRewardModel(seed=0, network=TINY_CNN)
    seen = []
    model.encoder.register_forward_hook(lambda module, inputs, output: seen.append(inputs[0].shape[0]))
    fast = model.returns(batch)
    assert seen == [int(batch.mask.sum())] < [batch.mask.numel()]
    padded = RewardModel.returns(model, batch)  # every padded step through the network, then masked
    torch.testing.assert_close(fast, padded)
    grads = []
    for value in (fast, padded):
        model.zero_grad()
        value.sum().backward(retain_graph=True)
        grads.append([p.grad.clone() for p in model.parameters()])
    for a, b in zip(*grads):
        torch.testing.assert_close(a, b)


# ------------------------------------------------------------------ the deduplicated CNN fit
def repeated_steps(seed=5):
    """Pairs whose steps repeat: each episode against itself with the other outcome (the same planes on both
    sides but the last step), and again against other episodes."""
    episodes = random_episodes(8, seed=seed)
    return outcome_pairs(episodes, seed) + labelled(episodes[:4] + episodes[4:][::-1])


def cnn_fits(pairs, network, n=2):
    """The same members fitted by the deduplicated and by the per-subset path, and the rows each encoded.

    At the presets' learning rate: the two paths add a repeated step's gradients in another order, and Adam
    turns a rounding difference in a gradient near 0 into a difference of up to lr in its parameter."""
    out = {}
    for dedupe in (True, False):
        trainer = cnn_trainer(*(CNNRewardModel(seed=i, network=network) for i in range(n)), epochs=4, batch_size=4)
        seen = []
        for member in trainer.ensemble.members:
            member.encoder.register_forward_hook(lambda module, inputs, output: seen.append(inputs[0].shape[0]))
        rng = np.random.default_rng(3)
        loss = trainer.fit(pairs, 0.9, rng, dedupe=dedupe)
        out[dedupe] = trainer, loss, sum(seen), rng.random()  # the last: where the generator was left
    return out


def test_the_deduplicated_cnn_fit_gives_the_per_subset_fit_s_parameters_and_loss():
    pairs = repeated_steps()
    first, second = batches(pairs)
    table = StepTable.of(first, second, CNNRewardModel(network=TINY_CNN).step_index)
    assert len(table.features) < table.steps == int(first.mask.sum() + second.mask.sum())
    fits = cnn_fits(pairs, TINY_CNN)
    (fast, fast_loss, fast_rows, fast_draw), (plain, plain_loss, plain_rows, plain_draw) = fits[True], fits[False]
    assert fast.ensemble.members[0].rows_are_independent and fast_rows < plain_rows  # fewer rows through the network
    assert fast_draw == plain_draw  # the same bootstrap samples and batch orders
    assert fast_loss == pytest.approx(plain_loss, rel=1e-5, abs=1e-7)
    for a, b in zip(fast.ensemble.parameters(), plain.ensemble.parameters()):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)
    for a, b in zip(fast.optimizers, plain.optimizers):
        for sa, sb in zip(a.state.values(), b.state.values()):
            torch.testing.assert_close(sa["exp_avg"], sb["exp_avg"], atol=1e-5, rtol=1e-4)


def test_the_step_table_s_returns_and_gradients_are_the_subsets():
    pairs = repeated_steps(seed=6)
    first, second = batches(pairs)
    model = CNNRewardModel(seed=0, network=TINY_CNN)
    index = torch.tensor([0, 3, 3, 9, 11])  # a pair twice, as a bootstrap resample has them
    expected = (model.returns(first.subset(index)), model.returns(second.subset(index)))
    for columns, together in ((model.step_index, True), (None, False)):
        table = StepTable.of(first, second, columns)
        got = table.returns(model, index, together)
        grads = []
        for value in (got, expected):
            model.zero_grad()
            (value[0] - 2 * value[1]).sum().backward(retain_graph=True)
            grads.append([p.grad.clone() for p in model.parameters()])
        for a, b in zip(got + tuple(grads[0]), expected + tuple(grads[1])):
            torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)


def test_the_step_table_reads_its_rows_channels_last_with_the_same_numbers():
    pairs = repeated_steps(seed=6)
    first, second = batches(pairs)
    model = CNNRewardModel(seed=0, network=TINY_CNN)
    table = StepTable.of(first, second, model.step_index)
    plain = torch.cat([first.observations[first.mask], second.observations[second.mask]])
    rows = torch.tensor([4, 0, 4, len(table.features) - 1])
    planes = table.planes(rows)
    assert planes.is_contiguous(memory_format=torch.channels_last) and not planes.is_contiguous()
    assert planes.shape == (4,) + plain.shape[1:]
    distinct = {tuple(map(float, row.flatten())) for row in plain}
    assert {tuple(map(float, row.flatten())) for row in planes} <= distinct
    # the first convolution would lay the plain rows out so itself: bit-identical rewards
    assert torch.equal(model(table.features[rows], planes),
                       model(table.features[rows], table.observations[rows].contiguous()))


def test_cnn_members_with_batch_norm_keep_their_two_passes_and_their_numbers():
    network = {**TINY_CNN, "batch_norm": True}
    fits = cnn_fits(repeated_steps(), network)
    (fast, fast_loss, fast_rows, _), (plain, plain_loss, plain_rows, _) = fits[True], fits[False]
    assert not fast.ensemble.members[0].rows_are_independent
    assert fast_rows == plain_rows and fast_loss == plain_loss  # every real step, each side its own pass
    for a, b in zip(fast.ensemble.state_dict().values(), plain.ensemble.state_dict().values()):  # with batch norm's running stats
        torch.testing.assert_close(a, b, atol=0, rtol=0)


# ------------------------------------------------------------------ a fit that stops on held-back labels
def held_back_loss(ensemble, comparisons, held):
    """Each member's Bradley–Terry loss on the comparisons at ``held``."""
    first, second = (EpisodeBatch.of([getattr(comparisons[i], side) for i in held], 0.9, False)
                     for side in ("first", "second"))
    labels = torch.tensor([comparisons[i].label for i in held], dtype=torch.float32)
    with torch.no_grad():
        return [float(bradley_terry_loss(m.returns(first), m.returns(second), labels)) for m in ensemble.members]


def test_a_fit_with_held_back_labels_stops_at_its_best_epoch_on_them(comparisons):
    trainer = linear_members(n=2, lr=0.1, epochs=300, validation=0.3, patience=5)
    held = trainer._held_back(len(comparisons), np.random.default_rng(3))  # the fit's first draw, replayed
    before = held_back_loss(trainer.ensemble, comparisons, held)
    trainer.fit(comparisons, 0.9, np.random.default_rng(3))
    assert len(held) == 30 and all(1 <= e < 300 for e in trainer.epochs_run)  # stopped early
    after = held_back_loss(trainer.ensemble, comparisons, held)
    np.testing.assert_allclose(after, trainer.validation_losses, rtol=1e-5)  # its best epoch's parameters
    assert all(a < b for a, b in zip(after, before))  # learning lowered the loss on labels it never fitted
    metrics = trainer.fit_metrics()
    assert set(metrics) == {"validation_loss", "fit_epochs"} and metrics["fit_epochs"] < 300
    plain = linear_members(n=2, lr=0.1, epochs=300)
    plain.fit(comparisons, 0.9, np.random.default_rng(3))
    assert plain.fit_metrics() == {} and not plain.epochs_run


def test_without_held_back_labels_a_fit_draws_nothing_more(comparisons):
    # validation=0 is the fit as it was: the same draws of the generator, the same coefficients.
    rng_a, rng_b = np.random.default_rng(4), np.random.default_rng(4)
    a, b = linear_members(epochs=20), linear_members(epochs=20, validation=0.0)
    a.fit(comparisons, 0.9, rng_a)
    b.fit(comparisons, 0.9, rng_b)
    np.testing.assert_array_equal(a.ensemble.coefficients, b.ensemble.coefficients)
    assert rng_a.integers(1 << 30) == rng_b.integers(1 << 30)


def test_cnn_members_fit_on_the_labels_not_held_back_and_end_at_their_best_epoch(comparisons):
    few = comparisons[:24]
    trainer = cnn_trainer(*(CNNRewardModel(seed=i, network=TINY_CNN) for i in range(2)), lr=3e-3, epochs=40,
                          batch_size=8, validation=0.25, patience=3)
    held = trainer._held_back(len(few), np.random.default_rng(5))
    first, second = (EpisodeBatch.of([getattr(few[i], side) for i in held], 0.9, True) for side in ("first", "second"))
    labels = torch.tensor([few[i].label for i in held], dtype=torch.float32)
    trainer.fit(few, 0.9, np.random.default_rng(5))
    with torch.no_grad():
        after = [float(bradley_terry_loss(m.returns(first), m.returns(second), labels)) for m in trainer.ensemble.members]
    np.testing.assert_allclose(after, trainer.validation_losses, rtol=1e-5)
    assert len(held) == 6 and all(1 <= e <= 40 for e in trainer.epochs_run)
