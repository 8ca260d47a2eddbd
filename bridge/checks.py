"""Settings checked before any work: every composed value in range, every group consistent with the others.

Every entry point of ``launch/`` calls :func:`check_before_work` on its composed config before it creates an
MLflow run or starts training, and is wrapped in :func:`refusing_bad_settings`, which prints a refused setting as
one line (``error: agent.sac.gamma=2: allowed: a number in (0, 1]``) and exits with status 2, without a
traceback. Three layers, each naming the key:

- :data:`RULES`: the range and type of every numeric or enumerated key of every group (``fnmatch`` patterns over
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
import math
import re
import sys
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Mapping, Sequence

from omegaconf import DictConfig, OmegaConf

EXIT_STATUS = 2  # a refused setting (as argparse's usage errors)


class ConfigError(ValueError):
    """A setting refused before any work: its key, its value and what is allowed."""

    def __init__(self, key: str, value: Any, allowed: str, message: str | None = None):
        self.key, self.value, self.allowed = key, value, allowed
        super().__init__(message or f"{key}={_show(value)}: {allowed}")


def _show(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    return str(list(value)) if isinstance(value, (list, tuple)) else str(value)


@dataclass(frozen=True)
class Rule:
    """What one key accepts: ``accepts(value)`` and the words that say it (``allowed``)."""

    accepts: Callable[[Any], bool]
    allowed: str


INT64 = 2**63  # torch and numpy hold integers in 64 bits: a larger one overflows where it is used ("Overflow when …")


def _number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) \
        and (isinstance(value, float) or -INT64 <= value < INT64)


def _whole(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and -INT64 <= value < INT64


def whole(low: int = 0, high: int | None = None, optional: bool = False) -> Rule:
    """An integer in ``[low, high]`` (``null`` too if ``optional``)."""
    words = f"an integer ≥ {low}" if high is None else f"an integer in [{low}, {high}]"
    return Rule(lambda v: (optional and v is None) or (_whole(v) and v >= low and (high is None or v <= high)),
                words + (" or null" if optional else ""))


def number(low: float | None = None, high: float | None = None, low_open: bool = False, high_open: bool = False,
           optional: bool = False) -> Rule:
    """A finite number between ``low`` and ``high`` (each bound closed unless ``*_open``; ``None``: unbounded)."""

    def accepts(v: Any) -> bool:
        if optional and v is None:
            return True
        if not _number(v):
            return False
        above = low is None or (v > low if low_open else v >= low)
        below = high is None or (v < high if high_open else v <= high)
        return above and below

    if low is not None and high is not None:
        words = f"a number in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
    elif low is not None:
        words = f"a number {'>' if low_open else '≥'} {low:g}"
    else:
        words = "a finite number"
    return Rule(accepts, words + (" or null" if optional else ""))


def choice(*options: Any) -> Rule:
    return Rule(lambda v: v in options, "one of " + ", ".join(_show(o) for o in options))


def boolean() -> Rule:
    return Rule(lambda v: isinstance(v, bool), "true or false")


def text(optional: bool = False) -> Rule:
    """A non-empty string: a folder, a token (``null`` too if ``optional``)."""
    return Rule(lambda v: (optional and v is None) or (isinstance(v, str) and v.strip() != ""),
                "a non-empty string" + (" or null" if optional else ""))


def either(*rules: Rule) -> Rule:
    """What any of ``rules`` accepts (``a number in [-1000, 1000] or null, or lowest_reward``)."""
    return Rule(lambda v: any(rule.accepts(v) for rule in rules), ", or ".join(rule.allowed for rule in rules))


def list_of(rule: Rule, non_empty: bool = True) -> Rule:
    """A list whose every item ``rule`` accepts (``[1, 2]``; a bare ``3`` is not a list)."""
    items = rule.allowed.replace("an integer", "integers", 1).replace("a number", "numbers", 1)
    return Rule(lambda v: isinstance(v, (list, tuple)) and (len(v) > 0 or not non_empty)
                and all(rule.accepts(x) for x in v), f"a {'non-empty ' if non_empty else ''}list of {items}, e.g. [1, 2]")


PROBABILITY = number(0, 1)
POSITIVE = number(0, low_open=True)
SHARE = number(0, 1, low_open=True)  # a fraction that must be above 0: a success threshold, a discount
# The RLHF loop's discount (${agent.sac.gamma} by default): below 0.01 returns differ by less than the teachers'
# tie (1e-9), every random pair is a tie, and the loop waits forever for the strict preferences of its held-out pairs.
DISCOUNT = number(0.01, 1)
COUNT = whole(1)
PORT = whole(0, 65535)
SEED = whole(0, 2**32 - 1)  # numpy's and torch's; the loop's round seeds (seed·1 000 003 + round) stay in 64 bits
# Sizes that allocate: generous ceilings (the report's networks are 64 wide), below which the objects build.
CHANNELS, WIDTH, LAYERS, ENSEMBLE = whole(1, 1024), whole(1, 4096), whole(0, 16), whole(1, 100)
# Learning rates and weight decays above 1 drive float32 parameters to inf (NaN probabilities, "cannot be converted
# to type float without overflow"); so do μ and rewards of no physical size (μ above about 1 never slides).
RATE, DECAY, FRICTION = number(0, 1, low_open=True), number(0, 1), number(0, 10, low_open=True)
NULL = Rule(lambda v: v is None, "null")
# MLflow's stores: a database or a server (its file store refuses to open: "in maintenance mode").
TRACKING_URI = Rule(lambda v: v is None or (isinstance(v, str) and re.match(
    r"(sqlite|postgresql|mysql|mssql)(\+\w+)?://|https?://|databricks", v) is not None),
    "null ($MLFLOW_TRACKING_URI, else sqlite:///outputs/mlflow.db), or a database or server: sqlite:///<file>, "
    "postgresql://…, http(s)://…")

# Keys of every entry point's composed config (dotted, ``fnmatch`` patterns); a key absent from a config is skipped.
RULES: dict[str, Rule] = {
    "seed": SEED, "envs": whole(1, 4096), "threads": whole(1, 1024), "episodes": COUNT, "port": PORT,
    "mlflow.tracking_uri": TRACKING_URI, "run_dir": text(), "resume": text(optional=True), "out": text(optional=True),
    "token": text(optional=True),
    "progress": boolean(), "pictures": boolean(),
    "train.total_frames": COUNT, "train.frames_per_batch": COUNT, "train.eval_every": whole(0),  # 0: at the end only
    "train.total_episodes": whole(1, optional=True),
    "train.eval_episodes": COUNT, "train.checkpoint_every": COUNT, "train.stop_at_success": number(0, 1, True, False, True),
    "train.patience": whole(1, optional=True), "train.success_window": COUNT,
    "reward": choice("linear", "modular"),
    "rlhf.policy_episodes": whole(0), "rlhf.reward_epochs": whole(0), "rlhf.reward_batch_size": COUNT,
    "rlhf.reward_buffer": COUNT, "rlhf.reward_init": choice("continue", "fresh"), "rlhf.relabel": boolean(),
    "rlhf.final_episodes": whole(0), "rlhf.final_policy": choice("continue", "fresh"),
    "rlhf.final_stop_at_success": number(0, 1, True, False, True), "rlhf.final_eval_every": whole(0),
    "rlhf.final_probe_episodes": COUNT, "rlhf.final_patience": whole(1, optional=True),
    "rlhf.checkpoint_every": COUNT, "rlhf.eval_episodes": COUNT, "rlhf.heldout_pairs": whole(0), "rlhf.gamma": DISCOUNT,
    "agent.sac.gamma": SHARE, "agent.sac.batch_size": whole(1, 65536), "agent.sac.lr": RATE,
    "agent.sac.weight_decay": DECAY,
    "agent.sac.tau": SHARE, "agent.sac.alpha_init": number(0, 100, low_open=True), "agent.sac.alpha_lr": RATE,
    # At most the entropy of a uniform choice of the six directions: a target above it drives α to inf.
    "agent.sac.target_entropy": number(0, math.log(6)),
    "agent.sac.target_lower_bound": either(number(-1000, 1000, optional=True),
                                           Rule(lambda v: v == "lowest_reward", "lowest_reward")),
    "agent.sac.updates_per_step": number(0, 100, low_open=True), "agent.sac.warmup": whole(0),
    "agent.sac.buffer_capacity": whole(1, 10**7),  # transitions of int8 planes, allocated at the first one stored
    "agent.sac.loss_function": choice("smooth_l1", "l2"),
    # conv_layers and view_radius: also against sim.grid_size (check_networks).
    "agent.network.conv_layers": whole(0), "agent.network.channels": CHANNELS, "agent.network.fc_layers": LAYERS,
    "agent.network.fc_width": WIDTH, "agent.network.view_radius": COUNT,
    "agent.network.batch_norm": boolean(), "agent.network.dueling": boolean(),
    # schedule.rounds: the schedule holds a count per round (a billion rounds do not fit in memory).
    "schedule.total_queries": whole(0), "schedule.rounds": whole(1, 10_000), "schedule.initial_fraction": PROBABILITY,
    "reward_model.ensemble_size": ENSEMBLE, "reward_model.bootstrap": either(boolean(), NULL),
    "reward_model.model.normalisation": choice("report", "ball", "none"),
    "reward_model.model.optimizer": choice("adam", "nadam"), "reward_model.model.outcome": choice("joined", "added"), "reward_model.model.lr": RATE, "reward_model.model.weight_decay": DECAY,
    "reward_model.model.network.conv_layers": whole(0), "reward_model.model.network.channels": CHANNELS,
    "reward_model.model.network.fc_layers": LAYERS, "reward_model.model.network.fc_width": WIDTH,
    "reward_model.model.network.view_radius": COUNT,
    "reward_model.model.outcome_lr": number(0, 1, low_open=True, optional=True),
    "reward_model.model.bound": number(0, 1000, low_open=True),  # the CNN's largest reward: bound·tanh
    "query.ensemble_size": whole(1, 100, optional=True), "query.oversampling": number(1, 1000),
    "query.rare_share": SHARE,
    "feedback.gamma": SHARE, "feedback.mistake": PROBABILITY, "feedback.beta": number(0, low_open=True, optional=True),
    "feedback.myopic": SHARE, "feedback.equal_threshold": number(0), "feedback.skip_threshold": number(optional=True),
    "feedback.max_pending": whole(0), "feedback.poll_seconds": number(0, 3600, low_open=True),
    "feedback.wait_seconds": number(0, optional=True), "feedback.port": PORT,
    # episodes_per_gap: the checks draw every protocol's tasks (a million a gap takes minutes).
    "final_eval.*.episodes_per_gap": whole(1, 100_000), "final_eval.*.frictions": list_of(FRICTION),
    # A grid under 5, or sim.max_blocks=2 (one hexagon): every episode is the same, nothing to prefer (the loop
    # waits forever for a strict preference) or to learn.
    "sim.grid_size": whole(5, 100), "sim.max_blocks": whole(3, 1000), "sim.friction": number(0, 10),
    "sim.friction_range": either(list_of(FRICTION), NULL), "sim.split_seed": SEED,  # the rest: TaskSettings
    "node_budget": COUNT, "gamma": SHARE, "layouts": choice("all", "report"),
    "block_caps": list_of(whole(2, 999)), "frictions": list_of(FRICTION), "gaps": list_of(COUNT),  # max_blocks: cap + 1
}
# Where an entry point reads a key otherwise: launch/evaluate.py's ``seed: null`` is the run's own seed.
ENTRY_RULES: dict[str, dict[str, Rule]] = {"evaluate": {"seed": whole(0, 2**32 - 1, optional=True)}}


def flat_items(config: Mapping[str, Any], prefix: str = "") -> Iterator[tuple[str, Any]]:
    """``(dotted key, value)`` of every leaf of a nested mapping (lists are leaves)."""
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            yield from flat_items(value, name + ".")
        else:
            yield name, value


def check_values(cfg: DictConfig | Mapping[str, Any], rules: Mapping[str, Rule] = RULES) -> None:
    """Refuse the first value outside its :data:`RULES` range.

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
        if _whole(conv) and conv > grid_size // 2:
            raise ConfigError(f"{group}.conv_layers", conv,
                              f"allowed: an integer in [0, {grid_size // 2}] on sim.grid_size={grid_size} (each 3×3 "
                              f"convolution shrinks the {grid_size + 1}-wide planes by 2)")
        if _whole(radius) and radius > grid_size:
            raise ConfigError(f"{group}.view_radius", radius,
                              f"allowed: null or an integer in [1, {grid_size}] on sim.grid_size={grid_size} (a "
                              f"radius of the planes' side less 1 sees all of them from anywhere)")
    absent = object()  # a null grid_size is refused, an absent one (the linear model's) is not
    model_grid = OmegaConf.select(cfg, "reward_model.model.grid_size", default=absent)
    if model_grid is not absent and not (_whole(model_grid) and model_grid == grid_size):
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
            raise ConfigError(f"final_eval.{name}", _show(dict(spec)),
                              f"no protocol (no eval@final_eval.{name} selected); allowed: a protocol of conf/eval/, "
                              f"+eval@final_eval.{name}=<protocol>, or none, without the preset's settings of it")
        with building(f"final_eval.{name}", spec.get("_target_", "").rsplit(".", 1)[-1]):
            protocol = instantiate(spec)
        try:
            protocol.tasks(distribution, np.random.default_rng(0))
        except ValueError as error:
            if "held-out" not in str(error):
                raise ConfigError(f"final_eval.{name}", type(protocol).__name__, str(error)) from error
            raise ConfigError(f"final_eval.{name}", "heldout",
                              f"the task holds nothing out (sim.heldout_fraction={settings.heldout_fraction:g} "
                              f"holds layouts out only with sim.gap_position=random, and μ only with a "
                              f"sim.friction_range; now sim.gap_position={settings.gap_position}, "
                              f"sim.friction_range={_show(settings.friction_range)})") from error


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


