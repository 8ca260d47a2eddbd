"""The RLHF loop as the report ran it, with the original's defects fixed (docs/algorithm.md).

Per round: generate episodes with the sampled policy → pair them (query strategy) → label them (feedback
source) → fit the reward models on the last N comparisons → relabel the replay buffer → improve the policy
with SAC on the current reward (with ``rlhf.exploration_bonus``, plus RUNE's bonus: the members' disagreement,
:mod:`bridge.rlhf.exploration`). After the last round: train on the final reward and evaluate greedily
(the evaluation protocols, run by the caller). Every round is seeded from ``(seed, round)`` and checkpointed at its end, so a killed run resumes
at the start of the round it was in and ends as an uninterrupted run would. A run asked to stop (``should_stop``,
a Slurm pre-emption) stops between SAC updates instead, checkpoints mid-round and, resumed, continues that
round's policy improvement with its reward already fitted.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import logging
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch

from bridge.agents.checkpoint import load_checkpoint, save_checkpoint
from bridge.agents.evaluate import evaluate, gap_metrics, play_episodes, policy_logits
from bridge.agents.sac import SACAgent
from bridge.agents.training import ForwardTrainer, NullTracker, Progress, TrainConfig, Tracker, TrainingStopped
from bridge.rlhf.exploration import ExplorationReward, check_ensemble, exploration_beta
from bridge.rlhf.judge import ExactJudge, judge_metrics
from bridge.rlhf.loop_config import RLHFConfig, policy_schedule, round_seed
from bridge.rlhf.teachers import FeedbackSource, heldout_pairs
from bridge.rlhf.preferences import Comparison, PreferenceLog
from bridge.rlhf.queries import QueryStrategy
from bridge.rlhf.reward_training import RewardTrainer
from bridge.sim import TaskSettings
from bridge.sim.distribution import task_distribution
from bridge.sim.episode import Episode
from bridge.sim.stability_cache import new_cache

log = logging.getLogger(__name__)
class OffsetTracker:
    """Logs a per-round trainer's metrics at global transition and episode counts."""

    def __init__(self, tracker: Tracker, offset: int, episodes: int):
        self.tracker, self.offset, self.episodes = tracker, offset, episodes

    def log_metrics(self, metrics, step):
        if "train/episodes" in metrics:
            metrics = {**metrics, "train/episodes": metrics["train/episodes"] + self.episodes}
        self.tracker.log_metrics(metrics, step + self.offset)

    def flush(self):
        self.tracker.flush()


@dataclasses.dataclass
class LoopState:
    """Where the loop stands (saved in every checkpoint)."""

    next_round: int = 0
    frames: int = 0
    episodes: int = 0
    finished: bool = False
    stopped: dict | None = None  # the SAC training a stop interrupted: its stage (round, or rounds for the final)
    missing: int = 0  # queries still unanswered when the last round's reward (the final reward) was fitted


