"""Forward RL: discrete SAC on a fixed reward (θ* by default), tracked in MLflow, resumable.

    python launch/train.py                         # the default agent on θ*, seed 0
    python launch/train.py agent=paper seed=1      # the report's network (slow on a CPU)
    python launch/train.py -m seed=0,1,2           # a sweep over seeds

Rerunning the same command continues the run in ``outputs/train/<name>`` from its last checkpoint.
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from bridge.agents.evaluate import GapEvaluation
from bridge.agents.training import ForwardTrainer, Progress, TrainConfig, TrainingStopped
from bridge.checks import building, check_before_work, refusing_bad_settings
from bridge.envs import make_reward
from bridge.experiment import (
    check_resumed_config,
    final_evaluation,
    log_run_artifacts,
    make_agent,
    make_env_factory,
    make_protocols,
    make_tracker,
    summary_line,
)
from bridge.cluster import preemption
from bridge.tracking import flatten_config
from bridge.tracking.models import log_policy

log = logging.getLogger("train")


@hydra.main(version_base="1.3", config_path="../conf", config_name="train")
@refusing_bad_settings
def main(cfg: DictConfig) -> None:
    """Train, evaluate as in Table 2, and log everything to MLflow."""
    settings = check_before_work(cfg, "train")  # the whole config, before any run or training exists
    run_dir = Path(cfg.resume or HydraConfig.get().runtime.output_dir).resolve()
    check_resumed_config(cfg, run_dir)
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    train_cfg = TrainConfig(**cfg.train)
    with building("agent"):
        agent = make_agent(cfg)
    make_env, reward = make_env_factory(cfg), make_reward(cfg.reward)
    protocols = make_protocols(cfg)
    tracker = make_tracker(cfg, run_dir, entry_point="train")
    with tracker.marking_failures():
        run(cfg, settings, run_dir, train_cfg, agent, lambda seed: make_env(seed, reward), protocols, tracker)


def run(cfg, settings, run_dir: Path, train_cfg: TrainConfig, agent, make_env, protocols, tracker) -> None:
    """Training, its final evaluation and its artifacts, in the run ``tracker`` (which the caller marks FAILED or
    KILLED should anything here raise)."""
    tracker.log_params(flatten_config(OmegaConf.to_container(cfg, resolve=True)))
    trainer = ForwardTrainer(
        agent, make_env, train_cfg, settings, tracker=tracker,
        checkpoint_path=run_dir / "checkpoint", seed=cfg.seed, should_stop=preemption.stop_requested,
    )
    if trainer.load_checkpoint():
        log.info("resuming %s at %d transitions", run_dir, trainer.progress.frames)
    trained = trainer.progress.solved or trainer.progress.frames >= train_cfg.frame_budget
    if trained and tracker.previous_status == "FINISHED":
        why = "every gap reached train.stop_at_success" if trainer.progress.solved else "its budget is spent"
        print(f"{run_dir} is complete ({trainer.progress.frames} transitions, {why}); nothing to do.")
        tracker.finish()
        return
    # Trained but not finished (killed during its final evaluation): the evaluation runs again, not the training.
    bar = _progress_bar(cfg, trainer.progress, train_cfg.total_frames)

    def on_evaluation(results: dict[int, GapEvaluation], progress: Progress) -> None:
        if bar is not None:
            bar.set_postfix_str("probe " + " ".join(f"{g}:{r.success_rate:.2f}" for g, r in results.items()))
        else:
            log.info("frames %d greedy %s", progress.frames, progress.greedy_success)

    trainer.on_evaluation = on_evaluation
    progress = trainer.progress
    try:
        if not trained:
            progress = trainer.run(progress_bar=bar)
    except KeyboardInterrupt:
        trainer.save_checkpoint()  # Ctrl-C loses nothing either
        raise
    except TrainingStopped as stop:  # a Slurm pre-emption, checkpointed: the launcher requeues the job
        preemption.stopped(tracker, f"{stop.progress.frames} transitions")
        return
    finally:
        if bar is not None:
            bar.close()
    tracker.log_metrics({"final/frames": progress.frames, "final/updates": agent.num_updates,
                         "final/episodes": progress.episodes, "final/seconds": progress.seconds}, step=progress.frames)
    results = final_evaluation(agent.actor, protocols, settings, cfg.seed, agent.cfg.gamma, tracker,
                               run_dir / "constructions", step=progress.frames)
    log_run_artifacts(tracker, run_dir)
    log_policy(tracker, agent.actor, settings, step=progress.frames)
    tracker.finish()
    print(f"\n{cfg.name}: {progress.frames} transitions, {agent.num_updates} updates, {progress.seconds / 60:.1f} min; "
          f"{summary_line(results)}\nMLflow: {tracker.url_hint}")


def _progress_bar(cfg: DictConfig, progress: Progress, total: int):
    if not cfg.progress:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=progress.frames, unit="frame", dynamic_ncols=True, desc=cfg.name)


if __name__ == "__main__":
    main()
