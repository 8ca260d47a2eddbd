"""The reward-only mode: learn a reward from a recorded pool of episodes, no policy, judged exactly at each budget.

    python launch/reward_only.py                                # linear reward, random queries, θ*'s labels
    python launch/reward_only.py query=idrl reward_model=cnn_small seed=3
    python launch/reward_only.py -m +experiment=reward_study     # the query strategies' study (one parent run)
    python launch/report.py --parent outputs/reward_only-sweeps/<time> --out <dir>   # its figure and tests

Rerunning the same command continues the run in ``outputs/reward_only/<name>`` at the increment it was in, from
the pool it recorded.
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from bridge.agents.training import TrainingStopped
from bridge.checks import building, check_before_work, refusing_bad_settings
from bridge.cluster import preemption
from bridge.experiment import (check_resumed_config, ensemble_size, log_run_artifacts, make_ensemble, make_pool,
                               make_reward_trainer, make_tracker)
from bridge.rlhf.pool import POOL_FILE, pool_statistics
from bridge.rlhf.reward_only import RewardOnlyConfig, RewardOnlyRun
from bridge.tracking import flatten_config

log = logging.getLogger("reward_only")


@hydra.main(version_base="1.3", config_path="../conf", config_name="reward_only")
@refusing_bad_settings
def main(cfg: DictConfig) -> None:
    """Run (or continue) the reward-only mode and log it to MLflow."""
    settings = check_before_work(cfg, "reward_only")  # the whole config, before any run or pool exists
    run_dir = Path(HydraConfig.get().runtime.output_dir).resolve()
    check_resumed_config(cfg, run_dir)
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    query = instantiate(cfg.query)
    with building("reward_model"):
        size = ensemble_size(cfg, query)
        reward = make_reward_trainer(cfg, make_ensemble(cfg, size))
    cfg.reward_model.ensemble_size = size  # what null resolved to, in the run's parameters
    feedback = instantiate(cfg.feedback)
    tracker = make_tracker(cfg, run_dir, entry_point="reward_only")
    with tracker.marking_failures():
        tracker.log_params(flatten_config(OmegaConf.to_container(cfg, resolve=True)))
        pool = make_pool(cfg, settings, run_dir)
        tracker.log_metrics(pool_statistics(pool), step=0)
        study_cfg = RewardOnlyConfig(**cfg.reward_only)
        bar = None
        if cfg.progress:
            from tqdm import tqdm

            bar = tqdm(total=study_cfg.budgets[-1], unit="label", desc=cfg.name, dynamic_ncols=True)

        def on_increment(k: int, metrics: dict) -> None:
            if bar is not None:
                bar.update(int(metrics["queries/total"]) - bar.n)
                if "reward_exact/heldout_success" in metrics or "reward_exact/train_success" in metrics:
                    part = "heldout" if "reward_exact/heldout_success" in metrics else "train"
                    bar.set_postfix_str(f"{part} exact success {metrics[f'reward_exact/{part}_success']:.2f}")

        study = RewardOnlyRun(pool, query, feedback, reward, study_cfg, settings, run_dir, tracker=tracker,
                              seed=cfg.seed, should_stop=preemption.stop_requested, on_increment=on_increment)
        if study.load_checkpoint():
            log.info("resuming %s at increment %d (%d labels)", run_dir, study.next_increment, study.labels_used)
        try:
            study.run()
        except TrainingStopped:  # a Slurm pre-emption between increments, checkpointed: requeued, it resumes
            preemption.stopped(tracker, f"increment {study.next_increment}")
            return
        finally:
            if bar is not None:
                bar.close()
        torch.save(reward.ensemble.state_dict(), run_dir / "reward_model.pt")
        log_run_artifacts(tracker, run_dir, {"reward_model.pt": "reward_model", "preferences.jsonl": "preferences",
                                             POOL_FILE: "pool"})
        tracker.finish()
    print(f"\n{cfg.name}: {study.labels_used} labels from a pool of {len(pool)} episodes\n"
          + judged_table(study.judgements) + f"\nMLflow: {tracker.url_hint}")


def judged_table(judgements: dict[int, dict[str, float]]) -> str:
    """Labels → the judge's success and regret per part (the means over gaps), one line a budget."""
    parts = [p for p in ("train", "heldout") if any(f"reward_exact/{p}_success" in m for m in judgements.values())]
    lines = ["labels  " + "  ".join(f"{part} success  {part} regret" for part in parts)]
    for labels, metrics in sorted(judgements.items()):
        cells = [f"{metrics.get(f'reward_exact/{part}_{name}', float('nan')):>{len(part) + 8}.2f}"
                 for part in parts for name in ("success", "regret")]
        lines.append(f"{labels:>6}  " + "  ".join(cells))
    return "\n".join(lines)


if __name__ == "__main__":
    main()
