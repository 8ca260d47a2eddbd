"""The report's rows: its published numbers, how a configuration's tags identify a row, and whether its runs
had the report's settings.

A configuration is marked modified (†) when its runs' resolved configurations, logged as MLflow parameters,
differ from the report's settings of its row (:mod:`bridge.study.report_settings`), and the differences are listed.
Runs that logged no parameters fall back to their tags: modified if they had command-line overrides or a
preset other than one that names a row in its ``report_row`` key (``conf/experiment``).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Callable, Mapping, Sequence

from omegaconf import OmegaConf

import bridge
from bridge.study.report_settings import REPORT_SETTINGS, Difference, differences
from bridge.tracking.runs import Configuration, RunRecord, group_by_configuration

# The report's Table 2 (single runs): (average return under θ*, greedy success rate).
PUBLISHED_TABLE2 = {
    "forward RL (θ*)": (6.03, 1.0),
    "RLHF linear": (6.17, 1.0),
    "RLHF disagreement": (6.05, 1.0),
    "RLHF CNN": (-1.32, 0.0),
    "RLHF human": (5.00, 1.0),
}
# Learned linear coefficients, in the order of FEATURE_NAMES (action, closer, success, failure, sides, opposing).
PUBLISHED_TABLE3 = {
    "RLHF linear": (-0.84, 0.74, 3.44, -2.80, -0.18, -0.36),
    "RLHF disagreement": (-0.40, 0.51, 2.28, -2.22, -0.10, 0.05),
    "RLHF human": (0.41, 0.76, 3.07, -3.78, -1.25, 0.78),
}
# The linear run's coefficients before the first fit (the report's Table 1).
PUBLISHED_INITIAL = {"RLHF linear": (-2.80, 3.46, 0.51, -1.37, 1.22, -1.01)}
LINEAR_MODELS = ("linear", "linear_report")
CNN_MODELS = ("cnn", "cnn_small", "cnn_report")


def _rlhf(reward_models: Sequence[str], query: str | None, feedback: str) -> Callable[[Mapping[str, str]], bool]:
    def matches(tags: Mapping[str, str]) -> bool:
        return (tags.get("entry_point") == "rlhf" and tags.get("choice.reward_model") in reward_models
                and tags.get("choice.feedback") == feedback and query in (None, tags.get("choice.query")))

    return matches


def _forward_rl_on_theta_star(tags: Mapping[str, str]) -> bool:
    rewards = [o for o in tags.get("overrides", "").split() if o.startswith("reward=")]
    return tags.get("entry_point") == "train" and rewards in ([], ["reward=linear"])


# The report's rows, in its order, and how a configuration's tags identify them.
ROWS: tuple[tuple[str, Callable[[Mapping[str, str]], bool]], ...] = (
    ("forward RL (θ*)", _forward_rl_on_theta_star),
    ("RLHF linear", _rlhf(LINEAR_MODELS, "random", "synthetic")),
    ("RLHF disagreement", _rlhf(LINEAR_MODELS, "disagreement", "synthetic")),
    ("RLHF CNN", _rlhf(CNN_MODELS, "random", "synthetic")),
    ("RLHF human", _rlhf(LINEAR_MODELS, None, "human")),
)
PROJECT_ROOT = Path(bridge.__file__).resolve().parents[1]
EXPERIMENT_PRESETS = PROJECT_ROOT / "conf" / "experiment"
REPORT_ROW_KEY = "report_row"


def row_presets(folder: Path = EXPERIMENT_PRESETS) -> dict[str, str]:
    """The presets that name one of the report's rows in their ``report_row`` key: preset name → row (what
    runs without logged parameters are judged by; the others are compared with the row's settings).

    Raises:
        FileNotFoundError: when ``folder`` does not exist (the package is used outside its project).
        ValueError: for a preset whose ``report_row`` names no row of the report.
    """
    if not folder.is_dir():
        raise FileNotFoundError(f"no experiment presets at {folder}: the report reads them from the project's conf/")
    presets = {}
    for path in sorted(folder.glob("*.yaml")):
        row = OmegaConf.load(path).get(REPORT_ROW_KEY)
        if row is None:
            continue
        if row not in dict(ROWS):
            raise ValueError(f"{path}: {REPORT_ROW_KEY} {row!r} is none of the report's rows "
                             f"({', '.join(name for name, _ in ROWS)})")
        presets[path.stem] = row
    return presets


ROW_PRESETS: Mapping[str, str] = row_presets()


@dataclasses.dataclass
class ReportConfiguration(Configuration):
    """A configuration with the name the report shows: the row it reproduces (if any), told apart by tags.

    Attributes:
        differences: the report's settings of its row that its runs had otherwise (``None``: not checked, for
            want of a row or of logged parameters).
        unlogged: the report's settings that none of its runs logged (not checked).
    """

    label: str = ""
    row: str | None = None
    differences: list[Difference] | None = None
    unlogged: list[str] = dataclasses.field(default_factory=list)

    @property
    def modified(self) -> bool:
        """True if the runs' settings differ from the report's; without logged parameters, if the runs
        overrode settings or used a preset other than a row's (e.g. a reduced budget)."""
        if self.differences is not None:
            return bool(self.differences)
        preset = self.tags.get("choice.experiment")
        return bool(self.tags.get("overrides")) or (preset is not None and preset not in ROW_PRESETS)


def report_configurations(runs: Sequence[RunRecord], notes: list[str] | None = None,
                          params: Mapping[str, Mapping[str, str]] | None = None) -> list[ReportConfiguration]:
    """Runs grouped by configuration (see :func:`~bridge.tracking.runs.group_by_configuration`), named after
    the report's rows, in the report's order and then by name.

    Args:
        runs: the runs. notes: where to say what was left out.
        params: run id → its logged parameters (the resolved configuration), to compare with the report's
            settings of the row; runs without any are judged by their tags.
    """
    configs = [ReportConfiguration(c.tags, c.runs) for c in group_by_configuration(runs, notes)]
    for config in configs:
        config.row = next((name for name, matches in ROWS if matches(config.tags)), None)
        logged = [params[r.run_id] for r in config.runs if params and params.get(r.run_id)]
        if config.row in REPORT_SETTINGS and logged:
            config.differences, config.unlogged = differences(config.row, logged)
    _label(configs)
    order = [name for name, _ in ROWS]
    return sorted(configs, key=lambda c: (order.index(c.row) if c.row else len(order), c.label))


def _label(configs: list[ReportConfiguration]) -> None:
    """A row's name, plus the tags that tell apart configurations of the same name."""
    def base(c: ReportConfiguration) -> str:
        if c.row:
            return c.row
        choices = "/".join(v for k, v in sorted(c.tags.items()) if k.startswith("choice.") and k != "choice.sim")
        return f"{c.tags.get('entry_point', '?')}: {choices}"

    names: dict[str, list[ReportConfiguration]] = {}
    for c in configs:
        names.setdefault(base(c), []).append(c)
    for name, same in names.items():
        keys = sorted({k for c in same for k in c.tags})
        differing = [k for k in keys if len({c.tags.get(k) for c in same}) > 1]
        # Each override is a tag of its own too: where those tell the configurations apart, the whole
        # ``overrides`` line would only say it again (runs from before those tags have only the line).
        differing = [k for k in differing if k != "overrides"] or differing
        for c in same:
            extra = ", ".join(f"{k.removeprefix('choice.')}={c.tags.get(k, '–') or '–'}" for k in differing)
            c.label = f"{name} ({extra})" if extra else name
