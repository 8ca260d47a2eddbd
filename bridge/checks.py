"""Settings checked before any work: every composed value in range, every group consistent with the others.

Every entry point of ``launch/`` calls :func:`check_before_work` on its composed config before it creates an
MLflow run or starts training, and is wrapped in :func:`refusing_bad_settings`, which prints a refused setting as
one line (``error: agent.sac.gamma=2: allowed: a number in (0, 1]``) and exits with status 2, without a
traceback. Three layers, each naming the key:

- :data:`bridge.rules.RULES`: the range and type of every numeric or enumerated key of every group (``fnmatch`` patterns over
  the dotted keys of the composed config, so ``final_eval.*.episodes_per_gap`` covers every protocol);
- the objects the job is about to build, built once here (task settings, query strategy, schedule, evaluation
  protocols with their tasks), their ``ValueError`` turned into a refusal of the key they were built from;
- contradictions between groups (:func:`check_contradictions`): a protocol that needs a held-out part of a task
  that holds nothing out, a setting an entry point does not use.
"""

from __future__ import annotations

import contextlib
import fnmatch
import functools
import re
import sys
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

from omegaconf import DictConfig, OmegaConf

from bridge.rules import ENTRY_RULES, RULES, Rule, is_whole, shown

EXIT_STATUS = 2  # a refused setting (as argparse's usage errors)


class ConfigError(ValueError):
    """A setting refused before any work: its key, its value and what is allowed."""

    def __init__(self, key: str, value: Any, allowed: str, message: str | None = None):
        self.key, self.value, self.allowed = key, value, allowed
        super().__init__(message or f"{key}={shown(value)}: {allowed}")


def flat_items(config: Mapping[str, Any], prefix: str = "") -> Iterator[tuple[str, Any]]:
    """``(dotted key, value)`` of every leaf of a nested mapping (lists are leaves)."""
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            yield from flat_items(value, name + ".")
        else:
            yield name, value


def check_values(cfg: DictConfig | Mapping[str, Any], rules: Mapping[str, Rule] = RULES) -> None:
    """Refuse the first value outside its :data:`bridge.rules.RULES` range.

    Raises:
        ConfigError: naming the key, its value and what is allowed.
    """
    values = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else cfg
    for key, value in flat_items(values):
        if key.startswith("hydra."):
            continue
        for pattern, rule in rules.items():
            if fnmatch.fnmatchcase(key, pattern) and not rule.accepts(value):
                raise ConfigError(key, value, f"allowed: {rule.allowed}")


@contextlib.contextmanager
def building(key: str, value: Any = "…") -> Iterator[None]:
    """Turn a ``ValueError`` or ``TypeError`` raised while building from ``key`` into a refusal of it (a message
    that already starts with a key, ``sim.friction must be …``, is kept as it is)."""
    try:
        yield
    except ConfigError:
        raise
    except Exception as error:
        from hydra.errors import InstantiationException

        cause = error.__cause__ if isinstance(error, InstantiationException) and error.__cause__ else error
        if not isinstance(cause, (ValueError, TypeError)):
            raise
        message = str(cause).splitlines()[0] if str(cause) else type(cause).__name__
        # A message that names its key already ("sim.friction must be …", "device=tpu is not …") is kept as it is.
        named = re.match(r"([a-z_]+(?:\.[a-z_]+)+) (?:must|is) |([a-z_]+(?:\.[a-z_]+)*)=", message)
        if named:
            raise ConfigError(named.group(1) or named.group(2), None, message, message=message) from error
        raise ConfigError(key, value, message) from error


