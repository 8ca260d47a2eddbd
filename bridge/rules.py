"""What each setting of ``conf/`` accepts: :data:`RULES`, the range and type of every numeric or enumerated key of
every group, as ``fnmatch`` patterns over the dotted keys of a composed config (``final_eval.*.episodes_per_gap``
covers every protocol), and the rule builders they are written with. :mod:`bridge.checks` applies them."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any, Callable


def shown(value: Any) -> str:
    """A value as it is written on the command line (``null``, ``true``, ``[1, 2]``)."""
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


def is_whole(value: Any) -> bool:
    """An integer (not a bool) that fits in 64 bits."""
    return isinstance(value, int) and not isinstance(value, bool) and -INT64 <= value < INT64


def whole(low: int = 0, high: int | None = None, optional: bool = False) -> Rule:
    """An integer in ``[low, high]`` (``null`` too if ``optional``)."""
    words = f"an integer ≥ {low}" if high is None else f"an integer in [{low}, {high}]"
    return Rule(lambda v: (optional and v is None) or (is_whole(v) and v >= low and (high is None or v <= high)),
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
    return Rule(lambda v: v in options, "one of " + ", ".join(shown(o) for o in options))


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
# Episodes a gap of an evaluation or probe: each is held in memory until its gap's figures are computed.
EPISODES = whole(1, 100_000)
PORT = whole(0, 65535)
SEED = whole(0, 2**32 - 1)  # numpy's and torch's; the loop's round seeds (seed·1 000 003 + round) stay in 64 bits
# Sizes that allocate: generous ceilings (the report's networks are 64 wide), below which the objects build.
# ENSEMBLE: null is the query strategy's own number of reward models.
CHANNELS, WIDTH, LAYERS, ENSEMBLE = whole(1, 1024), whole(1, 4096), whole(0, 16), whole(1, 100, optional=True)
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
    # train.* (launch/train.py) and final_train.* (launch/rlhf.py's final training) are the same schedule.
    **{f"{block}.{key}": rule for block in ("train", "final_train") for key, rule in {
        "total_frames": whole(1, optional=True), "total_episodes": whole(1, optional=True),
        "frames_per_batch": COUNT, "eval_every": whole(0),  # 0: at the end only
        "eval_episodes": EPISODES, "checkpoint_every": COUNT, "stop_at_success": number(0, 1, True, False, True),
        "patience": whole(1, optional=True), "success_window": COUNT}.items()},
    "reward": choice("linear", "modular"),
    "rlhf.policy_episodes": whole(0), "rlhf.relabel": boolean(), "rlhf.final_policy": choice("continue", "fresh"),
    "rlhf.checkpoint_every": COUNT, "rlhf.eval_episodes": EPISODES, "rlhf.heldout_pairs": whole(0), "rlhf.gamma": DISCOUNT,
    "rlhf.judge": boolean(), "rlhf.judge_tasks": whole(1, optional=True),
    # β_0 (also against the ensemble's size: bridge.rlhf.exploration.check_ensemble) and its decay per transition.
    "rlhf.exploration_bonus": number(0, 1000), "rlhf.exploration_decay": PROBABILITY,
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
    "agent.network.fc_width": WIDTH, "agent.network.view_radius": whole(1, optional=True),
    "agent.network.batch_norm": boolean(), "agent.network.dueling": boolean(),
    # schedule.rounds: the schedule holds a count per round (a billion rounds do not fit in memory).
    "schedule.total_queries": whole(0), "schedule.rounds": whole(1, 10_000), "schedule.initial_fraction": PROBABILITY,
    "reward_model.ensemble_size": ENSEMBLE,
    "reward_model.trainer.epochs": whole(0), "reward_model.trainer.batch_size": COUNT,
    "reward_model.trainer.buffer": COUNT, "reward_model.trainer.init": choice("continue", "fresh"),
    "reward_model.trainer.optimizer": choice("adam", "nadam"), "reward_model.trainer.lr": RATE,
    "reward_model.trainer.weight_decay": DECAY,
    "reward_model.trainer.outcome_lr": number(0, 1, low_open=True, optional=True),
    "reward_model.trainer.bootstrap": either(boolean(), NULL),
    "reward_model.model.normalisation": choice("report", "ball", "none"),
    "reward_model.model.outcome": choice("joined", "added"),
    "reward_model.model.network.conv_layers": whole(0), "reward_model.model.network.channels": CHANNELS,
    "reward_model.model.network.fc_layers": LAYERS, "reward_model.model.network.fc_width": WIDTH,
    "reward_model.model.network.view_radius": whole(1, optional=True),
    "reward_model.model.bound": number(0, 1000, low_open=True),  # the CNN's largest reward: bound·tanh
    "query.oversampling": number(1, 1000),
    "query.rare_share": SHARE,
    "feedback.gamma": SHARE, "feedback.mistake": PROBABILITY, "feedback.beta": number(0, low_open=True, optional=True),
    "feedback.myopic": SHARE, "feedback.equal_threshold": number(0), "feedback.skip_threshold": number(optional=True),
    "feedback.max_pending": whole(0), "feedback.poll_seconds": number(0, 3600, low_open=True),
    "feedback.wait_seconds": number(0, optional=True), "feedback.port": PORT,
    # episodes_per_gap: the checks draw every protocol's tasks (a million a gap takes minutes).
    "final_eval.*.episodes_per_gap": EPISODES, "final_eval.*.frictions": list_of(FRICTION),
    # a suite tier's gap groups ([[1, 2, 3], [4, 5]]); that they split the task's gaps is checked with its tasks
    "final_eval.*.gap_groups": either(list_of(list_of(COUNT)), NULL), "suite.gap_groups": list_of(list_of(COUNT)),
    "final_eval.*.heldout_mu": choice("drawn", "centres"),
    "final_eval.*.grid_size": whole(5, 100, optional=True), "final_eval.*.gaps": either(list_of(COUNT), NULL),
    "final_eval.*.friction": number(0, 10, optional=True),
    # A grid under 5, or sim.max_blocks=2 (one hexagon): every episode is the same, nothing to prefer (the loop
    # waits forever for a strict preference) or to learn.
    "sim.grid_size": whole(5, 100), "sim.max_blocks": whole(3, 1000), "sim.friction": number(0, 10),
    "sim.friction_range": either(list_of(FRICTION), NULL), "sim.split_seed": SEED,  # the rest: TaskSettings
    "node_budget": COUNT, "gamma": SHARE, "layouts": choice("all", "report"),
    "block_caps": list_of(whole(2, 999)), "frictions": list_of(FRICTION), "gaps": list_of(COUNT),  # max_blocks: cap + 1
}
# Where an entry point reads a key otherwise: launch/evaluate.py's ``seed: null`` is the run's own seed;
# launch/certify.py's ``workers``, its processes.
ENTRY_RULES: dict[str, dict[str, Rule]] = {"evaluate": {"seed": whole(0, 2**32 - 1, optional=True)},
                                           "certify": {"workers": whole(1, 1024, optional=True)}}
# Settings renamed since runs were started: the old key → the new one (a started run's config and its logged
# parameters are read in the new names: bridge.tracking.run_folders.run_config, the report's comparison).
RENAMED_SETTINGS = {
    "rlhf.reward_epochs": "reward_model.trainer.epochs", "rlhf.reward_batch_size": "reward_model.trainer.batch_size",
    "rlhf.reward_buffer": "reward_model.trainer.buffer", "rlhf.reward_init": "reward_model.trainer.init",
    "reward_model.bootstrap": "reward_model.trainer.bootstrap", "reward_model.model.lr": "reward_model.trainer.lr",
    "reward_model.model.optimizer": "reward_model.trainer.optimizer",
    "reward_model.model.weight_decay": "reward_model.trainer.weight_decay",
    "reward_model.model.outcome_lr": "reward_model.trainer.outcome_lr",
    "rlhf.final_episodes": "final_train.total_episodes", "rlhf.final_stop_at_success": "final_train.stop_at_success",
    "rlhf.final_eval_every": "final_train.eval_every", "rlhf.final_probe_episodes": "final_train.eval_episodes",
    "rlhf.final_patience": "final_train.patience", "query.ensemble_size": "reward_model.ensemble_size",
}
