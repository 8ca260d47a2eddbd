"""Composing ``conf/`` as the entry points do, for the tests (the ``compose`` fixture of ``conftest.py`` returns
:func:`compose`; module-level code and Hypothesis strategies, which no fixture reaches, import it from here)."""

from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig, OmegaConf

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"


def compose(config_name: str = "rlhf", *overrides: str, debug: bool = False, hydra: bool = False) -> DictConfig:
    """The config ``conf/<config_name>.yaml`` with ``overrides``, checked against the schemas of
    ``bridge.configs`` as the entry points check it.

    Args:
        config_name: the primary config (the entry point: ``rlhf``, ``train``, ``simulate``, …); also the job's
            name, as Hydra names the job of ``launch/<config_name>.py``.
        debug: add ``+debug=<config_name>`` (``conf/debug/``, a run of seconds), after ``overrides``, so that it
            shrinks a preset they add too (a ``key=value`` among them still wins).
        hydra: also compose the ``hydra`` node (``return_hydra_config``) and make it the current job's
            (``HydraConfig``), so that ``${hydra:runtime.choices.x}`` resolves, as inside the job; :func:`job`
            gives what the task function sees, without that node.

    Raises:
        hydra.errors.HydraException, omegaconf.errors.OmegaConfBaseException: what Hydra raises for an
        override or a preset it refuses (ConfigCompositionException for a key no schema has).
    """
    import bridge.configs  # noqa: F401  (registers the structured configs every conf group names)
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.hydra_config import HydraConfig

    overrides = [*overrides, *([f"+debug={config_name}"] if debug else [])]
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF), job_name=config_name):
        cfg = hydra_compose(config_name, overrides=overrides, return_hydra_config=hydra)
    if hydra:
        HydraConfig.instance().set_config(cfg)
    return cfg


def job(cfg: DictConfig) -> DictConfig:
    """``cfg`` without its ``hydra`` node: what the task function sees."""
    return OmegaConf.masked_copy(cfg, [k for k in cfg if k != "hydra"])


def forget_hydra_config() -> None:
    """No current Hydra job any more (undoes ``compose(..., hydra=True)``)."""
    from hydra.core.hydra_config import HydraConfig

    HydraConfig.instance().cfg = None