def check_networks(cfg: DictConfig, grid_size: int) -> None:
    """Refuse a network the task's planes cannot feed: more 3×3 convolutions than the ``grid_size + 1``-wide planes
    take (each shrinks them by 2), an egocentric window wider than the grid, a reward model on another grid."""
    for group in ("agent.network", "reward_model.model.network"):
        network = OmegaConf.select(cfg, group, default=None)
        if network is None:
            continue
        conv, radius = network.get("conv_layers"), network.get("view_radius")
        if is_whole(conv) and conv > grid_size // 2:
            raise ConfigError(f"{group}.conv_layers", conv,
                              f"allowed: an integer in [0, {grid_size // 2}] on sim.grid_size={grid_size} (each 3×3 "
                              f"convolution shrinks the {grid_size + 1}-wide planes by 2)")
        if is_whole(radius) and radius > grid_size:
            raise ConfigError(f"{group}.view_radius", radius,
                              f"allowed: null or an integer in [1, {grid_size}] on sim.grid_size={grid_size} (a "
                              f"radius of the planes' side less 1 sees all of them from anywhere)")
    absent = object()  # a null grid_size is refused, an absent one (the linear model's) is not
    model_grid = OmegaConf.select(cfg, "reward_model.model.grid_size", default=absent)
    if model_grid is not absent and not (is_whole(model_grid) and model_grid == grid_size):
        raise ConfigError("reward_model.model.grid_size", model_grid,
                          f"allowed: the task's grid, sim.grid_size={grid_size} (the default, ${{sim.grid_size}})")


def check_contradictions(cfg: DictConfig, entry_point: str, settings=None) -> None:
    """Refuse settings that are each in range but do not go together (or that ``entry_point`` would ignore)."""
    sim = cfg.get("sim")
    if entry_point == "solve" and sim is not None and sim.get("friction_range") is not None:
        raise ConfigError("sim.friction_range", sim.friction_range,
                          "solve.py solves one μ, sim.friction; solve each μ of the range with sim.friction=<μ> "
                          "(or -m sim.friction=0.3,0.4,0.5)")
    gaps = cfg.get("gaps")  # launch/solve.py's and launch/towers_map.py's own
    if settings is not None and gaps is not None and any(not 1 <= g <= settings.grid_size - 2 for g in gaps):
        raise ConfigError("gaps", list(gaps), f"allowed: gaps in 1..{settings.grid_size - 2} on sim.grid_size="
                                              f"{settings.grid_size} (both supports must fit in the grid)")
    protocols = cfg.get("final_eval") or {}
    if settings is None or not protocols:
        return
    import numpy as np
    from hydra.utils import instantiate

    from bridge.sim.distribution import task_distribution

    distribution = task_distribution(settings)
    for name, spec in protocols.items():
        if spec is None:
            continue
        if "_target_" not in spec:  # a preset's setting of a protocol the command line dropped
            raise ConfigError(f"final_eval.{name}", shown(dict(spec)),
                              f"no protocol (no eval@final_eval.{name} selected); allowed: a protocol of conf/eval/, "
                              f"+eval@final_eval.{name}=<protocol>, or none, without the preset's settings of it")
        with building(f"final_eval.{name}", spec.get("_target_", "").rsplit(".", 1)[-1]):
            protocol = instantiate(spec)
            judged = protocol.judged_settings(settings)
        if judged.grid_size != settings.grid_size and OmegaConf.select(cfg, "agent.network.view_radius") is None:
            raise ConfigError(f"final_eval.{name}.grid_size", judged.grid_size,
                              f"allowed: the training grid, sim.grid_size={settings.grid_size}, for a network that "
                              f"reads the whole grid; another grid needs agent=egocentric (agent.network.view_radius)")
        try:
            protocol.tasks(distribution, np.random.default_rng(0))
        except ValueError as error:
            if str(error).startswith("gap_groups "):  # groups that do not split the task's gaps
                raise ConfigError(f"final_eval.{name}.gap_groups", OmegaConf.to_object(spec.gap_groups),
                                  str(error).removeprefix("gap_groups ")) from error
            if "held-out" not in str(error):
                raise ConfigError(f"final_eval.{name}", type(protocol).__name__, str(error)) from error
            raise ConfigError(f"final_eval.{name}", "heldout",
                              f"the task holds nothing out (sim.heldout_fraction={settings.heldout_fraction:g} "
                              f"holds layouts out only with sim.gap_position=random, and μ only with a "
                              f"sim.friction_range; now sim.gap_position={settings.gap_position}, "
                              f"sim.friction_range={shown(settings.friction_range)})") from error


