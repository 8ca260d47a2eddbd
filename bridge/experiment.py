"""From a composed Hydra config to the objects of a run: the top of the dependency graph.

Shared by the entry points in ``launch/`` so that each reads as a short, linear ``main``.
"""

from __future__ import annotations

from pathlib import Path

from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from bridge.agents.networks import NetworkSpec
from bridge.agents.sac import SACAgent, SACConfig
from bridge.sim.observation import NUM_PLANES
from bridge.tracking import MlflowRun, default_tracking_uri


def sim_settings(cfg: DictConfig) -> dict:
    """The task settings shared by training environments and evaluation episodes."""
    return {k: cfg.sim[k] for k in ("grid_size", "friction", "max_blocks", "gap_position")}


def make_agent(cfg: DictConfig) -> SACAgent:
    """The SAC agent of the chosen ``agent`` preset."""
    network = NetworkSpec(**cfg.agent.network)
    return SACAgent(NUM_PLANES, cfg.sim.grid_size + 1, network, SACConfig(**cfg.agent.sac))


def config_tags(cfg: DictConfig, entry_point: str) -> dict[str, str]:
    """Tags for every config group choice, the seed and the entry point (so runs compare in the UI)."""
    choices = {f"choice.{k}": str(v) for k, v in HydraConfig.get().runtime.choices.items()
               if not k.startswith("hydra")}
    return {**choices, "seed": str(cfg.seed), "entry_point": entry_point}


def make_tracker(cfg: DictConfig, run_dir: Path, entry_point: str) -> MlflowRun:
    """The job's MLflow run (continued if ``run_dir`` already has one)."""
    uri = cfg.mlflow.tracking_uri or default_tracking_uri(Path("outputs").resolve())
    return MlflowRun(cfg.mlflow.experiment, run_dir, uri, run_name=cfg.name, tags=config_tags(cfg, entry_point))


def log_pictures(results: dict, tracker: MlflowRun, folder: Path, prefix: str = "greedy") -> None:
    """A PNG and a GIF of one construction per gap (``results``: gap → GapEvaluation), as artifacts."""
    from bridge.sim.render import render_episode, render_structure

    folder.mkdir(parents=True, exist_ok=True)
    for gap, result in results.items():
        if result.example is not None:
            render_structure(result.example, folder / f"{prefix}_gap{gap}.png", title=f"{prefix}, gap {gap}")
            render_episode(result.example, folder / f"{prefix}_gap{gap}.gif")
    tracker.log_artifact(folder, "constructions")
