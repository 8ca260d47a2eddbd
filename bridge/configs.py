"""Structured configs: the schemas that Hydra checks every group of ``conf/`` against when it composes.

Importing this module registers them in Hydra's ConfigStore (the entry points import it, through
``bridge.experiment``, before they compose; tests through their ``compose`` fixture). Each YAML names its schema
first in its defaults list (``conf/sim/default.yaml``: ``- task_settings_schema``; ``conf/query/random.yaml``:
``- random_schema``), so a key the schema does not have, or a value of the wrong type, fails at composition with
the key's name, in a preset as on the command line. Values out of range are refused before any work, by
:mod:`bridge.checks`.

Two kinds of schema, one route each from config to code:

- a **component** (a query strategy, a feedback source, a reward model, an evaluation protocol, the query
  schedule) is built by ``hydra.utils.instantiate``; its schema is its constructor's signature, with ``_target_``;
- a **settings** block (``sim``, ``agent.network``, ``agent.sac``, ``reward_model.trainer``, ``rlhf``, ``train`` and
  ``final_train``) is a frozen dataclass of the package, built from the composed block (``SACConfig(**cfg.agent.sac)``;
  ``sim`` by :func:`task_settings`); its schema is that dataclass's fields, made mutable so that overrides can
  change them.
"""

from __future__ import annotations

import collections.abc
import dataclasses
import inspect
import pathlib
import types
import typing
from typing import Any, Callable, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from bridge.agents.eval_protocols import (BeyondProtocol, FrictionProtocol, HeldoutProtocol, LayoutsProtocol, ReportProtocol,
                                          SampledProtocol)
from bridge.agents.networks import NetworkSpec
from bridge.agents.sac import SACConfig
from bridge.agents.training import TrainConfig
from bridge.rlhf.loop_config import RLHFConfig
from bridge.rlhf.pool import PoolSettings
from bridge.rlhf.idrl import IDRLQuery
from bridge.rlhf.queries import DisagreementQuery, EntropyQuery, InfoGainQuery, OutcomeQuery, RandomQuery
from bridge.rlhf.reward_models import CNNRewardModel, LinearRewardModel
from bridge.rlhf.reward_only import RewardOnlyConfig
from bridge.rlhf.reward_training import RewardTraining
from bridge.rlhf.schedule import query_schedule
from bridge.rlhf.teachers import HumanFeedback, PersonLikeTeacher, SyntheticTeacher
from bridge.sim.settings import TaskSettings

_SCHEMAS: dict[type, type] = {}


def _field_type(hint: Any) -> Any:
    """What OmegaConf can check of a Python annotation: scalars, lists of scalars, optional ones, the package's
    settings dataclasses (as their schema); ``Any`` for the rest (a value the constructor then checks)."""
    if hint in (int, float, bool, str):
        return hint
    if hint is pathlib.Path:
        return str
    if dataclasses.is_dataclass(hint):
        return schema(hint)
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        dataclass_args = [a for a in args if dataclasses.is_dataclass(a)]
        if dataclass_args:  # ``dict | NetworkSpec | None``: the dataclass's keys, or null
            return Optional[schema(dataclass_args[0])]
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1:
            inner = _field_type(rest[0])
            return Optional[inner] if type(None) in args and inner is not Any else inner
        return Any
    if origin in (list, tuple, collections.abc.Sequence) and args:
        item = _field_type(args[0])
        return typing.List[item] if item in (int, float, bool, str) else Any
    return Any


def _default(value: Any) -> dataclasses.Field:
    if value is inspect.Parameter.empty or value is dataclasses.MISSING:
        return dataclasses.field(default="???")
    if dataclasses.is_dataclass(value):
        copy = dataclasses.asdict(value)
        return dataclasses.field(default_factory=lambda: schema(type(value))(**copy))
    if isinstance(value, (list, tuple)):
        return dataclasses.field(default_factory=lambda: list(value))
    return dataclasses.field(default=value)


def _field_default(field: dataclasses.Field) -> Any:
    if field.default is not dataclasses.MISSING:
        return field.default
    if field.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        return field.default_factory()  # type: ignore[misc]
    return dataclasses.MISSING


def schema(cls: type, exclude: tuple[str, ...] = ()) -> type:
    """A settings dataclass's fields as a mutable dataclass of the same name (nested dataclasses likewise).

    A frozen dataclass would make a read-only config, which Hydra's overrides could not change; the frozen
    object is built from the composed config instead.
    """
    if cls in _SCHEMAS and not exclude:
        return _SCHEMAS[cls]
    hints = typing.get_type_hints(cls)
    fields = [(f.name, _field_type(hints[f.name]), _default(_field_default(f)))
              for f in dataclasses.fields(cls) if f.name not in exclude]
    made = dataclasses.make_dataclass(cls.__name__, fields)
    if not exclude:
        _SCHEMAS[cls] = made
    return made


