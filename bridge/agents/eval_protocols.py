"""Evaluation protocols: which tasks a finished policy is judged on, greedy or sampled.

A protocol lists the tasks (gap, layout, μ) of its episodes, per *condition* (one unnamed condition, or one
per μ for the friction sweep); :meth:`Protocol.run` plays them and summarises each gap
(:class:`~bridge.agents.evaluate.GapEvaluation`: success with its interval and distinct constructions).
Adding a protocol is one class here and one YAML in ``conf/eval/``. Tasks are drawn on the protocol's own
seed stream, apart from the streams of training episodes and of the probe that stops training.

- ``report``: the report's Table 2, greedy on the training task (one construction per task).
- ``layouts``: greedy on every training layout of each gap (at each training friction band's centre).
- ``heldout``: greedy on what training never saw: every held-out layout, and every layout at μ drawn from
  each held-out friction band.
- ``sampled``: the sampled policy on the training task.
- ``friction``: greedy on every layout of each gap at each μ of a sweep.
"""

from __future__ import annotations

import functools
import math
from typing import Sequence

import numpy as np

from bridge.agents.evaluate import GapEvaluation, LogitsFn, gap_metrics, play_episodes, stream_seed, summarize
from bridge.sim import TaskSettings
from bridge.sim.distribution import HELDOUT, TRAIN, TaskDistribution, TaskDraw, task_distribution
from bridge.sim.stability_cache import StabilityCache

Results = dict[str, dict[int, GapEvaluation]]  # condition ("" or e.g. "mu0.4") → gap → figures


class Protocol:
    """How to judge a policy: the tasks of its episodes and whether it acts greedily.

    Subclasses implement :meth:`tasks`; ``greedy`` says how actions are taken; ``planner`` whether each
    gap's figures get the exact search's baseline beside them (its fewest blocks and the best return under θ*
    of the same tasks; worth it where the tasks are few).
    """

    greedy = True
    planner = True

    def tasks(self, distribution: TaskDistribution, rng: np.random.Generator) -> dict[str, list[TaskDraw]]:
        """The tasks to play, per condition."""
        raise NotImplementedError

    def run(self, logits_fn: LogitsFn, settings: TaskSettings, seed: int, gamma: float = 0.9,
            cache: StabilityCache | None = None) -> Results:
        """Play every task once and summarise each condition per gap."""
        rng = np.random.default_rng(stream_seed(seed, f"protocol:{type(self).__name__}"))
        results = {}
        distribution = task_distribution(settings)
        for condition, tasks in self.tasks(distribution, rng).items():
            sims = play_episodes(logits_fn, tasks, self.greedy, int(rng.integers(2**31)), settings, cache)
            results[condition] = summarize(sims, self.greedy, gamma)
            for gap, result in results[condition].items():
                result.excluded_layouts = distribution.excluded_layouts(gap)
            if self.planner:
                _add_planner_baseline(results[condition], tasks, settings)
        return results


def _add_planner_baseline(per_gap: dict[int, GapEvaluation], tasks: Sequence[TaskDraw], settings: TaskSettings):
    """Each gap's mean, over its distinct tasks, of the search's fewest blocks and of the best return under θ*."""
    for gap, result in per_gap.items():
        solutions = [_solution(settings, t) for t in sorted({t for t in tasks if t.gap == gap},
                                                           key=lambda t: (t.right_support_x, t.friction))]
        result.optimum = float(np.mean([s.optimum for s in solutions]))
        solved = [s.fewest_blocks for s in solutions if s.fewest_blocks is not None]
        result.fewest_blocks = float(np.mean(solved)) if solved else math.nan


@functools.lru_cache(maxsize=4096)
def _solution(settings: TaskSettings, task: TaskDraw):
    from bridge.sim.search import solve_layout

    return solve_layout(task.gap, settings, task.right_support_x, friction=task.friction)


class _EpisodesOfTheTrainingTask(Protocol):
    """``episodes_per_gap`` episodes per gap, tasks drawn from the training part."""

    def __init__(self, episodes_per_gap: int = 100):
        if episodes_per_gap < 1:
            raise ValueError(f"episodes_per_gap must be ≥ 1, got {episodes_per_gap}")
        self.episodes_per_gap = episodes_per_gap

    def tasks(self, distribution, rng):
        return {"": [distribution.draw(rng, TRAIN, gap=g) for g in distribution.settings.gaps
                     for _ in range(self.episodes_per_gap)]}


