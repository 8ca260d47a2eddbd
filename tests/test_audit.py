"""The reward audit: a learned reward's returns of the policy's construction and of the search's bridge."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bridge.agents.evaluate import policy_logits
from bridge.agents.networks import NetworkSpec
from bridge.agents.sac import SACAgent, SACConfig
from bridge.rlhf.audit import audit_reward, format_audit, labelled_layouts
from bridge.rlhf.preferences import Comparison
from bridge.rlhf.reward_models import LinearRewardModel, RewardEnsemble
from bridge.sim import THETA_STAR, BridgeSim, TaskSettings, play_random_episode
from bridge.sim.distribution import task_distribution
from bridge.sim.episode import Episode
from bridge.sim.observation import NUM_PLANES
from bridge.sim.search import solve_layout

SETTINGS = TaskSettings(gaps=(1, 2, 3), gap_position="random", heldout_fraction=0.25)


def linear(w) -> RewardEnsemble:
    model = LinearRewardModel(normalisation="none")
    with torch.no_grad():
        model.w.copy_(torch.as_tensor(w, dtype=torch.float32))
    return RewardEnsemble([model])


@pytest.fixture(scope="module")
def policy():
    torch.manual_seed(0)  # an untrained policy: it bridges some layouts and fails others
    agent = SACAgent(NUM_PLANES, SETTINGS.grid_size + 1, NetworkSpec(conv_layers=1, channels=4, fc_layers=1, fc_width=8),
                     SACConfig())
    return policy_logits(agent.actor)


def test_under_theta_star_the_learned_returns_are_theta_star_s_on_every_bridgeable_layout(policy):
    rows = audit_reward(policy, linear(THETA_STAR), SETTINGS, gamma=0.9)
    assert {r.part for r in rows} == {"train", "heldout"} and {r.gap for r in rows} == {1, 2, 3}
    for r in rows:
        assert r.policy_learned == pytest.approx(r.policy_theta, abs=1e-4)
        assert r.fewest_learned == pytest.approx(r.fewest_theta, abs=1e-4)
        assert r.fewest_blocks == (3 if r.gap <= 2 else 5)  # the search's fewest at μ 0.7 on gaps 1–3
    assert any(not r.policy_success for r in rows), "the untrained policy should fail somewhere"
    assert "the policy failed" in format_audit(rows)


def test_a_reward_turned_upside_down_prefers_what_theta_star_ranks_lower(policy):
    rows = audit_reward(policy, linear(-np.asarray(THETA_STAR)), SETTINGS, gamma=0.9, parts=["train"])
    assert {r.part for r in rows} == {"train"}
    different = [r for r in rows if not r.same]
    assert different
    for r in different:
        assert r.reward_prefers_policy == (r.policy_theta <= r.fewest_theta + 1e-6)
    failed = [r for r in rows if not r.policy_success]
    assert all(r.reward_prefers_policy for r in failed if r.policy_theta < r.fewest_theta)


def test_an_unknown_part_is_refused_with_the_allowed_ones(policy):
    with pytest.raises(ValueError, match="allowed: train, heldout"):
        audit_reward(policy, linear(THETA_STAR), SETTINGS, gamma=0.9, parts=["test"])


def test_sampled_failures_are_ranked_against_the_bridge_by_the_learned_reward(policy):
    upright = audit_reward(policy, linear(THETA_STAR), SETTINGS, gamma=0.9, parts=["train"], sampled=2, seed=3)
    flipped = audit_reward(policy, linear(-np.asarray(THETA_STAR)), SETTINGS, gamma=0.9, parts=["train"], sampled=2,
                           seed=3)
    assert sum(r.sampled_failed for r in upright) > 0
    for a, b in zip(upright, flipped):  # the same sampled episodes: each failure is above the bridge under one
        assert a.sampled_failed == b.sampled_failed <= 2
        assert a.sampled_ranked_above + b.sampled_ranked_above >= a.sampled_failed
    assert sum(r.sampled_ranked_above for r in upright) < sum(r.sampled_ranked_above for r in flipped)
    text = format_audit(upright)
    assert "sampled episodes:" in text and "sampled bridged" in text.splitlines()[0]
    for r, line in zip(upright, text.splitlines()[1:]):  # each layout's line says how many of its 2 bridged
        assert r.sampled == 2 and f" {2 - r.sampled_failed} of 2 " in line
    unsampled = audit_reward(policy, linear(THETA_STAR), SETTINGS, 0.9, parts=["train"])
    assert "sampled bridged" not in format_audit(unsampled)
    assert all(r.sampled_failed == 0 for r in unsampled)


def test_each_layout_shows_how_many_labelled_episodes_were_played_on_it(policy):
    distribution = task_distribution(SETTINGS)
    x1, x3 = distribution.layouts(1, "train")[0], distribution.layouts(3, "train")[-1]

    def episode(gap, x):
        sim = BridgeSim(gap, SETTINGS, right_support_x=x)
        play_random_episode(sim, np.random.default_rng(gap + x))
        return Episode.from_sim(sim)

    comparisons = [Comparison(0, i, episode(1, x1), episode(g, x), 1.0, "test", 0.0)
                   for i, (g, x) in enumerate([(1, x1), (3, x3), (3, x3)])]
    bridge = Episode.from_sim(solve_layout(3, SETTINGS, x3, theta=None).replay())
    comparisons.append(Comparison(0, 3, bridge, episode(3, x3), 1.0, "test", 0.0))
    randoms_bridged = sum(e.success for c in comparisons[:3] for e in (c.first, c.second))
    labelled = labelled_layouts(comparisons)
    bridges = labelled_layouts(comparisons, bridged=True)
    assert labelled == {(1, x1): 4, (3, x3): 4} and bridges[(3, x3)] >= 1 and sum(bridges.values()) == randoms_bridged + 1
    rows = audit_reward(policy, linear(THETA_STAR), SETTINGS, gamma=0.9, labelled=labelled, labelled_bridges=bridges)
    assert {(r.gap, r.right_support_x): r.labelled for r in rows if r.labelled} == {(1, x1): 4, (3, x3): 4}
    assert all(r.labelled == 0 for r in rows if (r.gap, r.right_support_x) not in labelled)
    train = [r for r in rows if r.part == "train"]
    unlabelled_failures = sum(not r.policy_success and r.labelled == 0 for r in rows)
    text = format_audit(rows)
    assert f"labels: episodes on 2 of the {len(train)} training layouts; {unlabelled_failures} of the " in text
    assert (f"labels: episodes that bridged, of the labelled ones, per gap: gap 1 {bridges[(1, x1)]} of 4, gap 2 0 of 0, "
            f"gap 3 {bridges[(3, x3)]} of 4") in text  # a gap no label showed a bridge of is one the teacher never saw built
    without = audit_reward(policy, linear(THETA_STAR), SETTINGS, gamma=0.9, labelled=labelled)
    assert "bridged, of the labelled" not in format_audit(without) and "labels: episodes on 2 " in format_audit(without)
    assert "labels:" not in format_audit(audit_reward(policy, linear(THETA_STAR), SETTINGS, gamma=0.9))


@pytest.mark.slow
def test_a_new_policy_learns_from_the_audited_reward_alone_on_the_final_trainings_schedule(compose):
    import importlib.util
    from pathlib import Path

    from bridge.agents.evaluate import evaluate

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("audit_reward", root / "launch" / "audit_reward.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    train_new_policy = script.train_new_policy

    cfg = compose("rlhf", "envs=4", "sim.gaps=[1,2]", "final_train.total_episodes=400", "final_train.eval_every=640",
                  "final_train.eval_episodes=1", "final_train.stop_at_success=1.0", "agent.sac.warmup=256",
                  "agent.sac.updates_per_step=0.5")
    settings = TaskSettings(gaps=(1, 2))
    torch.manual_seed(0)
    untrained = SACAgent(NUM_PLANES, settings.grid_size + 1, NetworkSpec(**cfg.agent.network), SACConfig(**cfg.agent.sac))
    probes = []
    agent, progress = train_new_policy(cfg, linear(THETA_STAR), seed=3, report=probes.append)
    assert agent.num_updates > 0 and progress.episodes <= 400 and probes  # it trained, on the final schedule, probing
    before, after = (evaluate(policy_logits(a.actor), settings, 1, greedy=True, seed=0, gamma=0.9)
                     for a in (untrained, agent))
    assert [after[g].success_rate for g in (1, 2)] == [1.0, 1.0]  # θ* taught it both gaps
    assert min(before[g].success_rate for g in (1, 2)) < 1.0