def target_schema(target: Callable, name: str | None = None, exclude: tuple[str, ...] = ("self",)) -> type:
    """The schema of a component: ``_target_`` and the keyword arguments of ``target``'s constructor (or of the
    function itself), with their defaults."""
    function = target.__init__ if inspect.isclass(target) else target
    hints = typing.get_type_hints(function)
    fields: list[tuple[str, Any, dataclasses.Field]] = [
        ("_target_", str, dataclasses.field(default=f"{target.__module__}.{target.__qualname__}"))]
    for parameter in inspect.signature(function).parameters.values():
        if parameter.name in exclude or parameter.kind in (parameter.VAR_POSITIONAL, parameter.VAR_KEYWORD):
            continue
        fields.append((parameter.name, _field_type(hints.get(parameter.name, Any)), _default(parameter.default)))
    return dataclasses.make_dataclass(name or target.__name__, fields)


@dataclasses.dataclass
class AgentSchema:
    """``conf/agent/*.yaml``: the SAC agent's name, networks and settings."""

    name: str = "???"
    network: schema(NetworkSpec) = dataclasses.field(default_factory=schema(NetworkSpec))  # type: ignore[valid-type]
    sac: schema(SACConfig) = dataclasses.field(default_factory=schema(SACConfig))  # type: ignore[valid-type]


def reward_model_schema(model: type) -> type:
    """``conf/reward_model/*.yaml``: how many models, the model (a component) and its training (settings)."""
    model_schema = target_schema(model, exclude=("self", "seed"))
    return dataclasses.make_dataclass(f"{model.__name__}Group", [
        ("ensemble_size", Optional[int], dataclasses.field(default=None)),
        ("model", model_schema, dataclasses.field(default_factory=model_schema)),
        ("trainer", schema(RewardTraining), dataclasses.field(default_factory=schema(RewardTraining)))])


@dataclasses.dataclass
class MlflowSchema:
    """The ``mlflow`` block of an entry point's config."""

    experiment: str = "bridge-rlhf"
    tracking_uri: Optional[str] = None


@dataclasses.dataclass
class SuiteSchema:
    """The ``suite`` block a tier of the benchmark suite sets (``conf/suite/``): its name, recorded with the run,
    and the groups of gaps its held-out figures are pooled over (the protocols read them)."""

    name: str = MISSING
    gap_groups: Any = MISSING


# group → schema name → node; each YAML of the group names one in its defaults list.
SCHEMAS: dict[str | None, dict[str, type]] = {
    "sim": {"task_settings_schema": schema(TaskSettings)},
    "agent": {"agent_schema": AgentSchema},
    "reward_model": {"linear_schema": reward_model_schema(LinearRewardModel),
                     "cnn_schema": reward_model_schema(CNNRewardModel)},
    "query": {f"{name}_schema": target_schema(cls) for name, cls in (
        ("random", RandomQuery), ("outcomes", OutcomeQuery), ("disagreement", DisagreementQuery),
        ("entropy", EntropyQuery), ("info_gain", InfoGainQuery), ("idrl", IDRLQuery))},
    "feedback": {f"{name}_schema": target_schema(cls) for name, cls in (
        ("synthetic", SyntheticTeacher), ("person", PersonLikeTeacher), ("human", HumanFeedback))},
    "eval": {f"{name}_schema": target_schema(cls) for name, cls in (
        ("report", ReportProtocol), ("sampled", SampledProtocol), ("heldout", HeldoutProtocol),
        ("layouts", LayoutsProtocol), ("friction", FrictionProtocol), ("beyond", BeyondProtocol))},
    "schedule": {"schedule_schema": target_schema(query_schedule, name="QuerySchedule")},
    # Blocks of the primary configs (rlhf.yaml: ``- rlhf_schema@rlhf``, ``- train_schema@final_train``).
    None: {"rlhf_schema": schema(RLHFConfig, exclude=("final",)), "train_schema": schema(TrainConfig),
           "mlflow_schema": MlflowSchema, "reward_only_schema": schema(RewardOnlyConfig),
           "pool_schema": schema(PoolSettings), "suite_schema": SuiteSchema},
}
for _group, _nodes in SCHEMAS.items():
    for _name, _node in _nodes.items():
        ConfigStore.instance().store(group=_group, name=_name, node=_node)


def task_settings(sim: DictConfig | dict) -> TaskSettings:
    """The task of a composed ``sim`` config (validated).

    Raises:
        ValueError: for a value outside its allowed range, naming the key.
    """
    values = OmegaConf.to_container(sim, resolve=True) if isinstance(sim, DictConfig) else dict(sim)
    return TaskSettings.from_dict(values)
