"""A job's run folder read back (what ``launch/train.py`` or ``launch/rlhf.py`` wrote under ``outputs/``): the config
it was started with, and, for an RLHF run, where its last checkpoint stands.
"""

from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from bridge.rules import RENAMED_SETTINGS


def run_config(run_dir: Path) -> DictConfig:
    """The composed config a run was started with (``.hydra/config.yaml``), in today's key names.

    Raises:
        FileNotFoundError: naming what is missing, when ``run_dir`` is not a run folder with a checkpoint.
    """
    if not run_dir.is_dir():
        raise FileNotFoundError(f"no run folder {run_dir}")
    config = run_dir / ".hydra" / "config.yaml"
    if not config.is_file():
        raise FileNotFoundError(f"{run_dir} has no .hydra/config.yaml: run_dir must be a folder that "
                                f"launch/train.py or launch/rlhf.py wrote (e.g. outputs/train/<name>)")
    if not any((run_dir / name / "checkpoint.pt").is_file() for name in ("checkpoint", "checkpoint.old")):
        raise FileNotFoundError(f"{run_dir} has no checkpoint (checkpoint/checkpoint.pt) yet: nothing to evaluate")
    cfg = OmegaConf.load(config)
    absent = object()
    for old, new in RENAMED_SETTINGS.items():
        value = OmegaConf.select(cfg, old, default=absent)
        if value is absent:
            continue
        parent, _, leaf = old.rpartition(".")
        del OmegaConf.select(cfg, parent)[leaf]
        if value is not None or OmegaConf.select(cfg, new, default=None) is None:
            OmegaConf.update(cfg, new, value, force_add=True)
    model = OmegaConf.select(cfg, "reward_model.model._target_", default="") or ""
    if model.endswith("CNNRewardModel") and OmegaConf.select(cfg, "reward_model.trainer.optimizer") is None:
        OmegaConf.update(cfg, "reward_model.trainer.optimizer", "nadam", force_add=True)  # the CNN's, before the key
    if "final_train" in cfg and "rlhf" in cfg:  # the final training's keys the old names had fixed
        for key, value in {"total_frames": None, "frames_per_batch": 64, "success_window": 100,
                           "checkpoint_every": cfg.rlhf.get("checkpoint_every", 10_000)}.items():
            cfg.final_train.setdefault(key, value)
    return cfg


def checkpoint_stage(loop: dict, rounds: int) -> str:
    """Where an unfinished run's last checkpoint stands, in words (``loop``: the loop's saved state)."""
    stopped, frames = loop.get("stopped"), loop["frames"]
    if loop.get("finished"):
        where = f"after its {rounds} rounds and its final training"
    elif stopped is None:
        where = f"after {loop['next_round']} of {rounds} rounds"
    else:
        stage = "the final training" if stopped["stage"] >= rounds else f"round {stopped['stage']}'s policy training"
        where = f"{stopped['progress']['episodes']} episodes into {stage} ({rounds} rounds)"
        frames += stopped["progress"]["frames"]
    return f"the reward and policy of its last checkpoint, {where}, {frames} transitions"
