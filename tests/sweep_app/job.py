"""A stand-in for launch/train.py and launch/rlhf.py in sweep tests: make_tracker, one metric, no training.

Each job writes ``job.json`` into its folder: its process id, the state it found at its start (torch threads,
a fluent MLflow run) and its MLflow run id. It then leaves a fluent run open and an odd thread count
behind, as a careless job would, so that the next job in the same (reused) worker shows the reset.
"""

import json
import os
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig


@hydra.main(version_base="1.3", config_path="conf", config_name="job")
def main(cfg: DictConfig) -> None:
    import mlflow
    import torch

    from bridge.experiment import make_tracker

    found = {"pid": os.getpid(), "threads": torch.get_num_threads(), "fluent_run": mlflow.active_run() is not None}
    if cfg.fail_on_seed is not None and cfg.seed == cfg.fail_on_seed:
        raise RuntimeError(f"job with seed {cfg.seed} fails on purpose")
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    tracker = make_tracker(cfg, run_dir, entry_point="job")
    tracker.log_metrics({"final/return_mean": float(cfg.seed)}, step=0)
    tracker.finish()
    (run_dir / "job.json").write_text(json.dumps({**found, "run_id": tracker.run_id}))
    mlflow.set_tracking_uri(tracker.client.tracking_uri)
    mlflow.start_run(experiment_id=tracker.experiment_id, run_name="leaked fluent run")
    torch.set_num_threads(3)


if __name__ == "__main__":
    main()
