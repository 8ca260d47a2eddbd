"""BridgeEnv: specs, masks, seeding, rewards, partial resets, and the collector."""

import numpy as np
import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs.utils import check_env_specs

from bridge.envs import (
    THETA_STAR,
    BridgeEnv,
    LinearFeatureReward,
    MaskedRandomPolicy,
    ModularReward,
    make_reward,
    masked_random_policy,
)
from bridge.sim import TaskSettings
from bridge.sim.observation import NUM_PLANES

THETA = torch.tensor(THETA_STAR)


def assert_valid_actions(data):
    """Every action taken was allowed by the action_mask of the same step."""
    taken = data["action_mask"].gather(-1, data["action"].unsqueeze(-1)).squeeze(-1)
    assert taken.all(), "a masked direction was taken"


@pytest.mark.parametrize("batch_size", [(), (4,)])
def test_check_env_specs(batch_size):
    env = BridgeEnv(batch_size=batch_size, seed=0)
    check_env_specs(env, seed=0, break_when_any_done="both")


def test_spec_keys_and_shapes():
    env = BridgeEnv(batch_size=(3,), seed=0)
    td = env.reset()
    assert td["observation"].shape == (3, NUM_PLANES, 16, 16) and td["observation"].dtype == torch.float32
    assert td["action_mask"].shape == (3, 6) and td["action_mask"].dtype == torch.bool
    assert td["features"].shape == (3, 6) and (td["features"] == 0).all()
    assert td["gap"].shape == (3,) and td["gap"].dtype == torch.int64
    assert env.action_spec.dtype == torch.int64 and env.action_spec.space.n == 6
    assert env.reward_spec.shape == (3, 1) and env.reward_spec.dtype == torch.float32
    assert set(env.done_keys) == {"done", "terminated", "truncated"}
    # Only "above" is possible for the first block.
    assert (td["action_mask"] == torch.tensor([False, True, False, False, False, False])).all()


def test_rollout_never_takes_a_masked_action():
    torch.manual_seed(0)
    env = BridgeEnv(batch_size=(8,), seed=0)
    data = env.rollout(50, break_when_any_done=False)
    assert data.shape == (8, 50)
    assert_valid_actions(data)
    assert data["next", "done"].any()
    assert not data["next", "truncated"].any()
    np.testing.assert_array_equal(data["next", "done"], data["next", "terminated"])
    # The reward is θ*·φ of the same transition.
    torch.testing.assert_close(data["next", "reward"].squeeze(-1), data["next", "features"] @ THETA)


def test_rand_action_follows_the_mask():
    torch.manual_seed(1)
    env = BridgeEnv(batch_size=(5,), seed=1)
    env.reset()
    for _ in range(20):
        assert (env.rand_action()["action"] == 1).all()  # the first block can only go above
    td = env.step(env.rand_action(env.reset()))
    mask = td["next", "action_mask"]
    for _ in range(20):
        action = env.rand_action()["action"]
        assert mask.gather(-1, action.unsqueeze(-1)).all()


def rollout_of(seed, batch_size=(4,), steps=40):
    torch.manual_seed(seed)
    env = BridgeEnv(batch_size=batch_size, seed=seed)
    return env.rollout(steps, break_when_any_done=False)


def test_equal_seeds_equal_rollouts():
    a, b = rollout_of(3), rollout_of(3)
    assert (a == b).all()


def test_different_seeds_different_gaps():
    a, b = rollout_of(3), rollout_of(4)
    assert not torch.equal(a["gap"], b["gap"])


def test_set_seed_restarts_the_gap_sequence():
    env = BridgeEnv(batch_size=(16,), seed=0)
    env.set_seed(7)
    first = env.reset()["gap"]
    env.set_seed(7)
    assert torch.equal(env.reset()["gap"], first)
    assert set(first.tolist()) <= set(range(1, 8)) and len(set(first.tolist())) > 1


def test_gaps_are_drawn_from_the_given_set():
    env = BridgeEnv(batch_size=(32,), settings=TaskSettings(gaps=(2, 5)), seed=0)
    gaps = env.reset()["gap"]
    assert set(gaps.tolist()) == {2, 5}
    assert [sim.gap for sim in env.sims] == gaps.tolist()


def step(env, td, d):
    td = td.set("action", torch.tensor(d))
    out = env.step(td)
    return out["next"], out


def test_hand_checked_episode_reward():
    env = BridgeEnv(settings=TaskSettings(gaps=(1,)), seed=0)
    td = env.reset()
    assert td["gap"] == 1
    rewards, features = [], []
    for d in (1, 2, 3):
        td, _ = step(env, td, d)
        rewards.append(td["reward"].item())
        features.append(td["features"])
    assert td["done"].item() and td["terminated"].item() and not td["truncated"].item()
    torch.testing.assert_close(features[-1], torch.tensor([1.0, 1, 1, 0, 2, 1]))
    assert rewards[-1] == pytest.approx(0.05 * 2 - 0.2 + 0.4 + 5) == pytest.approx(5.3)
    for r, phi in zip(rewards, features):
        assert r == pytest.approx(float(phi @ THETA))
    assert td["action_mask"].all()  # terminal: all True, so masked distributions stay finite


