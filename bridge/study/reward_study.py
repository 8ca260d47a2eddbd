"""The reward study: query strategies compared by the exact judge of their rewards, with no policy in the figure
(``launch/reward_only.py -m +experiment=reward_study``, docs/results/label-efficiency.md).

Its runs are those of ``launch/reward_only.py`` (tag ``entry_point=reward_only``); each logged the judge at every
budget of labels (``reward_exact/*`` at the step of its number of labels). A strategy is the run's
``+strategy`` choice (a query strategy with its ensemble), else its query with its ensemble's size. Every seed
draws its queries from its own pool, the same pool for every strategy, so strategies are compared seed by seed:
a paired t-test over the seeds at each budget, Holm-corrected over the pairs of strategies of that budget.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from typing import Mapping, Sequence

import numpy as np
from scipy import stats

from bridge.study.estimates import Estimate, estimate
from bridge.tracking.runs import RunRecord, configuration_tags

ENTRY_POINT = "reward_only"
# What the study draws and tests: name → (metric, title); success first (its differences are the tests').
MEASURES = {"success": ("reward_exact/heldout_success", "held-out exact success (mean over gaps)"),
            "regret": ("reward_exact/heldout_regret", "held-out regret under θ* (mean over gaps)"),
            "train_success": ("reward_exact/train_success", "training tasks' exact success")}
STRATEGY_ORDER = ("random", "random10", "disagreement", "disagreement10", "entropy", "info_gain", "idrl")
ALPHA = 0.05
_STRATEGY_KEYS = ("choice.strategy", "choice.query")


@dataclasses.dataclass
class StrategyCurve:
    """One strategy: per measure, budget → seed → value."""

    strategy: str
    values: dict[str, dict[int, dict[str, float]]]
    tasks: set[int] = dataclasses.field(default_factory=set)  # the held-out tasks a seed's judgement rests on

    def estimate(self, measure: str, budget: int) -> Estimate:
        return estimate(self.values[measure].get(budget, {}).values())

    @property
    def budgets(self) -> list[int]:
        return sorted({b for by_budget in self.values.values() for b in by_budget})

    @property
    def seeds(self) -> list[str]:
        return sorted({s for by_budget in self.values.values() for v in by_budget.values() for s in v},
                      key=lambda s: (len(s), s))


@dataclasses.dataclass(frozen=True)
class PairTest:
    """Strategy ``a`` against ``b`` at ``budget`` on ``measure``: the mean of the seed-by-seed differences
    (``a − b``) ± its SE over ``seeds`` common seeds, the paired t-test's p and Holm's adjusted p."""

    measure: str
    budget: int
    a: str
    b: str
    difference: Estimate
    p: float
    holm: float

    @property
    def differs(self) -> bool:
        return self.holm < ALPHA


def is_reward_only(run: RunRecord) -> bool:
    return run.tags.get("entry_point") == ENTRY_POINT


def strategy_of(run: RunRecord, params: Mapping[str, str]) -> str:
    """The ``+strategy`` choice, else ``<query> (<members>)`` from the query and its ensemble's size."""
    if strategy := run.tags.get("choice.strategy"):
        return strategy
    return f"{run.tags.get('choice.query', '?')} ({params.get('reward_model.ensemble_size', '?')})"


def family_of(run: RunRecord) -> tuple:
    """What a study's runs share: their configuration less the strategy (and the ensemble size it sets)."""
    tags = configuration_tags(run.tags)
    kept = {k: v for k, v in tags.items() if k not in _STRATEGY_KEYS and not k.startswith("reward_model.ensemble_size")}
    if "overrides" in kept:
        kept["overrides"] = " ".join(o for o in kept["overrides"].split() if "ensemble_size=" not in o)
    return tuple(sorted(kept.items()))


def study_name(family: tuple) -> str:
    tags = dict(family)
    shown = [f"{k.removeprefix('choice.')}={v}" for k, v in tags.items()
             if k.startswith("choice.") and k not in ("choice.feedback",) and v]
    return ", ".join(shown + ([tags["overrides"]] if tags.get("overrides") else []))


def reward_studies(client, runs: Sequence[RunRecord], params: Mapping[str, Mapping[str, str]],
                   notes: list[str]) -> dict[str, list[StrategyCurve]]:
    """The studies among ``runs`` (their reward-only runs, by family): study name → its strategies' curves, read
    from each run's metric history (the last value logged at each step; a seed run twice counts its latest run)."""
    families: dict[tuple, list[RunRecord]] = {}
    for run in runs:
        if is_reward_only(run):
            families.setdefault(family_of(run), []).append(run)
    out = {}
    for family, members in families.items():
        curves: dict[str, StrategyCurve] = {}
        for run in sorted(members, key=lambda r: r.start_time):  # a later run of a seed replaces an earlier one
            strategy = strategy_of(run, params.get(run.run_id, {}))
            curve = curves.setdefault(strategy, StrategyCurve(strategy, {}))
            if "reward_exact/heldout_tasks" in run.metrics:
                curve.tasks.add(int(run.metrics["reward_exact/heldout_tasks"]))
            for measure, (metric, _) in MEASURES.items():
                for m in client.get_metric_history(run.run_id, metric):
                    curve.values.setdefault(measure, {}).setdefault(int(m.step), {})[run.seed] = float(m.value)
        rank = {s: i for i, s in enumerate(STRATEGY_ORDER)}
        name = study_name(family)
        while name in out:  # two families that read alike (they differ in a tag the name leaves out) stay apart
            name += " (another)"
        out[name] = sorted(curves.values(), key=lambda c: (rank.get(c.strategy, len(rank)), c.strategy))
        if empty := [c.strategy for c in curves.values() if not c.values]:
            notes.append(f"reward study {study_name(family)}: no reward_exact/* logged by {', '.join(empty)}")
    return out


