"""The agent presets of ``conf/agent/``, composed as the benchmarks time them."""

from __future__ import annotations

from pathlib import Path

from hydra import compose, initialize_config_dir

import bridge.configs  # noqa: F401  (registers the sim schema that conf/sim is checked against)
from bridge.agents.networks import NetworkSpec
from bridge.agents.sac import SACConfig

CONF = Path(__file__).resolve().parents[2] / "conf"


def preset(name: str) -> tuple[NetworkSpec, SACConfig]:
    """The network and SAC settings of ``conf/agent/<name>.yaml``."""
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF)):
        cfg = compose("train", overrides=[f"agent={name}"])
    return NetworkSpec(**cfg.agent.network), SACConfig(**cfg.agent.sac)
