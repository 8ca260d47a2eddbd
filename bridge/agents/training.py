"""Forward RL: collect with the sampled policy, update SAC, evaluate greedily, checkpoint, resume."""

from __future__ import annotations

import collections
import dataclasses
import logging
import time
from pathlib import Path
from typing import Callable, Protocol

import torch
from torchrl.collectors import Collector

from bridge.agents.checkpoint import load_checkpoint, save_checkpoint
from bridge.agents.evaluate import GapEvaluation, evaluate, gap_metrics, policy_logits, stream_seed
from bridge.agents.plateau import check_patience, plateau
from bridge.agents.sac import SACAgent
from bridge.sim import Feature, TaskSettings

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """The schedule of one forward-RL run.

    Attributes:
        total_frames: environment transitions to collect (the budget; ``None``: none, ``total_episodes`` ends it).
        total_episodes: also stop after this many finished episodes (``None``: no limit).
        frames_per_batch: transitions per collector batch (a multiple of the number of environments).
        eval_every: probe greedily every this many transitions (0: only at the end).
        eval_episodes: episodes per gap in each probe.
        checkpoint_every: write a checkpoint every this many transitions.
        stop_at_success: stop once the probe's greedy success of every gap reaches this (``None``: never).
        patience: also stop once the probe's mean greedy success over gaps has not risen above its best for this
            many transitions (``None``: never): a policy stuck below ``stop_at_success`` stops instead of spending
            the rest of its budget without changing (see :attr:`Progress.plateaued`).
        success_window: episodes in the moving average of the training success per gap.
    """

    total_frames: int | None = 200_000
    total_episodes: int | None = None
    frames_per_batch: int = 64
    eval_every: int = 10_000
    eval_episodes: int = 100
    checkpoint_every: int = 20_000
    stop_at_success: float | None = 0.95
    patience: int | None = None
    success_window: int = 100

    def __post_init__(self):
        check_patience("patience", self.patience)
        if self.total_frames is None and self.total_episodes is None:
            raise ValueError("total_frames=None: allowed only with a total_episodes (the run would never end)")

    @property
    def frame_budget(self) -> int:
        """The transitions the run may collect: ``total_frames``, or without one a billion (never reached)."""
        return self.total_frames if self.total_frames is not None else 10**9


class Tracker(Protocol):
    """Where a run's figures go (MLflow in ``launch/train.py``, nothing in tests)."""

    def log_metrics(self, metrics: dict[str, float], step: int) -> None: ...

    def flush(self) -> None: ...


class NullTracker:
    """A tracker that keeps nothing."""

    def log_metrics(self, metrics: dict[str, float], step: int) -> None:
        pass

    def flush(self) -> None:
        pass


@dataclasses.dataclass
class Progress:
    """Where a run stands; saved in every checkpoint so that a resumed run continues the counts."""

    frames: int = 0
    episodes: int = 0
    seconds: float = 0.0
    last_eval: int = 0
    last_checkpoint: int = 0
    solved: bool = False
    greedy_success: dict = dataclasses.field(default_factory=dict)
    pending_updates: float = 0.0  # updates owed to collected transitions (a stop between updates leaves some)
    best_probe: float = -1.0  # the best mean greedy success of a probe so far, and the transition count it came at
    best_probe_frames: int = 0
    plateaued: bool = False  # stopped by ``patience``: no probe above ``best_probe`` for that many transitions


class TrainingStopped(Exception):
    """Raised by :meth:`ForwardTrainer.run` when ``should_stop`` asked it to stop (a Slurm pre-emption).

    The trainer stopped between two SAC updates or batches, with its checkpoint written if it has a path.

    Attributes:
        progress: where it stopped.
    """

    def __init__(self, progress: Progress):
        super().__init__(f"training stopped on request at {progress.frames} transitions")
        self.progress = progress