def check_preset(cfg: DictConfig, entry_point: str) -> None:
    """Refuse a preset written for another entry point (it would compose, and run the wrong experiment).

    Raises:
        ConfigError: when the config's ``entry_point`` key (set by the ``experiment`` presets) names another one.
    """
    expected = cfg.get("entry_point")
    if expected is not None and expected != entry_point:
        from hydra.core.hydra_config import HydraConfig

        preset = HydraConfig.get().runtime.choices.get("experiment") if HydraConfig.initialized() else expected
        raise ConfigError("+experiment", preset, f"a preset for launch/{expected}.py, not launch/{entry_point}.py")


SUITE_FOLDER = Path(__file__).resolve().parents[1] / "conf" / "suite"
# What makes a suite tier's task family (its gaps may be narrowed: +debug=…, sim.gaps=…, and its gap groups pool
# the gaps played) and how its held-out part is judged.
TIER_KEYS = ("sim.grid_size", "sim.friction", "sim.friction_range", "sim.max_blocks", "sim.gap_position",
             "sim.heldout_fraction", "sim.split_seed", "final_eval.heldout.heldout_mu", "final_eval.heldout.gap_groups")


def check_suite(cfg: DictConfig) -> None:
    """Refuse a tier of the benchmark suite (``+suite=<tier>``) whose task a preset composed after it changed
    (``+suite=wide +experiment=general`` would train on ``general``'s split and call it ``wide``); a key set on the
    command line is the user's own change and is not refused."""
    name = OmegaConf.select(cfg, "suite.name")
    path = SUITE_FOLDER / f"{name}.yaml"
    if not name or not path.exists():  # no tier, or one of another search path
        return
    from hydra.core.hydra_config import HydraConfig

    tier = OmegaConf.load(path)
    given = ({o.split("=", 1)[0].lstrip("+~") for o in HydraConfig.get().overrides.task}
             if HydraConfig.initialized() else set())
    for key in TIER_KEYS:
        wanted = OmegaConf.select(tier, key, default="absent", throw_on_resolution_failure=False)
        if wanted == "absent" or key in given:
            continue
        if key.endswith("gap_groups"):  # the tier's groups, as the command line may have changed them
            wanted = OmegaConf.select(cfg, "suite.gap_groups")
        wanted = OmegaConf.to_object(wanted) if OmegaConf.is_config(wanted) else wanted
        found = OmegaConf.select(cfg, key, default=None)
        found = OmegaConf.to_object(found) if OmegaConf.is_config(found) else found
        if found != wanted:
            raise ConfigError(key, found, f"allowed: {shown(wanted)}, as +suite={name} sets it; a preset after "
                                          f"+suite on the command line changed it (put +suite={name} after "
                                          f"+experiment=…, before +debug=…)")