class ReportProtocol(_EpisodesOfTheTrainingTask):
    """The report's Table 2: greedy, the training task, ``episodes_per_gap`` episodes per gap (100)."""


class SampledProtocol(_EpisodesOfTheTrainingTask):
    """The sampled (stochastic) policy on the training task: how reliably it builds, not its best construction."""

    greedy = False


class LayoutsProtocol(Protocol):
    """Greedy on every training layout of each gap, at the centre of every training friction band."""

    def tasks(self, distribution, rng):
        return {"": [TaskDraw(g, x, _centre(band)) for g in distribution.settings.gaps
                     for x in distribution.layouts(g, TRAIN) for band in distribution.friction_bands(TRAIN)]}


class HeldoutProtocol(Protocol):
    """Greedy on what training never saw: held-out layouts (at training μ), and every layout at held-out μ.

    Raises:
        ValueError: if the task holds nothing out.
    """

    def tasks(self, distribution, rng):
        if not distribution.holds_out_anything():
            raise ValueError("eval=heldout needs a task with a held-out part: set sim.heldout_fraction > 0 with "
                             "sim.gap_position=random and/or a sim.friction_range")
        tasks = []
        for g in distribution.settings.gaps:
            tasks += [TaskDraw(g, x, _centre(band)) for x in distribution.layouts(g, HELDOUT)
                      for band in distribution.friction_bands(TRAIN)]
            tasks += [TaskDraw(g, x, float(rng.uniform(*band))) for x in distribution.all_layouts(g)
                      for band in distribution.friction_bands(HELDOUT)]
        return {"": tasks}


class FrictionProtocol(Protocol):
    """Greedy on every layout of each gap at each μ of ``frictions`` (one condition per μ, ``mu<μ>``).

    No planner baseline: proving that a layout has no bridge at a low μ walks its whole tree.
    """

    planner = False

    def __init__(self, frictions: Sequence[float] = (0.4, 0.5, 0.6, 0.7)):
        frictions = [float(m) for m in frictions]
        if not frictions or any(not np.isfinite(m) or m <= 0 for m in frictions):
            raise ValueError(f"frictions must be a non-empty list of numbers > 0, got {frictions}")
        self.frictions = frictions

    def tasks(self, distribution, rng):
        return {f"mu{m:g}": [TaskDraw(g, x, m) for g in distribution.settings.gaps
                             for x in distribution.all_layouts(g)] for m in self.frictions}


def _centre(band: tuple[float, float]) -> float:
    return 0.5 * (band[0] + band[1])


def protocol_metrics(name: str, results: Results) -> dict[str, float]:
    """MLflow metrics of a protocol's results: ``final/<name>/[<condition>/]…`` (``final/…`` for ``report``,
    the report's Table 2 names), with the distinct constructions and interval of every gap."""
    metrics = {}
    for condition, per_gap in results.items():
        prefix = "final/" if name == "report" else f"final/{name}/"
        metrics.update(gap_metrics(per_gap, prefix + (f"{condition}/" if condition else ""), detail=True))
    return metrics


def format_results(name: str, results: Results) -> str:
    """A per-gap table of a protocol's results, for the terminal."""
    lines = [f"{name}: gap  success [95 % interval]  distinct / independent / episodes  blocks (fewest)"
             f"  return under θ* (optimum)  layouts without a bridge, left out  successes with a tower first"]
    for condition, per_gap in results.items():
        for g, r in per_gap.items():
            lines.append(f"{condition:>8} {g:>3}  {r.success_rate:5.2f} [{r.interval[0]:.2f}, {r.interval[1]:.2f}]"
                         f"  {r.distinct:>8} / {r.independent:>4} / {r.episodes:>4}"
                         f"  {r.mean_blocks:6.1f} ({r.fewest_blocks:4.1f})  {r.mean_return:6.2f} ({r.optimum:5.2f})"
                         f"  {r.excluded_layouts:>3}  {r.tower_first:5.2f}")
    return "\n".join(lines)