class ForwardTrainer:
    """Trains an :class:`SACAgent` on a batched :class:`~bridge.envs.BridgeEnv`.

    Args:
        agent: the learner. make_env: builds the (batched) training environment given a seed.
        cfg: the schedule. settings: the task (its gaps are the ones evaluated).
        tracker: metrics sink. checkpoint_path: where checkpoints go (``None``: none).
        seed: base seed of environments and evaluation.
        on_evaluation: called with each probe (progress bars).
        should_stop: asked between SAC updates and batches; when it returns True the trainer checkpoints and
            raises :class:`TrainingStopped`. A flag set by a signal handler, so that a signal never interrupts
            torchrl mid-update (see ``bridge/cluster/preemption.py``).
        save: writes the checkpoint instead of the trainer's own file (given the trainer), for a caller whose
            checkpoint holds more than the agent (the RLHF loop's); with it, checkpoints are written as with a
            ``checkpoint_path``.
    """

    def __init__(
        self,
        agent: SACAgent,
        make_env: Callable[[int], object],
        cfg: TrainConfig,
        settings: TaskSettings,
        tracker: Tracker | None = None,
        checkpoint_path: Path | None = None,
        seed: int = 0,
        on_evaluation: Callable[[dict[int, GapEvaluation], Progress], None] | None = None,
        should_stop: Callable[[], bool] | None = None,
        save: Callable[["ForwardTrainer"], None] | None = None,
    ):
        self.agent, self.make_env, self.cfg = agent, make_env, cfg
        self.settings, self.seed = settings, seed
        self.tracker = tracker or NullTracker()
        self.checkpoint_path = checkpoint_path
        self.on_evaluation = on_evaluation
        self.should_stop = should_stop or (lambda: False)
        self.save = save
        self.progress = Progress()
        self.recent = {g: collections.deque(maxlen=cfg.success_window) for g in settings.gaps}

    # ------------------------------------------------------------------ the loop
    def run(self, progress_bar=None, evaluate_at_end: bool = True) -> Progress:
        """Collect, update and evaluate until the budget is spent or every gap is solved.

        Raises:
            TrainingStopped: ``should_stop`` returned True (the checkpoint is written first).
        """
        cfg, p = self.cfg, self.progress
        env = self.make_env(self.seed + p.frames)  # a resumed run gets fresh, differently seeded episodes
        # The policy on the agent's device, the environment and the collected batches on the CPU.
        devices = {} if self.agent.device.type == "cpu" else {
            "policy_device": self.agent.device, "env_device": env.device, "storing_device": "cpu"}
        collector = Collector(
            env, self.agent.actor, frames_per_batch=cfg.frames_per_batch, auto_register_policy_transforms=False,
            total_frames=max(cfg.frame_budget - p.frames, cfg.frames_per_batch), **devices,
        )
        start = time.perf_counter() - p.seconds
        try:
            for data in collector:
                data = data.reshape(-1)
                self.agent.store(data)
                metrics = self._episode_metrics(data)
                p.frames += data.numel()
                stop = self.should_stop()
                if self.agent.ready():
                    p.pending_updates += self.agent.cfg.updates_per_step * data.numel()
                    losses = []
                    while p.pending_updates >= 1 and not stop:  # agent=paper: ~1.5 s an update, 64 a batch
                        losses.append(self.agent.update())
                        p.pending_updates -= 1
                        stop = self.should_stop()
                    if losses:
                        metrics.update({f"train/{k}": sum(x[k] for x in losses) / len(losses) for k in losses[0]})
                p.seconds = time.perf_counter() - start
                metrics.update({"train/frames_per_second": p.frames / p.seconds, "train/updates": self.agent.num_updates})
                self.tracker.log_metrics(metrics, step=p.frames)
                if progress_bar is not None:
                    progress_bar.update(data.numel())
                spent = p.frames >= cfg.frame_budget or (
                    cfg.total_episodes is not None and p.episodes >= cfg.total_episodes
                )
                if stop and not spent:  # a spent budget finishes instead; the probe waits for the resumed run
                    if self.checkpointing:
                        self.save_checkpoint()
                    raise TrainingStopped(p)
                if cfg.eval_every and p.frames - p.last_eval >= cfg.eval_every:
                    self.evaluate_now()
                if self.checkpointing and p.frames - p.last_checkpoint >= cfg.checkpoint_every:
                    self.save_checkpoint()
                if p.solved or p.plateaued or spent:
                    break
        finally:
            collector.shutdown()
        if evaluate_at_end and p.last_eval != p.frames:
            self.evaluate_now()
        if self.checkpoint_path:  # a caller's ``save`` writes its own checkpoint once the training is over
            self.save_checkpoint()
        return p

    def _episode_metrics(self, data) -> dict[str, float]:
        """Training success per gap (moving average over finished episodes) from one batch."""
        done = data.get(("next", "done")).reshape(-1)
        if not done.any():
            return {}
        gaps = data.get("gap")[done].tolist()
        success = data.get(("next", "features"))[done, Feature.SUCCESS].tolist()
        for g, s in zip(gaps, success):
            if g in self.recent:
                self.recent[g].append(s)
        self.progress.episodes += len(gaps)
        metrics = {f"train/success_gap{g}": sum(q) / len(q) for g, q in self.recent.items() if q}
        metrics["train/episodes"] = self.progress.episodes
        return metrics

    def evaluate_now(self) -> dict[int, GapEvaluation]:
        """The probe: greedy on training tasks of every gap; logs it and decides whether to stop.

        It decides when training stops, so it is never the figure reported: that comes from the evaluation
        protocols run afterwards (:mod:`bridge.agents.eval_protocols`), on their own episodes.
        """
        p = self.progress
        results = evaluate(policy_logits(self.agent.actor), self.settings, self.cfg.eval_episodes, greedy=True,
                           seed=stream_seed(self.seed, "probe"), gamma=self.agent.cfg.gamma)
        p.last_eval = p.frames
        p.greedy_success = {g: r.success_rate for g, r in results.items()}
        self.tracker.log_metrics(gap_metrics(results, "probe/"), step=p.frames)
        threshold = self.cfg.stop_at_success
        p.solved = threshold is not None and min(p.greedy_success.values()) >= threshold
        mean = sum(p.greedy_success.values()) / len(p.greedy_success)
        p.best_probe, p.best_probe_frames, stuck = plateau(p.best_probe, p.best_probe_frames, p.frames, mean,
                                                           self.cfg.patience)
        p.plateaued = not p.solved and stuck
        if p.plateaued:
            log.info("stopping at %d transitions: no probe above its best mean success %.3f (at %d) for %d transitions",
                     p.frames, p.best_probe, p.best_probe_frames, p.frames - p.best_probe_frames)
        if self.on_evaluation:
            self.on_evaluation(results, p)
        return results

    # ------------------------------------------------------------------ checkpoints
    @property
    def checkpointing(self) -> bool:
        return self.checkpoint_path is not None or self.save is not None

    def save_checkpoint(self) -> None:
        """Agent, optimisers, replay buffer and progress (see :mod:`bridge.agents.checkpoint`)."""
        self.tracker.flush()  # what MLflow shows never runs behind the checkpoint a resumed run starts from
        self.progress.last_checkpoint = self.progress.frames
        if self.save is not None:
            self.save(self)
            return
        save_checkpoint(self.checkpoint_path, self.agent, {
            "progress": dataclasses.asdict(self.progress), "recent": {g: list(q) for g, q in self.recent.items()},
            "torch_rng": torch.get_rng_state(),
        })
        log.info("checkpoint at %d transitions in %s", self.progress.frames, self.checkpoint_path)

    def load_checkpoint(self) -> bool:
        """Restore the last checkpoint if there is one; True if it did."""
        state = load_checkpoint(self.checkpoint_path, self.agent) if self.checkpoint_path else None
        if state is None:
            return False
        self.progress = Progress(**state["progress"])
        for g, values in state["recent"].items():
            if g in self.recent:
                self.recent[g].extend(values)
        torch.set_rng_state(state["torch_rng"])
        return True