def check_before_work(cfg: DictConfig, entry_point: str):
    """Every check of this module on a composed config of ``entry_point`` (``rlhf``, ``train``, ``solve``, …).

    Returns:
        the task settings of ``cfg.sim`` (``None`` without one), built and validated.

    Raises:
        ConfigError: the first refused setting.
    """
    check_preset(cfg, entry_point)
    check_suite(cfg)
    check_values(cfg, {**RULES, **ENTRY_RULES.get(entry_point, {})})
    if isinstance(cfg.get("device"), str):
        from bridge.devices import resolve_device

        with building("device", cfg.device):
            resolve_device(cfg.device)
    settings = None
    if cfg.get("sim") is not None:
        from bridge.configs import task_settings

        with building("sim", None):
            settings = task_settings(cfg.sim)
        check_networks(cfg, settings.grid_size)
    if cfg.get("schedule") is not None:
        from hydra.utils import instantiate

        with building("schedule.kind", cfg.schedule.kind):
            instantiate(cfg.schedule)
    if cfg.get("query") is not None:
        from hydra.utils import instantiate

        with building("query", cfg.query.get("_target_", "").rsplit(".", 1)[-1]):
            query = instantiate(cfg.query)
        if cfg.get("reward_model") is not None:
            from bridge.rlhf.queries import ensemble_size

            requested = cfg.reward_model.get("ensemble_size")
            with building("reward_model.ensemble_size", requested):
                size = ensemble_size(requested, query)
            bonus = OmegaConf.select(cfg, "rlhf.exploration_bonus", default=None)
            if bonus is not None:  # RUNE's bonus is the members' disagreement
                from bridge.rlhf.exploration import check_ensemble

                with building("reward_model.ensemble_size", requested):
                    check_ensemble(bonus, size, shown=None if requested is not None else "null")
    if cfg.get("reward_model") is not None and cfg.reward_model.get("trainer") is not None:
        from bridge.rlhf.reward_training import RewardTraining

        with building("reward_model.trainer", None):
            RewardTraining(**cfg.reward_model.trainer)
    for block in ("train", "final_train"):
        node = cfg.get(block)
        if node is not None and node.get("total_frames", 0) is None and node.get("total_episodes") is None:
            raise ConfigError(f"{block}.total_frames", None, f"allowed: null only with a {block}.total_episodes "
                                                              f"(the training would never end)")
    if entry_point == "rlhf" and cfg.get("rlhf") is not None:
        from bridge.agents.training import TrainConfig
        from bridge.rlhf.loop_config import RLHFConfig

        with building("final_train", None):
            final = TrainConfig(**cfg.final_train)
        with building("rlhf", None):
            RLHFConfig(**cfg.rlhf, final=final)
    if entry_point == "train" and cfg.get("train") is not None:
        from bridge.agents.training import TrainConfig

        with building("train", None):
            TrainConfig(**cfg.train)
    if entry_point == "reward_only":
        check_reward_only(cfg)
    check_contradictions(cfg, entry_point, settings)
    return settings


def check_reward_only(cfg: DictConfig) -> None:
    """The reward-only mode's blocks, and what it cannot do: a fit that forgets labels, a person to wait for."""
    from bridge.rlhf.pool import PoolSettings
    from bridge.rlhf.reward_only import RewardOnlyConfig

    with building("reward_only", None):
        settings = RewardOnlyConfig(**cfg.reward_only)
    with building("pool", None):
        PoolSettings(**cfg.pool)
    buffer = cfg.reward_model.trainer.buffer
    if buffer < settings.budgets[-1]:
        raise ConfigError("reward_model.trainer.buffer", buffer,
                          f"allowed: ≥ the last of reward_only.budgets ({settings.budgets[-1]}), so that the reward "
                          f"judged at a budget is fitted on all its labels")
    feedback = cfg.feedback.get("_target_", "").rsplit(".", 1)[-1]
    if feedback == "HumanFeedback":
        raise ConfigError("feedback", "human", "allowed: synthetic or person in the reward-only mode, which asks "
                                               "between fits and waits for no one (launch/rlhf.py feedback=human "
                                               "asks a person)")


def refusing_bad_settings(main: Callable) -> Callable:
    """Wrap an entry point: a :class:`ConfigError` is printed as ``error: <key>=<value>: <allowed>`` (one line,
    no traceback) and the process exits with status :data:`EXIT_STATUS`."""

    @functools.wraps(main)
    def wrapped(*args, **kwargs):
        try:
            return main(*args, **kwargs)
        except ConfigError as error:
            print(f"error: {error}", file=sys.stderr, flush=True)
            sys.exit(EXIT_STATUS)

    return wrapped