def check_before_work(cfg: DictConfig, entry_point: str):
    """Every check of this module on a composed config of ``entry_point`` (``rlhf``, ``train``, ``solve``, …).

    Returns:
        the task settings of ``cfg.sim`` (``None`` without one), built and validated.

    Raises:
        ConfigError: the first refused setting.
    """
    check_preset(cfg, entry_point)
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
        from bridge.rlhf.schedule import query_schedule

        s = cfg.schedule
        with building("schedule.kind", s.kind):
            query_schedule(s.total_queries, s.rounds, s.initial_fraction, s.kind)
    if cfg.get("query") is not None:
        from hydra.utils import instantiate

        with building("query", cfg.query.get("_target_", "").rsplit(".", 1)[-1]):
            instantiate(cfg.query)
    if entry_point == "rlhf" and cfg.get("rlhf") is not None:
        from bridge.rlhf.loop import RLHFConfig

        with building("rlhf", None):
            RLHFConfig(**cfg.rlhf)
    if entry_point == "train" and cfg.get("train") is not None:
        from bridge.agents.training import TrainConfig

        with building("train", None):
            TrainConfig(**cfg.train)
    check_contradictions(cfg, entry_point, settings)
    return settings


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


def refuse_values(values: Sequence[tuple[str, Any, Rule]]) -> None:
    """For arguments outside Hydra (argparse): refuse the first ``(key, value, rule)`` whose value the rule refuses."""
    for key, value, rule in values:
        if not rule.accepts(value):
            raise ConfigError(key, value, f"allowed: {rule.allowed}")
