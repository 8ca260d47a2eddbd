"""Evaluate a finished or checkpointed run's policy with one protocol, on the task the run was trained on.

    python launch/evaluate.py run_dir=outputs/train/<name>                 # eval=heldout (the default)
    python launch/evaluate.py run_dir=outputs/rlhf/<name> eval=layouts
    python launch/evaluate.py run_dir=... eval=friction eval.frictions=[0.3,0.4,0.5]
    python launch/evaluate.py run_dir=... eval=beyond eval.grid_size=25 eval.gaps=[11,12]   # wider than training

Prints a per-gap table (success with its 95 % interval, distinct constructions, blocks, return), logs the same
figures into the run's MLflow run (``final/<protocol>/...``) and pictures of one success and one failure per
gap into its artifacts (``evaluation/<protocol>/``), under ``<run_dir>/evaluation/<protocol>/`` too.
"""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from bridge.checks import check_before_work, refusing_bad_settings
from bridge.agents.checkpoint import load_checkpoint
from bridge.experiment import log_pictures, make_agent, task_settings
from bridge.tracking import MlflowRun, resolve_tracking_uri
from bridge.tracking.run_folders import run_config


@hydra.main(version_base="1.3", config_path="../conf", config_name="evaluate")
@refusing_bad_settings
def main(cfg: DictConfig) -> None:
    """Load the run's policy, play the protocol's episodes, print and log the figures."""
    if OmegaConf.is_missing(cfg, "run_dir"):
        sys.exit("error: name the run to evaluate: python launch/evaluate.py run_dir=outputs/train/<name>")
    check_before_work(cfg, "evaluate")
    run_dir = Path(cfg.run_dir).resolve()
    try:
        run_cfg = run_config(run_dir)
    except FileNotFoundError as err:
        sys.exit(f"error: {err}")
    from bridge.agents.evaluate import policy_logits
    from bridge.agents.eval_protocols import format_results, protocol_metrics

    torch.set_num_threads(cfg.threads)
    settings = task_settings(run_cfg.sim)
    name = HydraConfig.get().runtime.choices["eval"]
    protocol = instantiate(cfg.eval)
    try:
        judged = protocol.judged_settings(settings).grid_size
    except ValueError as err:  # e.g. eval=beyond with a gap that does not fit its grid
        sys.exit(f"error: eval: {err}")
    if judged != settings.grid_size and OmegaConf.select(run_cfg, "agent.network.view_radius") is None:
        sys.exit(f"error: eval.grid_size={judged}: allowed: the run's grid, {settings.grid_size}; its agent reads the "
                 f"whole grid (only an egocentric agent, agent.network.view_radius, plays another)")
    agent = make_agent(run_cfg, device=cfg.device)
    state = load_checkpoint(run_dir / "checkpoint", agent)
    # Log at the run's last step so that these figures are what the run shows now (forward RL, RLHF).
    step = int((state.get("progress") or state.get("loop") or {}).get("frames", 0))
    seed = run_cfg.seed if cfg.seed is None else cfg.seed
    try:
        results = protocol.run(policy_logits(agent.actor), settings, seed, agent.cfg.gamma)
    except ValueError as err:  # e.g. eval=heldout on a task that holds nothing out
        sys.exit(f"error: {err}")
    print(f"{run_dir.name}, {agent.num_updates} updates:\n{format_results(name, results, protocol.gap_groups)}")
    folder = run_dir / "evaluation" / name
    if not cfg.mlflow:
        for condition, per_gap in results.items():
            _pictures(per_gap, None, folder, name, condition)
        return
    tracker = MlflowRun(run_cfg.mlflow.experiment, run_dir, resolve_tracking_uri(run_cfg.mlflow.tracking_uri))
    status = tracker.previous_status
    tracker.log_metrics(protocol_metrics(name, results, protocol.gap_groups), step=step)
    for condition, per_gap in results.items():
        _pictures(per_gap, tracker, folder, name, condition)
    # Put the run back as it was: a finished run stays finished, one still training stays running.
    tracker.finish(status) if status in ("FINISHED", "FAILED", "KILLED") else tracker.flush()
    print(f"MLflow: {tracker.url_hint}, metrics final/{name}/...")


def _pictures(per_gap, tracker, folder: Path, name: str, condition: str) -> None:
    prefix = "_".join(filter(None, (name, condition)))
    log_pictures(per_gap, tracker, folder, prefix=prefix, failures=True, artifact_path=f"evaluation/{name}")


if __name__ == "__main__":
    main()