class RLHFLoop:
    """Orchestrates reward learning from preferences and policy improvement.

    Args:
        agent: the SAC learner, continued across rounds.
        reward: the reward model(s) with their trainer (``reward.ensemble``: their mean rewards the policy, plus
            β times their standard deviation with ``cfg.exploration_bonus``: :attr:`policy_reward`).
        query: pairs episodes. feedback: labels pairs. counts: queries per round (the schedule).
        make_env: ``(seed, reward) -> BridgeEnv`` for policy training.
        cfg: the loop's settings. settings: the task (its gaps are drawn from and evaluated).
        run_dir: where the preference log and checkpoints live. tracker: metrics sink. seed: base seed.
        on_round: called after every round with its metrics (progress display, pictures).
        should_stop: asked between SAC updates and rounds; True stops the loop with :class:`TrainingStopped`
            after a checkpoint (mid-round if a round is in progress).
    """

    def __init__(self, agent: SACAgent, reward: RewardTrainer, query: QueryStrategy, feedback: FeedbackSource,
                 counts: Sequence[int], make_env: Callable, cfg: RLHFConfig, settings: TaskSettings,
                 run_dir: Path, tracker: Tracker | None = None, seed: int = 0,
                 on_round: Callable[[int, dict, list[Comparison]], None] | None = None,
                 should_stop: Callable[[], bool] | None = None):
        self.agent, self.reward, self.query, self.feedback = agent, reward, query, feedback
        self.ensemble = reward.ensemble
        self.counts, self.make_env, self.cfg = list(counts), make_env, cfg
        self.settings, self.seed = settings, seed
        self.run_dir = Path(run_dir)
        self.tracker = tracker or NullTracker()
        self.on_round = on_round
        self.should_stop = should_stop or (lambda: False)
        self.preferences = PreferenceLog(self.run_dir / "preferences.jsonl")
        self.state = LoopState()
        self.cache = new_cache(settings)
        self.heldout = heldout_pairs(settings, cfg.heldout_pairs, cfg.gamma, [seed, 999_999], self.cache,
                                     self.ensemble.needs_observations)
        self.seconds: dict[str, float] = {}  # the current round's wall-clock per stage (``time/<stage>_s``)
        self.training: ForwardTrainer | None = None  # the SAC training in progress, if any
        self.exploration: ExplorationReward | None = None  # RUNE's reward, with cfg.exploration_bonus
        if cfg.exploration_bonus:
            check_ensemble(cfg.exploration_bonus, len(self.ensemble.members))
            self.exploration = ExplorationReward(self.ensemble, lambda: self.exploration_beta)

    @contextlib.contextmanager
    def _timed(self, stage: str):
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[stage] = self.seconds.get(stage, 0.0) + time.perf_counter() - start

    # ------------------------------------------------------------------ the loop
    def run(self) -> None:
        """All remaining rounds, then the final training (the evaluation protocols run afterwards, apart).

        Raises:
            TrainingStopped: ``should_stop`` returned True (the checkpoint is written first).
        """
        while self.state.next_round < len(self.counts):
            if self.should_stop():  # between rounds: the last one is checkpointed already
                raise TrainingStopped(Progress(frames=self.state.frames, episodes=self.state.episodes))
            self.run_round(self.state.next_round)
        self.finish()

    def run_round(self, k: int) -> dict[str, float]:
        """One round: generate, pair, label, fit, relabel, improve the policy; then checkpoint.

        A round that was stopped during its policy improvement continues there (its comparisons are logged).
        Besides what :meth:`round_metrics` measures, the round logs its wall-clock per stage, in seconds:
        ``time/generate_s``, ``time/query_s``, ``time/label_s`` (a person's labelling time, for ``human``),
        ``time/reward_fit_s``, ``time/relabel_s``, ``time/policy_s``, ``time/evaluation_s`` and ``time/round_s``
        (the stages of a round resumed mid-policy are those of this process only).
        """
        self.seconds = {}
        start = time.perf_counter()
        if self.state.stopped is not None and self.state.stopped["stage"] == k:
            loss, answered = self.state.stopped["loss"], [c for c in self.preferences.comparisons if c.round == k]
        else:
            loss, answered = self.learn_reward(k)
        with self._timed("policy"):
            self.improve_policy(policy_schedule(self.cfg.policy_episodes, self.cfg.checkpoint_every),
                                seed=round_seed(self.seed, k), stage=k, loss=loss)
        with self._timed("evaluation"):
            metrics = self.round_metrics(k, loss, n_answered=len(answered))
        if self.cfg.judge:  # after the round's work: what it measures reaches nothing the loop decides
            with self._timed("judge"):
                metrics.update(judge_metrics(self.exact_judge.judge(self.ensemble)))
        metrics.update({f"time/{stage}_s": seconds for stage, seconds in self.seconds.items()})
        metrics["time/round_s"] = time.perf_counter() - start
        self.tracker.log_metrics(metrics, step=k)
        self.state.next_round = k + 1
        self.save_checkpoint()
        if self.on_round:
            self.on_round(k, metrics, answered)
        return metrics

    def learn_reward(self, k: int) -> tuple[float, list[Comparison]]:
        """Round ``k``'s reward learning: generate, pair, label, fit, relabel. Returns the loss and the answers.

        The feedback source is told when ``k`` is the last round (a source whose answers come later then waits
        for all of them: that fit is the final reward); the queries still unanswered after that are
        :attr:`labels_missing`.

        Raises:
            TrainingStopped: ``should_stop`` returned True while the source waited for answers (before the fit,
                with no new checkpoint: the round starts again when resumed).
        """
        rng = np.random.default_rng([self.seed, k])
        torch.manual_seed(round_seed(self.seed, k))
        if k == 0 and (initial := self.ensemble.coefficient_metrics()):  # Table 3's initial coefficients
            self.tracker.log_metrics({f"initial/{name}": v for name, v in initial.items()}, step=0)
        n = self.counts[k]
        with self._timed("generate"):
            episodes = self.generate(self.query.episodes_needed(n), seed=round_seed(self.seed, k))
        with self._timed("query"):
            pairs = self.query.select(episodes, n, self.ensemble, self.cfg.gamma, rng)
        last, stop_asked = k == len(self.counts) - 1, []

        def stop_waiting() -> bool:  # asked only by a source that waits for its answers
            if self.should_stop():
                stop_asked.append(True)
            return bool(stop_asked)

        with self._timed("label"):
            answered = self.feedback.label(k, [(episodes[i], episodes[j]) for i, j in pairs], rng, last=last,
                                           should_stop=stop_waiting)
        if stop_asked:  # stopped while answers were awaited: resumed, the round asks nothing again and waits
            raise TrainingStopped(Progress(frames=self.state.frames, episodes=self.state.episodes))
        self.preferences.add(answered)
        self.feedback.acknowledge(answered)
        if last:  # what the final reward's fit goes without
            self.state.missing = self.feedback.pending()
        with self._timed("reward_fit"):
            loss = self.reward.fit_round(self.preferences.comparisons, self.cfg.gamma, rng)
        with self._timed("relabel"):
            if self.cfg.relabel:
                self.agent.relabel(self.policy_reward)
            else:
                self.agent.buffer.empty()
        return loss, answered

    def generate(self, count: int, seed: int) -> list[Episode]:
        """``count`` episodes of the sampled policy on training tasks: gaps uniformly, then each gap's layout
        and μ from the same generator (so every training layout is queried; the report's one task per gap
        draws nothing more, and its episodes are those of a bare gap)."""
        rng = np.random.default_rng(seed)
        gaps = rng.choice(self.settings.gaps, size=count)
        distribution = task_distribution(self.settings)
        tasks = [distribution.draw(rng, gap=int(g)) for g in gaps]
        sims = play_episodes(policy_logits(self.agent.actor), tasks, greedy=False, seed=seed,
                             settings=self.settings, cache=self.cache)
        return [Episode.from_sim(sim) for sim in sims]

    def improve_policy(self, schedule: TrainConfig, seed: int, stage: int | None = None,
                       loss: float | None = None) -> ForwardTrainer:
        """SAC on the current reward on ``schedule`` (:func:`policy_schedule`; the agent and its buffer continue).

        ``stage`` (the round, or the number of rounds for the final training) identifies it: stopped, it is
        checkpointed with its progress (and the round's reward ``loss``), and the same stage resumed continues it.
        """
        def save(trainer: ForwardTrainer) -> None:  # the loop's checkpoint, with this training's progress
            self.state.stopped = {"stage": stage, "loss": loss, "progress": dataclasses.asdict(trainer.progress),
                                  "recent": {g: list(q) for g, q in trainer.recent.items()},
                                  "torch_rng": torch.get_rng_state()}
            self.save_checkpoint()
            log.info("checkpoint of %s at %d episodes", self._stage_name(stage), trainer.progress.episodes)

        trainer = ForwardTrainer(self.agent, lambda s: self.make_env(s, self.policy_reward), schedule, self.settings,
                                 tracker=OffsetTracker(self.tracker, self.state.frames, self.state.episodes),
                                 seed=seed, should_stop=self.should_stop, save=save)
        if self._resuming(stage):
            stopped = self.state.stopped
            trainer.progress = Progress(**stopped["progress"])
            for g, values in stopped["recent"].items():
                trainer.recent[g].extend(values)
            torch.set_rng_state(stopped["torch_rng"])
            log.info("continuing the policy improvement of %s at %d episodes", self._stage_name(stage),
                     trainer.progress.episodes)
        self.training = trainer
        try:
            trainer.run(evaluate_at_end=schedule.stop_at_success is not None)  # stopped, it raises after its checkpoint
        finally:
            self.training = None
        self.state.stopped = None
        self.state.frames += trainer.progress.frames
        self.state.episodes += trainer.progress.episodes
        return trainer

    def _resuming(self, stage: int | None) -> bool:
        """True if the last checkpoint stopped inside the policy improvement of ``stage``."""
        return self.state.stopped is not None and self.state.stopped["stage"] == stage

    def _stage_name(self, stage: int | None) -> str:
        return f"round {stage}" if stage is not None and stage < len(self.counts) else "the final training"

    @property
    def policy_frames(self) -> int:
        """The policy's transitions so far: the finished trainings' (``state.frames``) and the current one's."""
        return self.state.frames + (self.training.progress.frames if self.training is not None else 0)

    @property
    def exploration_beta(self) -> float:
        """RUNE's β now, ``β_0 (1 − ρ)^t`` at ``t`` = :attr:`policy_frames` (0 without the bonus).

        It depends on checkpointed counts only, so a resumed run goes on with the same β. A training reads it at
        every environment step, so it is constant over a batch of collected transitions (``frames_per_batch``) and
        decays from batch to batch; the relabelling after a fit reads it at the frames of that round's start, and
        the transitions collected since keep the β of their collection until the next relabelling. The final
        training goes on decaying it.
        """
        return exploration_beta(self.cfg.exploration_bonus, self.cfg.exploration_decay, self.policy_frames)

    @property
    def policy_reward(self):
        """What the policy is trained on: the ensemble's mean reward, plus RUNE's bonus with
        ``cfg.exploration_bonus`` (the preference fit, the queries and the judge see the mean alone)."""
        return self.ensemble if self.exploration is None else self.exploration

    @property
    def labels_used(self) -> int:
        """The labels the reward learning got: the comparisons in the preference log (a skipped or "not sure"
        pair is none)."""
        return len(self.preferences)

    @property
    def labels_missing(self) -> int:
        """The queries still unanswered when the final reward was fitted (a source that stopped waiting)."""
        return self.state.missing

    def finish(self) -> None:
        """Train on the final reward (stopped by its own probe); log the final reward, the counts, that
        training's wall-clock (``time/final_policy_s``) and whether it stopped on a plateau (``final/plateaued``:
        1 when ``final_train.patience`` stopped it, 0 when it was solved or spent its budget).

        With the exploration bonus, that training goes on with it, decaying, and ``final/exploration_beta`` is its
        β at the end. Also logs ``labels/used`` (:attr:`labels_used`) and ``labels/missing``
        (:attr:`labels_missing`), with a warning when queries went unanswered, and a louder one when no label was
        used at all (the final reward is then the reward models' initial one).
        """
        metrics = {}
        if not self.labels_used:
            log.warning("NO LABELS WERE USED: %d queries asked, %d unanswered when the final reward was fitted; "
                        "the reward was never fitted and the final training learns from the initial one",
                        sum(self.counts), self.labels_missing)
        elif self.labels_missing:
            log.warning("%d queries went unanswered: the final reward was fitted on %d labels without them",
                        self.labels_missing, self.labels_used)
        if not self.state.finished:
            start, stage = time.perf_counter(), len(self.counts)
            if self.cfg.final_policy == "fresh" and not self._resuming(stage):
                torch.manual_seed(round_seed(self.seed, stage))  # a resumed run draws the same agent
                self.agent.reinitialise()
                log.info("the final training starts from a new policy (rlhf.final_policy=fresh)")
            trainer = self.improve_policy(self.cfg.final, seed=round_seed(self.seed, stage), stage=stage)
            metrics["time/final_policy_s"] = time.perf_counter() - start  # this process's share, if resumed
            metrics["final/plateaued"] = float(trainer.progress.plateaued)
            self.state.finished = True
            self.save_checkpoint()
        metrics.update({f"final/{k}": v for k, v in self.reward_metrics().items()})
        if self.cfg.judge:
            metrics.update(judge_metrics(self.exact_judge.judge(self.ensemble), prefix="final/reward_exact"))
        if self.exploration is not None:
            metrics["final/exploration_beta"] = self.exploration_beta
        metrics.update({"final/frames": self.state.frames, "final/episodes": self.state.episodes,
                        "final/queries": len(self.preferences), "labels/used": self.labels_used,
                        "labels/missing": self.labels_missing})
        self.tracker.log_metrics(metrics, step=len(self.counts))
        self.tracker.flush()

    # ------------------------------------------------------------------ measurements
    @functools.cached_property
    def exact_judge(self) -> ExactJudge:
        """The exact judge of the task family's rewards, built at its first use (its trees are walked then)."""
        return ExactJudge(self.settings, self.cfg.gamma, self.cfg.judge_tasks, seed=self.settings.split_seed)

    def reward_metrics(self) -> dict[str, float]:
        """Coefficients and their spread over members, cosine with θ* (plain and demeaned), held-out preference
        accuracy and, for an ensemble, the members' mean variance of P(σ¹ ≻ σ²) on the held-out pairs."""
        metrics = self.ensemble.coefficient_metrics()
        if self.heldout:
            metrics.update({f"heldout_{k}": v for k, v in self.ensemble.preference_metrics(*self.heldout).items()})
        return metrics

    def round_metrics(self, k: int, loss: float, n_answered: int) -> dict[str, float]:
        """What MLflow shows per round: the reward's coefficients, spread and accuracy, queries (with what the
        query strategy measured on its candidates), the policy per gap; with the exploration bonus, its β at the
        round's end (``policy/exploration_beta``, at ``policy/frames``)."""
        metrics = {f"reward/{name}": v for name, v in self.reward_metrics().items()}
        metrics["reward/loss"] = loss
        metrics.update({f"reward/{name}": v for name, v in self.reward.fit_metrics().items()})
        metrics.update({f"queries/{name}": v for name, v in self.query.statistics.items()})
        metrics.update({"queries/total": len(self.preferences), "queries/round": n_answered,
                        "queries/pending": self.feedback.pending(), "policy/frames": self.state.frames})
        if self.agent.target_lower_bound is not None:
            metrics["policy/target_lower_bound"] = self.agent.target_lower_bound
        if self.exploration is not None:  # at policy/frames: the β of the next round's relabelling
            metrics["policy/exploration_beta"] = self.exploration_beta
        logits = policy_logits(self.agent.actor)
        for mode, greedy, episodes in (("sampled", False, self.cfg.eval_episodes), ("greedy", True, 1)):
            results = evaluate(logits, self.settings, episodes, greedy=greedy, seed=self.seed + k, gamma=self.cfg.gamma,
                               cache=self.cache)
            metrics.update(gap_metrics(results, f"policy/{mode}_", mean_suffix=""))
        return metrics

    # ------------------------------------------------------------------ checkpoints
    def save_checkpoint(self) -> None:
        """Agent, optimisers, replay buffer, reward models and loop position (written atomically)."""
        self.tracker.flush()
        save_checkpoint(self.run_dir / "checkpoint", self.agent, {
            "ensemble": self.ensemble.state_dict(), "ensemble_optimizers": self.reward.optimizer_state(),
            "loop": dataclasses.asdict(self.state),
        })

    def load_checkpoint(self) -> bool:
        """Restore the last checkpoint if there is one; True if it did."""
        state = load_checkpoint(self.run_dir / "checkpoint", self.agent)
        if state is None:
            return False
        self.ensemble.load_state_dict(state["ensemble"])
        self.reward.load_optimizer_state(state["ensemble_optimizers"])
        self.state = LoopState(**state["loop"])
        return True
