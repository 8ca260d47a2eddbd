"""Structured configs: the schemas that Hydra checks ``conf/`` against when it composes.

Importing this module registers them in Hydra's ConfigStore (the launchers and tests import it before they
compose). ``conf/sim/default.yaml`` names ``task_settings_schema`` first in its defaults list, so a key that
:class:`~bridge.sim.TaskSettings` does not have, or a value of the wrong type, fails at composition with the
key's name; values out of range fail when :func:`task_settings` builds the object.
"""

from __future__ import annotations

import dataclasses
import typing

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

from bridge.sim.settings import TaskSettings


def _schema(cls: type) -> type:
    """``cls``'s fields as a mutable dataclass of the same name.

    A frozen dataclass would make a read-only config, which Hydra's overrides could not change; the frozen
    object is built from the composed config instead.
    """
    hints = typing.get_type_hints(cls)
    fields = [(f.name, hints[f.name], dataclasses.field(default=f.default)) for f in dataclasses.fields(cls)]
    return dataclasses.make_dataclass(cls.__name__, fields)


ConfigStore.instance().store(group="sim", name="task_settings_schema", node=_schema(TaskSettings))


def task_settings(sim: DictConfig | dict) -> TaskSettings:
    """The task of a composed ``sim`` config (validated).

    Raises:
        ValueError: for a value outside its allowed range, naming the key.
    """
    values = OmegaConf.to_container(sim, resolve=True) if isinstance(sim, DictConfig) else dict(sim)
    return TaskSettings.from_dict(values)
