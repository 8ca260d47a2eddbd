"""The RLHF components and loop: schedule, Bradley–Terry, teachers, queries, fitting, relabelling, resume."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from bridge.agents.networks import NetworkSpec
from bridge.agents.sac import SACAgent, SACConfig
from bridge.agents.training import TrainConfig
from bridge.envs import BridgeEnv, LinearFeatureReward
from bridge.envs.bridge_env import MaskedRandomPolicy
from bridge.rlhf.teachers import SyntheticTeacher
from bridge.agents.evaluate import play_episodes, policy_logits
from bridge.rlhf.loop import RLHFConfig, RLHFLoop, round_seed
from bridge.rlhf.preferences import Comparison, EpisodeBatch, PreferenceLog, bradley_terry_loss
from bridge.rlhf.queries import DisagreementQuery, EntropyQuery, RandomQuery, ensemble_size
from bridge.rlhf.reward_models import CNNRewardModel, LinearRewardModel, RewardEnsemble, cosine
from bridge.rlhf.reward_training import RewardTrainer, RewardTraining
from bridge.rlhf.schedule import query_schedule
from bridge.sim import THETA_STAR, BridgeSim, StabilityCache, TaskSettings, play_random_episode
from bridge.sim.distribution import task_distribution
from bridge.sim.episode import Episode
from bridge.sim.observation import NUM_PLANES

CACHE = StabilityCache()
GAPS_1_2 = TaskSettings(gaps=(1, 2))


def random_episodes(n, seed=0, gaps=(1, 2, 3, 4, 5, 6, 7)):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        sim = BridgeSim(gap=int(rng.choice(gaps)), cache=CACHE)
        play_random_episode(sim, rng)
        out.append(Episode.from_sim(sim))
    return out


def episode(features):
    return Episode(1, tuple([1] * len(features)), np.array(features, dtype=float), False)


# ------------------------------------------------------------------ schedule
def test_hyperbolic_schedule_gives_the_reports_counts():
    counts = query_schedule(400, 21, 0.1, "hyperbolic")
    assert counts == [40, 26, 25, 23, 22, 21, 21, 20, 19, 18, 18, 17, 16, 16, 15, 15, 14, 14, 14, 13, 13]


@pytest.mark.parametrize("kind", ["constant", "inverse_quadratic"])
def test_other_schedules_sum_to_the_budget_and_keep_their_shape(kind):
    counts = query_schedule(400, 21, 0.1, kind)
    assert sum(counts) == 400 and counts[0] == 40
    rest = counts[1:]
    if kind == "constant":
        assert max(rest) - min(rest) <= 1
    else:
        assert rest == sorted(rest, reverse=True) and rest[0] > 2 * rest[-1]


def test_bad_schedule_says_what_is_allowed():
    with pytest.raises(ValueError, match="allowed: hyperbolic, constant, inverse_quadratic"):
        query_schedule(400, 21, kind="linear")
    with pytest.raises(ValueError, match="rounds ≥ 1"):
        query_schedule(400, 0)


# ------------------------------------------------------------------ Bradley–Terry
def test_bradley_terry_loss_and_gradient_on_hand_cases():
    r1 = torch.tensor([1.0], requires_grad=True)
    r2 = torch.tensor([0.0], requires_grad=True)
    loss = bradley_terry_loss(r1, r2, torch.tensor([1.0]))
    loss.backward()
    assert loss.item() == pytest.approx(math.log(1 + math.exp(-1)))
    sigma = 1 / (1 + math.exp(-1))
    assert r1.grad.item() == pytest.approx(sigma - 1) and r2.grad.item() == pytest.approx(1 - sigma)
    # A tie label is minimised by equal returns: zero gradient there, loss log 2.
    a, b = torch.tensor([2.0], requires_grad=True), torch.tensor([2.0])
    tie = bradley_terry_loss(a, b, torch.tensor([0.5]))
    tie.backward()
    assert tie.item() == pytest.approx(math.log(2)) and a.grad.item() == pytest.approx(0.0)


# ------------------------------------------------------------------ synthetic teacher
def test_perfect_teacher_prefers_the_higher_discounted_return_and_ties_are_half():
    teacher = SyntheticTeacher()
    rng = np.random.default_rng(0)
    success = episode([[1, 1, 1, 0, 2, 1]])
    failure = episode([[1, 0, 0, 1, 0, 0]])
    assert teacher.preference(success, failure, rng) == 1.0
    assert teacher.preference(failure, success, rng) == 0.0
    assert teacher.preference(failure, episode([[1, 0, 0, 1, 0, 0]]), rng) == 0.5
    assert teacher.value(episode([[1, 0, 0, 0, 0, 0], [1, 0, 0, 0, 0, 0]])) == pytest.approx(-0.2 - 0.9 * 0.2)


def test_mistake_probability_flips_that_share_of_strict_labels():
    teacher = SyntheticTeacher(mistake=0.2)
    rng = np.random.default_rng(1)
    a, b = episode([[1, 1, 1, 0, 2, 1]]), episode([[1, 0, 0, 1, 0, 0]])
    labels = np.array([teacher.preference(a, b, rng) for _ in range(4000)])
    assert abs((labels == 0).mean() - 0.2) < 4 * math.sqrt(0.2 * 0.8 / 4000)


def test_boltzmann_teacher_follows_the_logistic_of_the_return_gap():
    teacher = SyntheticTeacher(beta=0.5)
    rng = np.random.default_rng(2)
    a, b = episode([[1, 1, 0, 0, 1, 1]]), episode([[1, 0, 0, 1, 0, 0]])
    gap = teacher.value(a) - teacher.value(b)
    expected = 1 / (1 + math.exp(-0.5 * gap))
    labels = np.array([teacher.preference(a, b, rng) for _ in range(4000)])
    assert abs(labels.mean() - expected) < 4 * math.sqrt(expected * (1 - expected) / 4000)


def test_myopic_teacher_weights_the_last_steps_more():
    early_good = episode([[1, 1, 0, 0, 1, 1], [1, 0, 0, 0, 0, 0]])
    late_good = episode([[1, 0, 0, 0, 0, 0], [1, 1, 0, 0, 1, 1]])
    rng = np.random.default_rng(0)
    assert SyntheticTeacher(myopic=1.0).preference(early_good, late_good, rng) == 1.0  # γ favours early
    assert SyntheticTeacher(myopic=0.5).preference(early_good, late_good, rng) == 0.0


def test_skip_and_equal_thresholds():
    rng = np.random.default_rng(0)
    bad, worse = episode([[1, 0, 0, 1, 0, 0]]), episode([[1, -1, 0, 1, 0, 0]])
    assert SyntheticTeacher(skip_threshold=0.0).preference(bad, worse, rng) is None
    assert SyntheticTeacher(equal_threshold=0.5).preference(bad, worse, rng) == 0.5
    assert SyntheticTeacher().preference(bad, worse, rng) == 1.0
    labelled = SyntheticTeacher(skip_threshold=0.0).label(0, [(bad, worse)], rng)
    assert labelled == []


@pytest.mark.parametrize("kwargs,match", [({"mistake": 1.5}, "feedback.mistake"), ({"beta": 0}, "feedback.beta"),
                                          ({"myopic": 0}, "feedback.myopic")])
def test_bad_teacher_settings_name_the_key(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SyntheticTeacher(**kwargs)


# ------------------------------------------------------------------ queries
def test_random_query_uses_each_episode_at_most_once():
    pairs = RandomQuery().select(random_episodes(20), 10, None, 0.9, np.random.default_rng(0))
    flat = [i for p in pairs for i in p]
    assert len(pairs) == 10 and len(set(flat)) == 20


def linear_ensemble(weights):
    members = [LinearRewardModel(seed=i, normalisation="none") for i in range(len(weights))]
    for m, w in zip(members, weights):
        m.w.data = torch.tensor(w, dtype=torch.float32)
    return RewardEnsemble(members)


@pytest.mark.parametrize("strategy,score", [
    (DisagreementQuery(oversampling=2), lambda p: p.var(0, unbiased=False)),
    (EntropyQuery(oversampling=2),
     lambda p: -(p.mean(0) * p.mean(0).log() + (1 - p.mean(0)) * (1 - p.mean(0)).log())),
])
def test_scored_queries_keep_the_highest_scoring_candidates(strategy, score):
    ensemble = linear_ensemble([THETA_STAR, [0, 1, 0, 0, 0, 0], [0.5, -1, 2, 0, 1, 0]])
    episodes = random_episodes(strategy.episodes_needed(5), seed=3)
    assert len(episodes) == 20
    chosen = strategy.select(episodes, 5, ensemble, 0.9, np.random.default_rng(4))
    candidates = strategy.candidates(len(episodes), np.random.default_rng(4))
    first = EpisodeBatch.of([episodes[i] for i, _ in candidates], 0.9)
    second = EpisodeBatch.of([episodes[j] for _, j in candidates], 0.9)
    scores = score(ensemble.preference_probabilities(first, second))
    best = {candidates[int(k)] for k in torch.argsort(scores, descending=True)[:5]}
    assert set(chosen) == best and len(chosen) == 5
    assert min(scores[[candidates.index(p) for p in chosen]]) >= max(
        scores[[k for k, p in enumerate(candidates) if p not in best]])


def test_a_scored_query_needs_an_ensemble():
    with pytest.raises(ValueError, match=r"reward_model\.ensemble_size=1: allowed: ≥ 2"):
        ensemble_size(1, DisagreementQuery())


# ------------------------------------------------------------------ reward models
def test_linear_reward_fitted_on_labelled_random_trajectories_points_towards_theta_star():
    rng = np.random.default_rng(0)
    episodes = random_episodes(600, seed=5)
    teacher = SyntheticTeacher()
    comparisons = [Comparison(0, i, episodes[2 * i], episodes[2 * i + 1],
                              teacher.preference(episodes[2 * i], episodes[2 * i + 1], rng), "synthetic", 0.0)
                   for i in range(300)]
    # The unbounded maximum-likelihood fit (normalisation none); with random play, closer is over-weighted.
    ensemble = RewardEnsemble([LinearRewardModel(seed=1, normalisation="none")])
    before = cosine(ensemble.coefficients, np.array(THETA_STAR))
    RewardTrainer(ensemble, RewardTraining(lr=3e-2, epochs=150, batch_size=32)).fit(comparisons, 0.9,
                                                                                    np.random.default_rng(0))
    after = cosine(ensemble.coefficients, np.array(THETA_STAR))
    assert after >= 0.9 > before


def small_cnn(seed):
    network = {"conv_layers": 1, "channels": 4, "fc_layers": 1, "fc_width": 8, "batch_norm": False}
    return CNNRewardModel(seed=seed, network=network)


@pytest.mark.parametrize("kind", ["linear", "cnn"])
def test_a_reset_ensemble_fits_as_a_new_ensemble_of_the_same_seeds(kind):
    make = (lambda i: LinearRewardModel(seed=i)) if kind == "linear" else small_cnn
    # Adam at 1e-2 for the linear members; the CNN's NAdam at 3e-5, weight decay 1e-4 (cnn_small's trainer)
    settings = (RewardTraining(lr=1e-2, epochs=5, batch_size=8) if kind == "linear" else
                RewardTraining(optimizer="nadam", lr=3e-5, weight_decay=1e-4, epochs=5, batch_size=8))
    rng = np.random.default_rng(0)
    episodes = random_episodes(80, seed=9, gaps=(1, 2))
    teacher = SyntheticTeacher()
    comparisons = [Comparison(0, i, episodes[2 * i], episodes[2 * i + 1],
                              teacher.preference(episodes[2 * i], episodes[2 * i + 1], rng), "synthetic", 0.0)
                   for i in range(40)]
    early, late = comparisons[:20], comparisons[20:]
    params = lambda t: torch.cat([p.detach().flatten() for p in t.ensemble.parameters()])
    continued = RewardTrainer(RewardEnsemble([make(i) for i in range(2)]), settings)
    continued.fit(early, 0.9, np.random.default_rng(1))
    reset = RewardTrainer(RewardEnsemble([make(i) for i in range(2)]), settings)
    reset.fit(early, 0.9, np.random.default_rng(1))
    reset.reset()
    new = RewardTrainer(RewardEnsemble([make(i) for i in range(2)]), settings)
    torch.testing.assert_close(params(reset), params(new), rtol=0, atol=0)
    for trainer in (continued, reset, new):
        trainer.fit(late, 0.9, np.random.default_rng(2))
    torch.testing.assert_close(params(reset), params(new), rtol=0, atol=0)  # the optimisers' state is new too
    assert not torch.allclose(params(continued), params(new))


@pytest.mark.parametrize("normalisation", ["report", "ball", "none"])
def test_linear_normalisations(normalisation):
    model = LinearRewardModel(seed=0, normalisation=normalisation)
    model.w.data *= 10
    model.after_step()
    w = model.coefficients
    if normalisation == "report":
        assert abs(w.mean()) < 1e-6 and np.linalg.norm(w) == pytest.approx(5.404, rel=1e-3)
    elif normalisation == "ball":
        assert np.linalg.norm(w) == pytest.approx(5.404, rel=1e-3)
    else:
        assert np.linalg.norm(w) > 6
    with pytest.raises(ValueError, match="allowed: report, ball, none"):
        LinearRewardModel(normalisation="unit")


def test_cnn_reward_is_bounded_and_reads_the_observation():
    model = CNNRewardModel(seed=0, network={"conv_layers": 1, "channels": 4, "fc_layers": 1, "fc_width": 8,
                                            "batch_norm": False})
    batch = EpisodeBatch.of(random_episodes(3), 0.9, with_observations=True)
    rewards = model(batch.features, batch.observations * 100)
    assert rewards.shape == batch.mask.shape and rewards.abs().max() <= 5.404 + 1e-5
    with pytest.raises(ValueError, match="reads the next observation"):
        model(batch.features, None)


def test_preference_log_is_durable_and_never_doubles_a_comparison(tmp_path):
    a, b = random_episodes(2)
    log = PreferenceLog(tmp_path / "p.jsonl")
    log.add([Comparison(0, 0, a, b, 1.0, "synthetic", 1.0), Comparison(0, 1, b, a, 0.0, "synthetic", 2.0)])
    log.add([Comparison(0, 1, b, a, 0.0, "synthetic", 3.0)])
    with (tmp_path / "p.jsonl").open("a") as f:
        f.write('{"round": 1, "ind')  # a kill mid-write
    again = PreferenceLog(tmp_path / "p.jsonl")
    assert len(again) == 2 and again.comparisons[1].first.directions == b.directions
    assert again.comparisons[0].label == 1.0 and again.has(0, 1) and not again.has(1, 0)


# ------------------------------------------------------------------ relabelling
def test_relabel_replaces_stored_rewards_with_the_current_models():
    agent = SACAgent(NUM_PLANES, 16, NetworkSpec(conv_layers=1, channels=4, fc_layers=1, fc_width=8, batch_norm=False),
                     SACConfig(batch_size=8, warmup=8, buffer_capacity=1000))
    env = BridgeEnv(batch_size=(4,), seed=0)
    agent.store(env.rollout(30, MaskedRandomPolicy(0), break_when_any_done=False).reshape(-1))
    storage = agent.buffer.storage._storage[: len(agent.buffer)]
    features = storage.get(("next", "features"))
    torch.testing.assert_close(storage.get(("next", "reward")).squeeze(-1), features @ torch.tensor(THETA_STAR))
    theta = torch.tensor([1.0, -2.0, 3.0, 0.5, 0.0, 1.0])
    agent.relabel(LinearFeatureReward(theta))
    relabelled = agent.buffer.storage._storage[: len(agent.buffer)].get(("next", "reward")).squeeze(-1)
    torch.testing.assert_close(relabelled, features @ theta)


def test_relabel_shows_a_reward_model_the_observation_as_it_was_including_friction():
    agent = SACAgent(NUM_PLANES, 16, NetworkSpec(conv_layers=1, channels=4, fc_layers=1, fc_width=8, batch_norm=False),
                     SACConfig(batch_size=8, warmup=8, buffer_capacity=1000))
    env = BridgeEnv(batch_size=(4,), settings=TaskSettings(friction_range=(0.5, 0.7)), seed=0)
    data = env.rollout(20, MaskedRandomPolicy(0), break_when_any_done=False).reshape(-1)
    agent.store(data)

    def friction_reward(features, next_observation):  # reads μ off the last plane
        return next_observation[..., NUM_PLANES - 1, 3, 3]

    agent.relabel(friction_reward)
    relabelled = agent.buffer.storage._storage[: len(agent.buffer)].get(("next", "reward")).squeeze(-1)
    torch.testing.assert_close(relabelled, data["next", "observation"][:, NUM_PLANES - 1, 3, 3])


# ------------------------------------------------------------------ the loop
def tiny_loop(run_dir, rounds=3, settings=GAPS_1_2, init="continue", **rlhf):
    """A loop of seconds; ``init``: ``reward_model.trainer.init``, ``rlhf``: the rest of RLHFConfig."""
    torch.manual_seed(0)
    agent = SACAgent(NUM_PLANES, 16, NetworkSpec(conv_layers=1, channels=4, fc_layers=1, fc_width=16, batch_norm=False),
                     SACConfig(batch_size=16, warmup=32, buffer_capacity=5000, updates_per_step=0.25))
    reward = RewardTrainer(RewardEnsemble([LinearRewardModel(seed=i) for i in range(2)]),
                           RewardTraining(lr=1e-2, epochs=10, batch_size=4, init=init))
    final = TrainConfig(total_frames=None, total_episodes=12, frames_per_batch=64, eval_every=0, eval_episodes=1,
                        checkpoint_every=10_000, stop_at_success=None)
    cfg = RLHFConfig(policy_episodes=12, final=final, eval_episodes=2, heldout_pairs=10, **rlhf)
    return RLHFLoop(agent, reward, RandomQuery(), SyntheticTeacher(), [4] * rounds,
                    lambda seed, reward: BridgeEnv(batch_size=(4,), settings=settings, reward=reward, seed=seed),
                    cfg, settings, run_dir=run_dir, seed=7)


def test_killed_mid_round_the_loop_resumes_loses_no_comparison_and_ends_like_an_uninterrupted_run(tmp_path):
    uninterrupted = tiny_loop(tmp_path / "a")
    uninterrupted.run()

    crashing = tiny_loop(tmp_path / "b")
    crashing.run_round(0)

    def killed(*args, **kwargs):  # the kill comes after round 1's labels were logged
        raise KeyboardInterrupt

    crashing.improve_policy = killed
    with pytest.raises(KeyboardInterrupt):
        crashing.run_round(1)
    assert {c.round for c in PreferenceLog(tmp_path / "b" / "preferences.jsonl").comparisons} == {0, 1}

    resumed = tiny_loop(tmp_path / "b")
    assert resumed.load_checkpoint() and resumed.state.next_round == 1
    resumed.run()
    a = PreferenceLog(tmp_path / "a" / "preferences.jsonl").comparisons
    b = PreferenceLog(tmp_path / "b" / "preferences.jsonl").comparisons
    assert [(c.round, c.index, c.label, c.first.directions) for c in a] == \
        [(c.round, c.index, c.label, c.first.directions) for c in b]
    np.testing.assert_allclose(resumed.ensemble.coefficients, uninterrupted.ensemble.coefficients, rtol=1e-5)
    assert resumed.state.frames == uninterrupted.state.frames


@pytest.mark.parametrize("reward_init", ["continue", "fresh"])
def test_with_reward_init_fresh_every_rounds_fit_starts_from_the_initial_reward(tmp_path, reward_init):
    loop = tiny_loop(tmp_path, rounds=3, init=reward_init)
    assert loop.ensemble is loop.reward.ensemble
    initial = loop.ensemble.coefficients.copy()
    starts, ends, fit = [], [], loop.reward.fit

    def recorded(*args, **kwargs):
        starts.append(loop.ensemble.coefficients.copy())
        loss = fit(*args, **kwargs)
        ends.append(loop.ensemble.coefficients.copy())
        return loss

    loop.reward.fit = recorded  # what fit_round fits with, after its reset
    loop.run()
    assert len(starts) == 3
    for k in range(3):
        expected = initial if reward_init == "fresh" or k == 0 else ends[k - 1]
        np.testing.assert_array_equal(starts[k], expected)
        assert not np.allclose(ends[k], starts[k])  # each fit moved the reward


@pytest.mark.parametrize("final_policy", ["continue", "fresh"])
def test_with_final_policy_fresh_the_final_training_starts_from_a_new_agent(tmp_path, final_policy):
    loop = tiny_loop(tmp_path, rounds=2, final_policy=final_policy)
    agent, at_entry, improve = loop.agent, {}, loop.improve_policy

    def recorded(episodes, seed, **kwargs):
        at_entry[kwargs.get("stage")] = (agent.num_updates, len(agent.buffer),
                                         [p.detach().clone() for p in agent.actor.parameters()])
        return improve(episodes, seed, **kwargs)

    loop.improve_policy = recorded
    loop.run()
    updates, stored, actor = at_entry[2]  # the final training's stage is the number of rounds
    if final_policy == "fresh":
        torch.manual_seed(round_seed(loop.seed, 2))
        new = SACAgent(NUM_PLANES, 16, agent.network, agent.cfg)
        assert updates == 0 and stored == 0
        assert all(torch.equal(p, q) for p, q in zip(actor, new.actor.parameters()))
        assert agent.num_updates > 0 and len(agent.buffer) > 0  # and it trained: the same object holds it
    else:  # the rounds' agent, as it was
        assert updates > 0 and stored > 0


def test_bad_reward_init_and_final_policy_name_the_key_and_the_allowed_values():
    with pytest.raises(ValueError, match=r"reward_model.trainer.init='restart': allowed are 'continue', 'fresh'"):
        RewardTraining(init="restart")
    with pytest.raises(ValueError, match=r"rlhf.final_policy='new': allowed are 'continue', 'fresh'"):
        RLHFConfig(final_policy="new")


def test_the_episodes_to_query_cover_every_training_layout_and_no_held_out_one(tmp_path):
    settings = TaskSettings(friction=0.4, gaps=(1, 2, 3, 4, 5), gap_position="random", heldout_fraction=0.25,
                            max_blocks=15)
    loop = tiny_loop(tmp_path, settings=settings)
    distribution = task_distribution(settings)
    for k in range(2):
        seen = {}
        for e in loop.generate(400, seed=round_seed(loop.seed, k)):
            seen.setdefault(e.gap, set()).add(e.right_support_x)
        # each gap's layouts come from the draw, not from the gap's own draw: every training layout appears
        assert {g: sorted(xs) for g, xs in seen.items()} == \
            {g: sorted(distribution.layouts(g, "train")) for g in settings.gaps}


def test_on_the_reports_task_the_episodes_to_query_are_those_of_bare_gaps(tmp_path):
    loop = tiny_loop(tmp_path)
    gaps = np.random.default_rng(11).choice(GAPS_1_2.gaps, size=30)
    bare = play_episodes(policy_logits(loop.agent.actor), gaps, greedy=False, seed=11, settings=GAPS_1_2)
    assert [(e.gap, e.directions) for e in loop.generate(30, seed=11)] == \
        [(s.gap, tuple(s.directions)) for s in bare]


def test_every_round_logs_its_wall_clock_per_stage(tmp_path, recorder):
    loop = tiny_loop(tmp_path, rounds=2)
    loop.tracker = recorder
    loop.run()
    stages = ("generate", "query", "label", "reward_fit", "relabel", "policy", "evaluation")
    rounds = [(step, m) for step, m in loop.tracker.logged if "time/round_s" in m]
    assert [step for step, _ in rounds] == [0, 1]
    for _, metrics in rounds:
        seconds = [metrics[f"time/{stage}_s"] for stage in stages]
        assert all(s > 0 for s in seconds)
        assert sum(seconds) <= metrics["time/round_s"] < sum(seconds) + 1.0  # the stages are the round
    final = [m for step, m in loop.tracker.logged if "time/final_policy_s" in m]
    assert len(final) == 1 and final[0]["time/final_policy_s"] > 0 and final[0]["final/queries"] == 8


def test_a_cnn_reward_model_is_seeded_without_reseeding_torch():
    network = {"conv_layers": 1, "channels": 4, "fc_layers": 1, "fc_width": 8, "batch_norm": False}
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    a = CNNRewardModel(seed=5, network=network, grid_size=5)
    assert torch.equal(torch.rand(3), expected)  # the caller's generator went on as if nothing happened
    b = CNNRewardModel(seed=5, network=network, grid_size=5)
    assert all(torch.equal(p, q) for p, q in zip(a.parameters(), b.parameters()))


def test_a_final_training_stuck_below_its_target_stops_on_its_plateau_and_says_so(tmp_path, recorder):
    loop = tiny_loop(tmp_path, rounds=1)
    loop.tracker = recorder
    loop.cfg = dataclasses.replace(loop.cfg, final=dataclasses.replace(
        loop.cfg.final, total_episodes=1500, eval_every=16, patience=48, stop_at_success=1.1))  # never reached
    loop.run()
    final = {k: v for _, metrics in recorder.logged for k, v in metrics.items() if k.startswith("final/")}
    assert final["final/plateaued"] == 1.0 and final["final/episodes"] < 12 + 1500  # the rounds', and far fewer
    probes = [(step, m["probe/success_mean"]) for step, m in recorder.logged if "probe/success_mean" in m]
    best = max(range(len(probes)), key=lambda i: (probes[i][1], -i))  # the first probe at the best mean
    assert all(value <= probes[best][1] for _, value in probes[best:])
    assert probes[-1][0] - probes[best][0] >= 48 > probes[-2][0] - probes[best][0]  # stopped at the first chance


def test_the_final_trainings_probe_plays_its_eval_episodes_a_gap(tmp_path, monkeypatch):
    import bridge.agents.training as training

    played = []

    def counting(logits_fn, settings, episodes_per_gap, **kwargs):
        played.append(episodes_per_gap)
        return evaluate_on(logits_fn, settings, episodes_per_gap, **kwargs)

    evaluate_on = training.evaluate
    monkeypatch.setattr(training, "evaluate", counting)
    loop = tiny_loop(tmp_path, rounds=1)
    loop.cfg = dataclasses.replace(loop.cfg, final=dataclasses.replace(
        loop.cfg.final, total_episodes=8, eval_every=16, eval_episodes=3, stop_at_success=1.1))  # every probe runs
    loop.run()
    assert played and set(played) == {3}