def test_modular_reward():
    env = BridgeEnv(settings=TaskSettings(gaps=(1,)), seed=0, reward="modular")
    td = env.reset()
    for d in (1, 2, 3):
        td, _ = step(env, td, d)
    assert td["reward"].item() == pytest.approx(-0.2 + 5 + 0.4 + 0.05 * 2)
    modular = ModularReward()
    failure = torch.tensor([[1.0, 0, 0, 1, 0, 0], [1.0, -1, 0, 0, 3, 1], [1.0, 0, 0, 0, 1, 1]])
    torch.testing.assert_close(modular(failure, None), torch.tensor([-2.0, -0.2 + 0.15, -0.2 + 0.05]))
    linear = LinearFeatureReward()
    torch.testing.assert_close(linear(failure), failure @ THETA)


def test_custom_reward_sees_the_next_observation():
    robot_plane = lambda features, obs: obs[..., 14, 0, 0] * 10.0  # noqa: E731
    env = BridgeEnv(batch_size=(2,), seed=0, reward=robot_plane)
    data = env.rollout(3)
    torch.testing.assert_close(data["next", "reward"].squeeze(-1), data["next", "observation"][..., 14, 0, 0] * 10)


def test_masked_action_raises_and_changes_nothing():
    env = BridgeEnv(batch_size=(2,), seed=0)
    td = env.reset()
    td.set("action", torch.tensor([1, 0]))
    with pytest.raises(ValueError, match="sub-environment 1: direction 0 is masked; valid: \\[1\\]"):
        env.step(td)
    assert all(sim.num_blocks == 0 for sim in env.sims)


def test_stepping_an_ended_episode_raises():
    env = BridgeEnv(settings=TaskSettings(gaps=(1,)), seed=0)
    td = env.reset()
    for d in (1, 2, 3):
        td, _ = step(env, td, d)
    with pytest.raises(ValueError, match="episode has ended; reset it first"):
        step(env, td, 0)


def test_partial_reset_keeps_the_other_episodes():
    env = BridgeEnv(batch_size=(3,), seed=0)
    td = env.reset()
    td, _ = step(env, td, [1, 1, 1])
    sims_before = env.sims
    flags = torch.tensor([[False], [True], [False]])
    # torchrl fills the non-reset entries of the result from the input tensordict: pass the whole state.
    td = env.reset(td.clone().set("_reset", flags))
    assert [sim.num_blocks for sim in env.sims] == [1, 0, 1]
    assert env.sims[0] is sims_before[0] and env.sims[1] is not sims_before[1]
    assert (td["features"][1] == 0).all() and (td["features"][0] != 0).any()
    assert not td["observation"][1, 6:8].any() and td["observation"][0, 6:8].sum() == 6
    assert td["action_mask"][1].tolist() == [False, True, False, False, False, False]


@pytest.mark.parametrize("policy", [MaskedRandomPolicy(seed=0), masked_random_policy])
def test_collector_with_partial_resets(policy):
    torch.manual_seed(0)
    env = BridgeEnv(batch_size=(4,), seed=0)
    collector = Collector(env, policy, frames_per_batch=100, total_frames=300, auto_register_policy_transforms=False)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 3
    for data in batches:
        assert data.shape == (4, 25)
        assert_valid_actions(data)
        done = data["next", "done"].squeeze(-1)
        assert done.any()
        b, t = done[:, :-1].nonzero(as_tuple=True)
        fresh = data[b, t + 1]  # the step after a terminal one starts a new episode
        assert (fresh["features"] == 0).all()
        assert not fresh["observation"][:, 6:8].any()  # no block placed yet
        assert (fresh["action_mask"] == torch.tensor([False, True, False, False, False, False])).all()
        ongoing = data[~data["next", "done"].squeeze(-1)]
        # Within an episode, the next step starts from the previous next state.
        same = data[:, 1:][~done[:, :-1]]
        prev = data[:, :-1][~done[:, :-1]]
        assert torch.equal(same["observation"], prev["next", "observation"])
        assert torch.equal(same["gap"], prev["next", "gap"])
        assert ongoing.numel() > 0


def test_gap_position_random():
    torch.manual_seed(0)
    env = BridgeEnv(batch_size=(4,), settings=TaskSettings(gap_position="random"), seed=0)
    data = env.rollout(20, break_when_any_done=False)
    assert_valid_actions(data)
    assert len({sim.right_support_x for sim in env.sims}) > 1  # deterministic for this seed


def test_shared_stability_cache():
    env = BridgeEnv(batch_size=(4,), seed=0)
    env.rollout(10, break_when_any_done=False)
    assert all(sim.cache is env.cache for sim in env.sims)
    assert len(env.cache) > 0


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"settings": {"friction": 0.5}}, "settings must be a TaskSettings, got dict"),
        ({"reward": 3}, "reward must be a callable"),
        ({"reward": "quadratic"}, "allowed: linear, modular"),
        ({"batch_size": (0,)}, "batch_size"),
    ],
)
def test_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        BridgeEnv(**kwargs)


def test_make_reward():
    assert isinstance(make_reward("linear"), LinearFeatureReward)
    assert isinstance(make_reward("modular"), ModularReward)
    with pytest.raises(ValueError, match="unknown reward 'x'; allowed: linear, modular"):
        make_reward("x")
    with pytest.raises(ValueError, match="theta must have 6"):
        LinearFeatureReward([1.0, 2.0])