def pair_tests(curves: Sequence[StrategyCurve], measure: str = "success") -> list[PairTest]:
    """Every pair of strategies at every budget both have: paired over their common seeds, Holm-corrected over the
    pairs of each budget."""
    tests = []
    budgets = sorted({b for c in curves for b in c.values.get(measure, {})})
    for budget in budgets:
        raw = []
        for a, b in itertools.combinations(curves, 2):
            va, vb = a.values.get(measure, {}).get(budget, {}), b.values.get(measure, {}).get(budget, {})
            seeds = sorted(set(va) & set(vb))
            if len(seeds) < 2:
                continue
            d = np.array([va[s] - vb[s] for s in seeds])
            if np.ptp(d) == 0:  # the same difference on every seed: none at all, or one the t-test cannot doubt
                p = 1.0 if d[0] == 0 else 0.0
            else:
                p = float(stats.ttest_1samp(d, 0.0).pvalue)
            raw.append((a.strategy, b.strategy, estimate(d), p))
        for (a, b, difference, p), holm in zip(raw, holm_adjusted([r[3] for r in raw])):
            tests.append(PairTest(measure, budget, a, b, difference, p, holm))
    return tests


def holm_adjusted(p: Sequence[float]) -> list[float]:
    """Holm's step-down adjusted p-values (each ≤ 1, monotone in the order of the raw ones)."""
    order = np.argsort(p, kind="stable")
    adjusted, running = [0.0] * len(p), 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (len(p) - rank) * p[i]))
        adjusted[i] = running
    return adjusted


def resolution(tests: Sequence[PairTest]) -> float:
    """The difference the study resolves: the median over its pairs of 2.8 × the SE of the paired differences
    (found with a probability of 0.8 by a two-sided test at 0.05; NaN without pairs)."""
    ses = [t.difference.se for t in tests if math.isfinite(t.difference.se)]
    return 2.8 * float(np.median(ses)) if ses else math.nan


def rests_on(curves: Sequence[StrategyCurve]) -> str:
    """What a point rests on: the seeds, and the held-out tasks each seed's judgement covers (where logged)."""
    seeds = sorted({len(c.seeds) for c in curves})
    tasks = sorted({t for c in curves for t in c.tasks})
    told = f"{'–'.join(map(str, seeds))} seeds a point"
    return told + (f", each judged on every episode of {', '.join(map(str, tasks))} held-out tasks" if tasks else "")


def markdown_study(curves: Sequence[StrategyCurve]) -> str:
    """A row per strategy, a column per budget: held-out exact success and regret, mean ± SE over seeds."""
    budgets = sorted({b for c in curves for b in c.budgets})
    header = ["strategy", "seeds", *(f"{b} labels" for b in budgets)]
    rows = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for measure in ("success", "regret"):
        rows.append(f"| **{MEASURES[measure][1]}** |" + " |" * (len(header) - 1))
        for c in curves:
            rows.append("| " + " | ".join([c.strategy, str(len(c.seeds)), *(str(c.estimate(measure, b))
                                                                           for b in budgets)]) + " |")
    return "\n".join(rows)


def markdown_tests(tests: Sequence[PairTest]) -> str:
    """Per budget: the pairs that differ (Holm-adjusted p < 0.05), and how many do not, with the difference the
    study resolves there (or that every seed of every strategy scored the same)."""
    lines = []
    for budget in sorted({t.budget for t in tests}):
        mine = [t for t in tests if t.budget == budget]
        differ = [t for t in mine if t.differs]
        listed = "; ".join(f"{t.a} − {t.b} = {t.difference} (p {t.holm:.4f})" for t in differ)
        same = all(t.difference.mean == 0 and t.difference.se == 0 for t in mine)
        lines.append(f"- {budget} labels: " + (f"{listed}; " if differ else "")
                     + (f"no difference shown between the other {len(mine) - len(differ)} pairs"
                        if differ else f"no difference shown between any of the {len(mine)} pairs")
                     + (" (every seed of every strategy the same)" if same else
                        f" (resolves ≈ {resolution(mine):.2f})"))
    return "\n".join(lines)
