"""The main job: RLHF on the bridge task, the report's headline experiment by default.

    python launch/rlhf.py                                   # linear reward, random queries, synthetic teacher
    python launch/rlhf.py +experiment=quick                 # the whole loop in about two minutes
    python launch/rlhf.py reward_model=cnn query=disagreement feedback.mistake=0.1
    python launch/rlhf.py feedback=human                    # prints the URL of the labelling page

Rerunning the same command continues the run in ``outputs/rlhf/<name>`` at the round it was in.
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from bridge.agents.training import TrainingStopped
from bridge.checks import ConfigError, building, check_before_work, refusing_bad_settings
from bridge.experiment import (
    check_resumed_config,
    final_evaluation,
    log_run_artifacts,
    make_agent,
    ensemble_size,
    make_ensemble,
    make_loop_config,
    make_reward_trainer,
    make_env_factory,
    make_protocols,
    make_tracker,
    summary_line,
)
from bridge.rlhf.loop import RLHFLoop
from bridge.rlhf.loop_config import RLHFConfig
from bridge.rlhf.preferences import Comparison
from bridge.rlhf.reward_training import RewardTrainer
from bridge.cluster import preemption
from bridge.tracking import MlflowRun, flatten_config
from bridge.tracking.models import log_policy, log_reward_model
from bridge.tracking.results import log_coefficients, log_preference_dataset, log_preferences

log = logging.getLogger("rlhf")


def log_pairs(round: int, comparisons: list[Comparison], tracker: MlflowRun, folder: Path, count: int = 2) -> None:
    """Pictures of a few compared pairs (the first episode above the second, each headed by whether it was
    preferred, the top one with the label), as artifacts (``pairs/``, linked from the preference table)."""
    from PIL import Image

    from bridge.sim.render import render_structure
    from bridge.tracking.results import pair_picture_name

    folder.mkdir(parents=True, exist_ok=True)
    for c in comparisons[:count]:
        # In words: μ is also the blocks' friction in these pictures' banners.
        status = {1.0: ("preferred", "not preferred"), 0.0: ("not preferred", "preferred")}.get(
            float(c.label), ("equally good", "equally good"))
        titles = (f"top, {status[0]} (label {c.label:.1f})", f"bottom, {status[1]}")
        images = [render_structure(e.replay(), title=title, dpi=80) for title, e in zip(titles, (c.first, c.second))]
        Image.fromarray(np.concatenate(images, axis=0)).save(folder / pair_picture_name(round, c.index))
    tracker.log_artifact(folder, "pairs")


@hydra.main(version_base="1.3", config_path="../conf", config_name="rlhf")
@refusing_bad_settings
def main(cfg: DictConfig) -> None:
    """Run (or continue) the RLHF loop and log everything to MLflow."""
    settings = check_before_work(cfg, "rlhf")  # the whole config, before any run or training exists
    run_dir = Path(HydraConfig.get().runtime.output_dir).resolve()
    check_resumed_config(cfg, run_dir)
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    counts = instantiate(cfg.schedule)
    query = instantiate(cfg.query)
    with building("reward_model"):
        size = ensemble_size(cfg, query)
        reward = make_reward_trainer(cfg, make_ensemble(cfg, size))
    cfg.reward_model.ensemble_size = size  # what null resolved to, in the run's parameters
    with building("agent"):
        agent = make_agent(cfg)
    loop_cfg = make_loop_config(cfg)
    feedback = open_feedback(cfg)  # a labelling page's port in use is refused here, before the run exists
    try:
        tracker = make_tracker(cfg, run_dir, entry_point="rlhf")
        with tracker.marking_failures():
            run(cfg, settings, run_dir, counts, query, reward, agent, loop_cfg, feedback, tracker)
    finally:
        feedback.close()


def open_feedback(cfg: DictConfig):
    """The feedback source of ``cfg.feedback``; a labelling page that cannot be served is a refused setting."""
    from hydra.errors import InstantiationException

    try:
        return instantiate(cfg.feedback)
    except InstantiationException as error:
        if not isinstance(error.__cause__, OSError):
            raise
        raise ConfigError("feedback.port", cfg.feedback.get("port"),
                          f"the labelling page cannot be served there ({error.__cause__.strerror or error.__cause__}); "
                          f"allowed: a free port, or 0 (any free one)") from error


def run(cfg, settings, run_dir: Path, counts, query, reward: RewardTrainer, agent, loop_cfg: RLHFConfig, feedback,
        tracker: MlflowRun) -> None:
    """The loop, its final evaluation and its artifacts, in the run ``tracker`` (which the caller marks FAILED
    or KILLED should anything here raise)."""
    tracker.log_params(flatten_config(OmegaConf.to_container(cfg, resolve=True)))
    tracker.log_params({"schedule.counts": counts})
    bar = None
    if cfg.progress:
        from tqdm import tqdm

        bar = tqdm(total=len(counts), unit="round", desc=cfg.name, dynamic_ncols=True)

    def on_round(k: int, metrics: dict, comparisons: list[Comparison]) -> None:
        if (run_dir / "preferences.jsonl").exists():  # a round may have had no query at all
            tracker.log_artifact(run_dir / "preferences.jsonl", "preferences")
        log_pairs(k, comparisons, tracker, run_dir / "pairs")
        log_preferences(tracker, loop.preferences.comparisons, loop_cfg.gamma, run_dir / "pairs")
        log_coefficients(tracker, run_dir / "charts", step=k)
        summary = (f"round {k}: {metrics['queries/total']} comparisons, cosine "
                   f"{metrics.get('reward/cosine_theta', float('nan')):.2f}, sampled return "
                   f"{metrics['policy/sampled_return']:.2f}, greedy success {metrics['policy/greedy_success']:.2f}")
        if bar is not None:
            bar.update(1)
            bar.set_postfix_str(summary.split(": ", 1)[1])
        log.info(summary)

    ensemble = reward.ensemble
    loop = RLHFLoop(agent, reward, query, feedback, counts, make_env_factory(cfg), loop_cfg, settings, run_dir,
                    tracker=tracker, seed=cfg.seed, on_round=on_round, should_stop=preemption.stop_requested)
    if loop.load_checkpoint():
        log.info("resuming %s at round %d", run_dir, loop.state.next_round)
        if bar is not None:
            bar.update(loop.state.next_round)
    try:
        try:
            loop.run()
        except TrainingStopped:  # a Slurm pre-emption, checkpointed (mid-round): the launcher requeues the job
            k = loop.state.next_round
            preemption.stopped(tracker, f"round {k}" if k < len(counts) else "the final training")
            return
        results = final_evaluation(agent.actor, make_protocols(cfg), settings, cfg.seed, loop_cfg.gamma, tracker,
                                   run_dir / "constructions", step=len(counts))
    finally:
        if bar is not None:
            bar.close()
    torch.save(ensemble.state_dict(), run_dir / "reward_model.pt")
    log_run_artifacts(tracker, run_dir, {"reward_model.pt": "reward_model", "preferences.jsonl": "preferences"})
    log_policy(tracker, agent.actor, settings, step=len(counts))
    if len(loop.preferences):
        log_reward_model(tracker, ensemble, loop.preferences.comparisons[-1].first, loop_cfg.gamma, step=len(counts))
        log_preference_dataset(tracker, loop.preferences.comparisons, loop_cfg.gamma)
    tracker.finish()
    w = ensemble.coefficients
    coefficients = "" if w is None else " w = (" + ", ".join(f"{v:.2f}" for v in w) + ");"
    labels = f"labels: {loop.labels_used} used, {loop.labels_missing} unanswered"
    warning = "" if loop.labels_used else (
        f"\nWARNING: no labels were used ({loop.labels_missing} queries unanswered): the reward was never fitted, "
        "and the policy learned from the reward models' initial reward")
    print(f"\n{cfg.name}: {len(loop.preferences)} comparisons, {loop.state.frames} transitions;{coefficients} "
          f"{summary_line(results)}; {labels}{warning}\nMLflow: {tracker.url_hint}")


if __name__ == "__main__":
    main()
