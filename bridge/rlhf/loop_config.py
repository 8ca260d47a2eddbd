"""The RLHF loop's settings: what a round trains, the final training, and the seed of each round.

:class:`RLHFConfig` is the ``rlhf`` block with the final training's ``final_train`` (the keys of ``train``); the
reward's fit is :class:`bridge.rlhf.reward_training.RewardTraining`'s and the queries per round the schedule's
(:func:`bridge.rlhf.schedule.query_schedule`).
"""

from __future__ import annotations

import dataclasses
import math

from bridge.agents.training import TrainConfig

# What the final training's policy starts from (RLHFConfig.final_policy).
STARTS = ("continue", "fresh")


def round_seed(seed: int, round: int) -> int:
    """The seed of everything random in round ``round`` of the run seeded ``seed`` (distinct across both)."""
    return seed * 1_000_003 + round


@dataclasses.dataclass(frozen=True)
class RLHFConfig:
    """The loop's schedule (defaults: the report's annex A.2, Table 6); the reward's fit is
    :class:`bridge.rlhf.reward_training.RewardTraining`'s.

    Attributes:
        policy_episodes: SAC episodes per round (the report: 1000).
        relabel: keep the replay buffer and relabel it with the current reward after each fit; ``False``
            restores the original's empty buffer every round.
        final: the final training after the last round, SAC on the final reward: a forward-RL schedule
            (``final_train``, the keys of ``train``). By default up to 20 000 episodes, probed greedily every
            10 000 transitions with one episode a gap on training tasks (the report's task is one deterministic
            episode a gap; on random layouts one episode sees one layout a gap, and the probe can pass while
            others fail), stopped at 0.95 on every gap.
        final_policy: the policy that final training starts from: ``"continue"``, the rounds' (the report's), or
            ``"fresh"``, a new agent with an empty replay buffer, which learns from the final reward alone.
        checkpoint_every: transitions between checkpoints inside a round's policy improvement.
        eval_episodes: sampled episodes per gap in each round's evaluation.
        heldout_pairs: random-play pairs labelled by θ* on which preference accuracy is measured.
        gamma: discount of returns in preferences (the agent's γ).
        judge: judge every round's reward exactly on the family's tasks (``reward_exact/*``,
            :class:`bridge.rlhf.judge.ExactJudge`; a measurement only). judge_tasks: at most this many tasks of
            each part, a fixed sample (``None``: every task).
        exploration_bonus: RUNE's β_0 (Liang et al. 2022, :mod:`bridge.rlhf.exploration`): the policy is trained
            on the members' mean reward plus β_t times their standard deviation, ``β_t = β_0 (1 − ρ)^t`` after
            ``t`` policy transitions (the rounds' and the final training's). 0, the default, is off: the loop is
            the report's, bit for bit. Needs an ensemble of two or more members. The paper's β_0: 0.05.
        exploration_decay: ρ, per policy transition. The paper searched {1e-3, 1e-4, 1e-5} (its released code's
            default is 1e-5, for runs of a million transitions); the default 1e-4 halves β every ln 2 / ρ ≈ 6 900
            transitions, within a few rounds of this project's shorter runs.
    """

    policy_episodes: int = 1000
    relabel: bool = True
    final: TrainConfig = TrainConfig(total_frames=None, total_episodes=20_000, eval_every=10_000, eval_episodes=1,
                                     checkpoint_every=10_000)
    final_policy: str = "continue"
    checkpoint_every: int = 10_000
    eval_episodes: int = 20
    heldout_pairs: int = 200
    gamma: float = 0.9
    judge: bool = True
    judge_tasks: int | None = None
    exploration_bonus: float = 0.0
    exploration_decay: float = 1e-4

    def __post_init__(self):
        if self.final_policy not in STARTS:
            raise ValueError(f"rlhf.final_policy={self.final_policy!r}: allowed are {', '.join(map(repr, STARTS))}")
        if not (isinstance(self.exploration_bonus, (int, float)) and 0 <= self.exploration_bonus < math.inf):
            raise ValueError(f"rlhf.exploration_bonus={self.exploration_bonus}: allowed: a number ≥ 0 (0: off)")
        if not (isinstance(self.exploration_decay, (int, float)) and 0 <= self.exploration_decay <= 1):
            raise ValueError(f"rlhf.exploration_decay={self.exploration_decay}: allowed: a number in [0, 1]")


def policy_schedule(episodes: int, checkpoint_every: int) -> TrainConfig:
    """A round's policy improvement: ``episodes`` SAC episodes (no transition budget), 64 transitions a batch,
    no probe."""
    return TrainConfig(total_frames=None, total_episodes=episodes, frames_per_batch=64, eval_every=0,
                       eval_episodes=1, checkpoint_every=checkpoint_every, stop_at_success=None)
