"""The reward-only mode: reward learning from a recorded pool of episodes, with no policy, judged exactly.

What a query strategy, a reward model or a teacher is worth, with no SAC run's noise in the figure
(docs/algorithm.md#the-reward-only-mode). The queries are drawn from a fixed pool of episodes (:mod:`bridge.rlhf.pool`);
every ``labels_per_fit`` labels the reward models are fitted on every label so far, and at each of the ``budgets``
the fitted reward is judged exactly (:class:`bridge.rlhf.judge.ExactJudge`), so one run is every budget of one
seed: ``reward_exact/*`` logged at the step of its number of labels.

An increment ``k`` draws its candidates from the pool, pairs them (the query strategy, on the ensemble fitted so
far), labels them, fits, and is checkpointed; a killed run resumes at the increment it was in and ends as an
uninterrupted run would. The judge reads θ* and the search's trees after an increment's work, to measure only.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch

from bridge.agents.training import NullTracker, Progress, Tracker, TrainingStopped
from bridge.rlhf.judge import ExactJudge, judge_metrics
from bridge.rlhf.loop_config import round_seed
from bridge.rlhf.preferences import PreferenceLog
from bridge.rlhf.queries import QueryStrategy
from bridge.rlhf.reward_training import RewardTrainer
from bridge.rlhf.teachers import FeedbackSource
from bridge.sim import TaskSettings
from bridge.sim.distribution import HELDOUT, TRAIN
from bridge.sim.episode import Episode

log = logging.getLogger(__name__)

CHECKPOINT = "reward_only.pt"


@dataclasses.dataclass(frozen=True)
class RewardOnlyConfig:
    """The ``reward_only`` block.

    Attributes:
        budgets: the numbers of labels at which the reward is judged, increasing (the last ends the run).
        labels_per_fit: queries asked between two fits (an active strategy chooses them on the last fit); a
            budget is always reached exactly.
        gamma: discount of returns in preferences and in the judge (the agent's γ).
        judge_tasks: judge at most this many tasks of each part, a fixed sample (``None``: every task).
        judge_parts: the parts judged, ``"train"`` and/or ``"heldout"`` (``None``: both where the family holds
            something out, else the training part); a CNN reward is judged on the planes of every distinct step,
            so a study of the held-out part judges that alone.
    """

    budgets: tuple[int, ...] = (10, 25, 50, 100, 200, 400)
    labels_per_fit: int = 10
    gamma: float = 0.9
    judge_tasks: int | None = None
    judge_parts: tuple[str, ...] | None = None

    def __post_init__(self):
        object.__setattr__(self, "budgets", tuple(int(b) for b in self.budgets))
        if not self.budgets or any(b <= a for a, b in zip((0,) + self.budgets, self.budgets)):
            raise ValueError(f"reward_only.budgets={list(self.budgets)}: allowed: increasing numbers of labels > 0")
        if self.labels_per_fit < 1:
            raise ValueError(f"reward_only.labels_per_fit={self.labels_per_fit}: allowed: ≥ 1")
        if self.judge_parts is not None:
            object.__setattr__(self, "judge_parts", tuple(self.judge_parts))
            if not self.judge_parts or not set(self.judge_parts) <= {TRAIN, HELDOUT}:
                raise ValueError(f"reward_only.judge_parts={list(self.judge_parts)}: allowed: train and/or heldout, "
                                 f"or null (both where the task holds something out)")

    def increments(self) -> list[int]:
        """The queries of every increment: ``labels_per_fit`` at a time, cut at every budget."""
        out, done = [], 0
        for budget in self.budgets:
            while done < budget:
                out.append(min(self.labels_per_fit, budget - done))
                done += out[-1]
        return out


class RewardOnlyRun:
    """Reward learning from ``pool`` with ``query``, ``feedback`` and ``reward``, judged at every budget.

    Args:
        pool: the recorded episodes (training tasks only). run_dir: the preference log and the checkpoint.
        judge: the exact judge of the family's tasks (a measurement only). should_stop: asked between
            increments; True checkpoints and raises :class:`TrainingStopped`. on_increment: called with the
            increment and its metrics once it is checkpointed (a progress bar).
    """

    def __init__(self, pool: Sequence[Episode], query: QueryStrategy, feedback: FeedbackSource,
                 reward: RewardTrainer, cfg: RewardOnlyConfig, settings: TaskSettings, run_dir: Path,
                 judge: ExactJudge | None = None, tracker: Tracker | None = None, seed: int = 0,
                 should_stop: Callable[[], bool] | None = None,
                 on_increment: Callable[[int, dict[str, float]], None] | None = None):
        self.pool, self.query, self.feedback, self.reward = list(pool), query, feedback, reward
        self.ensemble = reward.ensemble
        self.cfg, self.settings, self.run_dir, self.seed = cfg, settings, Path(run_dir), seed
        self.judge = judge if judge is not None else ExactJudge(settings, cfg.gamma, cfg.judge_tasks,
                                                                seed=settings.split_seed, parts=cfg.judge_parts)
        self.tracker = tracker or NullTracker()
        self.should_stop = should_stop or (lambda: False)
        self.on_increment = on_increment
        self.preferences = PreferenceLog(self.run_dir / "preferences.jsonl")
        self.counts = cfg.increments()
        self.next_increment = 0
        self.judgements: dict[int, dict[str, float]] = {}  # labels → the judge's metrics at that budget

    @property
    def labels_used(self) -> int:
        return len(self.preferences)

    def run(self) -> None:
        """Every remaining increment; the judge at every budget reached.

        Raises:
            TrainingStopped: ``should_stop`` returned True between increments (the last one is checkpointed).
        """
        while self.next_increment < len(self.counts):
            if self.should_stop():
                raise TrainingStopped(Progress(episodes=self.next_increment))
            self.run_increment(self.next_increment)
        last = self.judgements.get(self.cfg.budgets[-1], {})
        self.tracker.log_metrics({**{f"final/{k}": v for k, v in last.items()}, "labels/used": self.labels_used},
                                 step=self.labels_used)
        self.tracker.flush()

    def run_increment(self, k: int) -> dict[str, float]:
        """Increment ``k``: draw candidates from the pool, pair, label, fit; the judge when a budget is reached."""
        seconds: dict[str, float] = {}

        @contextlib.contextmanager
        def timed(stage: str):
            start = time.perf_counter()
            yield
            seconds[stage] = time.perf_counter() - start

        rng = np.random.default_rng([self.seed, k])
        torch.manual_seed(round_seed(self.seed, k))
        n = self.counts[k]
        with timed("query"):
            drawn = rng.choice(len(self.pool), size=min(self.query.episodes_needed(n), len(self.pool)), replace=False)
            candidates = [self.pool[int(i)] for i in drawn]
            pairs = self.query.select(candidates, n, self.ensemble, self.cfg.gamma, rng)
        answered = self.feedback.label(k, [(candidates[i], candidates[j]) for i, j in pairs], rng)
        self.preferences.add(answered)
        self.feedback.acknowledge(answered)
        with timed("reward_fit"):
            loss = self.reward.fit_round(self.preferences.comparisons, self.cfg.gamma, rng)
        metrics = {"reward/loss": loss, "queries/total": float(self.labels_used)}
        metrics.update({f"reward/{name}": v for name, v in self.reward.fit_metrics().items()})
        metrics.update({f"reward/{name}": v for name, v in self.ensemble.coefficient_metrics().items()})
        metrics.update({f"queries/{name}": v for name, v in self.query.statistics.items()})
        budget = sum(self.counts[: k + 1])
        if budget in self.cfg.budgets:  # after the increment's work: what the judge measures reaches nothing here
            with timed("judge"):
                judged = judge_metrics(self.judge.judge(self.ensemble))
            metrics.update(judged)
            self.judgements[budget] = judged
        metrics.update({f"time/{stage}_s": s for stage, s in seconds.items()})
        self.tracker.log_metrics(metrics, step=budget)
        self.next_increment = k + 1
        self.save_checkpoint()
        if self.on_increment:
            self.on_increment(k, metrics)
        return metrics

    def save_checkpoint(self) -> None:
        """The reward models, their optimisers, the position and the judgements so far (written atomically)."""
        self.tracker.flush()
        path = self.run_dir / CHECKPOINT
        tmp = path.with_suffix(".tmp")
        torch.save({"ensemble": self.ensemble.state_dict(), "optimizers": self.reward.optimizer_state(),
                    "next_increment": self.next_increment, "judgements": self.judgements}, tmp)
        os.replace(tmp, path)

    def load_checkpoint(self) -> bool:
        """Restore the last checkpoint if there is one; True if it did."""
        path = self.run_dir / CHECKPOINT
        if not path.exists():
            return False
        state = torch.load(path, weights_only=False, map_location=self.ensemble.device)
        self.ensemble.load_state_dict(state["ensemble"])
        self.reward.load_optimizer_state(state["optimizers"])
        self.next_increment, self.judgements = state["next_increment"], state["judgements"]
        return True
