"""A round that the schedule gives no query: every query strategy asks nothing, and the loop goes on."""

import math

import numpy as np
import pytest
import torch

from bridge.agents.networks import NetworkSpec
from bridge.agents.sac import SACAgent, SACConfig
from bridge.agents.training import TrainConfig
from bridge.envs import BridgeEnv
from bridge.rlhf.teachers import SyntheticTeacher
from bridge.rlhf.loop import RLHFConfig, RLHFLoop
from bridge.rlhf.queries import DisagreementQuery, EntropyQuery, InfoGainQuery, OutcomeQuery, RandomQuery
from bridge.rlhf.reward_models import LinearRewardModel, RewardEnsemble
from bridge.rlhf.reward_training import RewardTrainer, RewardTraining
from bridge.rlhf.schedule import query_schedule
from bridge.sim import BridgeSim, StabilityCache, TaskSettings, play_random_episode
from bridge.sim.episode import Episode
from bridge.sim.observation import NUM_PLANES

CACHE = StabilityCache()
GAPS_1_2 = TaskSettings(gaps=(1, 2))
STRATEGIES = {
    "random": lambda: RandomQuery(),
    "outcomes": lambda: OutcomeQuery(),
    "entropy": lambda: EntropyQuery(),
    "info_gain": lambda: InfoGainQuery(),
    "disagreement": lambda: DisagreementQuery(),
}
# The loop's schedule: 4 SAC episodes a round and in the final training (no probe, no stop).
FINAL = TrainConfig(total_frames=None, total_episodes=4, frames_per_batch=64, eval_every=0, eval_episodes=1,
                    checkpoint_every=10_000, stop_at_success=None)


def random_episodes(n, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        sim = BridgeSim(gap=int(rng.choice((1, 2, 3))), cache=CACHE)
        play_random_episode(sim, rng)
        out.append(Episode.from_sim(sim))
    return out


def ensemble():
    return RewardEnsemble([LinearRewardModel(seed=i) for i in range(2)])


def trainer():
    """Two linear members fitted by Adam at 1e-4, 10 epochs of batches of 4."""
    return RewardTrainer(ensemble(), RewardTraining(lr=1e-4, epochs=10, batch_size=4))


def test_the_schedule_of_the_failing_run_gives_its_round_0_no_query():
    assert query_schedule(8, 2) == [0, 8]  # ⌊0.1 · 8⌋ = 0


@pytest.mark.parametrize("name", list(STRATEGIES))
def test_a_strategy_asked_for_no_query_needs_no_episode_and_selects_no_pair(name):
    strategy = STRATEGIES[name]()
    assert strategy.episodes_needed(0) == 0
    pairs = strategy.select([], 0, ensemble(), 0.9, np.random.default_rng(0))
    assert pairs == []
    assert all(not math.isnan(v) for v in strategy.statistics.values())


@pytest.mark.parametrize("name", list(STRATEGIES))
def test_a_strategy_asked_for_no_query_among_episodes_selects_no_pair(name):
    strategy = STRATEGIES[name]()
    episodes = random_episodes(8)
    assert strategy.select(episodes, 0, ensemble(), 0.9, np.random.default_rng(0)) == []
    assert all(not math.isnan(v) for v in strategy.statistics.values())
    # the same strategy, asked for two, still gives two disjoint pairs of those episodes
    pairs = strategy.select(episodes, 2, ensemble(), 0.9, np.random.default_rng(0))
    assert len(pairs) == 2 and len({i for pair in pairs for i in pair}) == 4


def test_the_loop_runs_a_round_with_no_query_and_goes_on(tmp_path, recorder):
    torch.manual_seed(0)
    agent = SACAgent(NUM_PLANES, 16, NetworkSpec(conv_layers=1, channels=4, fc_layers=1, fc_width=16, batch_norm=False),
                     SACConfig(batch_size=16, warmup=32, buffer_capacity=5000, updates_per_step=0.25))
    cfg = RLHFConfig(policy_episodes=4, final=FINAL, eval_episodes=1, heldout_pairs=4)
    loop = RLHFLoop(agent, trainer(), DisagreementQuery(), SyntheticTeacher(), [0, 3],
                    lambda seed, reward: BridgeEnv(batch_size=(4,), settings=GAPS_1_2, reward=reward, seed=seed),
                    cfg, GAPS_1_2, run_dir=tmp_path, tracker=recorder, seed=7)
    loop.run()
    rounds = {step: m for step, m in recorder.logged if "queries/round" in m}
    assert sorted(rounds) == [0, 1]
    assert (rounds[0]["queries/round"], rounds[0]["queries/total"]) == (0, 0)
    assert (rounds[1]["queries/round"], rounds[1]["queries/total"]) == (3, 3)
    assert loop.state.finished and loop.state.next_round == 2
    assert {c.round for c in loop.preferences.comparisons} == {1}
    final = [m for _, m in recorder.logged if "final/queries" in m]
    assert len(final) == 1 and final[0]["final/queries"] == 3


def test_a_task_whose_random_play_theta_never_orders_strictly_is_refused_not_looped_on(tmp_path, recorder, monkeypatch):
    monkeypatch.setattr(SyntheticTeacher, "preference", lambda self, a, b, rng: 0.5)  # every pair a tie
    agent = SACAgent(NUM_PLANES, 16, NetworkSpec(conv_layers=1, channels=4, fc_layers=1, fc_width=16, batch_norm=False),
                     SACConfig(batch_size=16, warmup=32, buffer_capacity=5000, updates_per_step=0.25))
    cfg = RLHFConfig(policy_episodes=4, final=FINAL, eval_episodes=1, heldout_pairs=2)
    with pytest.raises(ValueError, match=r"^rlhf\.heldout_pairs=2: random play on this task gave 0 pairs .* in 200 "):
        RLHFLoop(agent, trainer(), DisagreementQuery(), SyntheticTeacher(), [0, 3],
                 lambda seed, reward: BridgeEnv(batch_size=(4,), settings=GAPS_1_2, reward=reward, seed=seed),
                 cfg, GAPS_1_2, run_dir=tmp_path, tracker=recorder, seed=7)
