"""The report's settings (its annex A.2, Tables 4–6) per row, and what a run's resolved configuration does
otherwise: the report marks a row † from these differences, not from the command line.

A run logs its resolved configuration as MLflow parameters (``launch/*.py``: ``flatten_config``), so the
comparison is key by key on those strings. The ``+experiment=report*`` presets compose to exactly these
values (tests/test_report.py checks it); keys the annex does not give (the query oversampling, the number of
parallel environments, evaluation sizes, the bootstrap of ensemble members) are not compared.
"""

from __future__ import annotations

import ast
import dataclasses
import math
from typing import Any, Mapping, Sequence

from bridge.rules import RENAMED_SETTINGS

# Table 4: the task.
TASK = {
    "sim.grid_size": 15, "sim.friction": 0.7, "sim.friction_range": None, "sim.max_blocks": 15,
    "sim.gaps": [1, 2, 3, 4, 5, 6, 7], "sim.gap_position": "right", "sim.heldout_fraction": 0.0,
}
# Table 5: the SAC agent (conf/agent/paper.yaml).
AGENT = {
    "agent.network.conv_layers": 5, "agent.network.channels": 64, "agent.network.fc_layers": 3,
    "agent.network.fc_width": 64, "agent.network.batch_norm": True, "agent.network.dueling": True,
    "agent.sac.gamma": 0.9, "agent.sac.batch_size": 512, "agent.sac.lr": 1e-4, "agent.sac.weight_decay": 1e-4,
    "agent.sac.tau": 5e-4, "agent.sac.alpha_init": 1.0, "agent.sac.alpha_lr": 1e-3, "agent.sac.target_entropy": 0.5,
    "agent.sac.target_lower_bound": -2.0, "agent.sac.updates_per_step": 1.0, "agent.sac.warmup": 512,
    "agent.sac.buffer_capacity": 1_000_000, "agent.sac.loss_function": "smooth_l1",
}
# Table 6: the loop and reward learning (one optimiser step per pair: conf/experiment/report.yaml says why).
LOOP = {
    "schedule.kind": "hyperbolic", "schedule.total_queries": 400, "schedule.rounds": 21,
    "schedule.initial_fraction": 0.1, "rlhf.policy_episodes": 1000, "reward_model.trainer.epochs": 1000,
    "reward_model.trainer.batch_size": 1, "reward_model.trainer.buffer": 100, "final_train.total_episodes": 20000,
    "final_train.stop_at_success": None, "final_train.patience": None, "rlhf.gamma": 0.9,
}
SYNTHETIC_TEACHER = {
    "feedback._target_": "bridge.rlhf.teachers.SyntheticTeacher", "feedback.beta": None, "feedback.myopic": 1.0,
    "feedback.mistake": 0.0, "feedback.skip_threshold": None, "feedback.equal_threshold": 0.0,
}
LINEAR_REWARD = {
    "reward_model.model._target_": "bridge.rlhf.reward_models.LinearRewardModel",
    "reward_model.model.normalisation": "report", "reward_model.trainer.optimizer": "nadam",
    "reward_model.trainer.lr": 1e-4,
}
CNN_REWARD = {
    "reward_model.model._target_": "bridge.rlhf.reward_models.CNNRewardModel",
    "reward_model.model.network.conv_layers": 5, "reward_model.model.network.channels": 64,
    "reward_model.model.network.fc_layers": 3, "reward_model.model.network.fc_width": 64,
    "reward_model.model.network.batch_norm": True, "reward_model.trainer.optimizer": "nadam",
    "reward_model.trainer.lr": 3e-5, "reward_model.trainer.weight_decay": 1e-4, "reward_model.model.bound": 5.404,
}
RANDOM_QUERIES = {"query._target_": "bridge.rlhf.queries.RandomQuery", "reward_model.ensemble_size": 1}
DISAGREEMENT_QUERIES = {"query._target_": "bridge.rlhf.queries.DisagreementQuery", "reward_model.ensemble_size": 3}

# The report's settings of each row of its Table 2, as flattened configuration keys.
REPORT_SETTINGS: Mapping[str, Mapping[str, Any]] = {
    "forward RL (θ*)": {**TASK, **AGENT, "reward": "linear", "train.total_episodes": 20000,
                        "train.stop_at_success": None},
    "RLHF linear": {**TASK, **AGENT, **LOOP, **SYNTHETIC_TEACHER, **LINEAR_REWARD, **RANDOM_QUERIES},
    "RLHF disagreement": {**TASK, **AGENT, **LOOP, **SYNTHETIC_TEACHER, **LINEAR_REWARD, **DISAGREEMENT_QUERIES},
    "RLHF CNN": {**TASK, **AGENT, **LOOP, **SYNTHETIC_TEACHER, **CNN_REWARD, **RANDOM_QUERIES},
    "RLHF human": {**TASK, **AGENT, **LOOP, **LINEAR_REWARD},  # a person answered; the report says no more
}


@dataclasses.dataclass(frozen=True)
class Difference:
    """A setting a configuration's runs had otherwise than the report: their values, and the report's."""

    key: str
    values: tuple[str, ...]
    report: str

    def __str__(self) -> str:
        return f"{self.key} = {' / '.join(self.values)} (report: {self.report})"


def _text(value: Any) -> str:
    return "null" if value is None else str(value)


def _parse(text: str) -> Any:
    """A logged parameter back to a value: ``"0.0001"`` → 1e-4, ``"None"`` → None, ``"[1, 2]"`` → [1, 2]."""
    if text in ("None", "null"):
        return None
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def same(logged: str, expected: Any) -> bool:
    """True if the logged parameter ``logged`` is the value ``expected`` (numbers compared as numbers)."""
    value = _parse(logged)
    if isinstance(expected, bool) or isinstance(value, bool):
        return value is expected or (isinstance(value, str) and value.lower() == str(expected).lower())
    if isinstance(expected, (int, float)) and isinstance(value, (int, float)):
        return math.isclose(value, expected, rel_tol=1e-9, abs_tol=1e-12)
    if isinstance(expected, (list, tuple)) and isinstance(value, (list, tuple)):
        return len(value) == len(expected) and all(same(str(v), e) for v, e in zip(value, expected))
    return value == expected


def resolved(params: Mapping[str, str]) -> dict[str, str]:
    """A run's parameters in today's key names (a run of older names), with a null ``reward_model.ensemble_size``
    as the number it stands for: the query strategy's own (what ``launch/rlhf.py`` logs)."""
    params = {RENAMED_SETTINGS.get(k, k): v for k, v in params.items()}
    target = params.get("query._target_")
    if params.get("reward_model.ensemble_size") in ("None", "null") and target:
        from hydra.utils import get_class

        try:
            params["reward_model.ensemble_size"] = str(get_class(target).default_ensemble)
        except Exception:  # a strategy this code no longer has: left as logged
            pass
    return params


def differences(row: str, params: Sequence[Mapping[str, str]]) -> tuple[list[Difference], list[str]]:
    """The report's settings of ``row`` that the runs (their logged ``params``) had otherwise, and the keys no
    run logged (so not checked: a run from before the key existed).

    Raises:
        KeyError: for a row the report has no settings for.
    """
    params = [resolved(p) for p in params]
    found, unlogged = [], []
    for key, expected in REPORT_SETTINGS[row].items():
        logged = [p[key] for p in params if key in p]
        if not logged:
            unlogged.append(key)
        elif not all(same(v, expected) for v in logged):
            found.append(Difference(key, tuple(dict.fromkeys(logged)), _text(expected)))
    return found, unlogged
