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

import math
from typing import Sequence

import numpy as np

from bridge.agents.evaluate import (GapEvaluation, LogitsFn, check_gap_groups, gap_metrics, group_results, play_episodes,
                                   stream_seed, summarize)
from bridge.sim import TaskSettings
from bridge.sim.certificates import task_solution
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
    gap_groups: tuple[tuple[int, ...], ...] | None = None  # gaps pooled in the figures (a suite tier's groups)

    def tasks(self, distribution: TaskDistribution, rng: np.random.Generator) -> dict[str, list[TaskDraw]]:
        """The tasks to play, per condition (``distribution``: the training task's)."""
        raise NotImplementedError

    def judged_settings(self, settings: TaskSettings) -> TaskSettings:
        """The task the episodes are played in: the training task's (``beyond`` widens it)."""
        return settings

    def run(self, logits_fn: LogitsFn, settings: TaskSettings, seed: int, gamma: float = 0.9,
            cache: StabilityCache | None = None) -> Results:
        """Play every task once and summarise each condition per gap."""
        rng = np.random.default_rng(stream_seed(seed, f"protocol:{type(self).__name__}"))
        results = {}
        tasks_of = self.tasks(task_distribution(settings), rng)
        settings = self.judged_settings(settings)
        distribution = task_distribution(settings)
        for condition, tasks in tasks_of.items():
            sims = play_episodes(logits_fn, tasks, self.greedy, int(rng.integers(2**31)), settings, cache)
            results[condition] = summarize(sims, self.greedy, gamma)
            for gap, result in results[condition].items():
                result.excluded_layouts = distribution.excluded_layouts(gap)
            if self.planner:
                _add_planner_baseline(results[condition], tasks, settings)
        return results


def _add_planner_baseline(per_gap: dict[int, GapEvaluation], tasks: Sequence[TaskDraw], settings: TaskSettings):
    """Each gap's mean, over its distinct tasks, of the search's fewest blocks and of the best return under θ*
    (certified answers are read, not searched again: :mod:`bridge.sim.certificates`)."""
    for gap, result in per_gap.items():
        solutions = [task_solution(settings, t.gap, t.right_support_x, t.friction)
                     for t in sorted({t for t in tasks if t.gap == gap}, key=lambda t: (t.right_support_x, t.friction))]
        optima = [s["optimum"] for s in solutions]
        result.optimum = math.nan if None in optima else float(np.mean(optima))
        solved = [s["fewest_blocks"] for s in solutions if s["fewest_blocks"] is not None]
        result.fewest_blocks = float(np.mean(solved)) if solved else math.nan


class _Grouped(Protocol):
    """A protocol whose figures are also pooled over groups of gaps (``gap_groups``: a suite tier's, e.g.
    ``[[1, 2, 3], [4, 5]]``; each gap of the task in exactly one; checked against the task with its tasks)."""

    def __init__(self, gap_groups: Sequence[Sequence[int]] | None = None):
        self.gap_groups = None if gap_groups is None else tuple(tuple(int(g) for g in group) for group in gap_groups)

    def tasks(self, distribution, rng):
        check_gap_groups(self.gap_groups, distribution.settings.gaps)
        return self._tasks(distribution, rng)

    def _tasks(self, distribution, rng) -> dict[str, list[TaskDraw]]:
        raise NotImplementedError


class _EpisodesOfTheTrainingTask(_Grouped):
    """``episodes_per_gap`` episodes per gap, tasks drawn from the training part."""

    def __init__(self, episodes_per_gap: int = 100, gap_groups: Sequence[Sequence[int]] | None = None):
        if episodes_per_gap < 1:
            raise ValueError(f"episodes_per_gap must be ≥ 1, got {episodes_per_gap}")
        super().__init__(gap_groups)
        self.episodes_per_gap = episodes_per_gap

    def _tasks(self, distribution, rng):
        return {"": [distribution.draw(rng, TRAIN, gap=g) for g in distribution.settings.gaps
                     for _ in range(self.episodes_per_gap)]}


class ReportProtocol(_EpisodesOfTheTrainingTask):
    """The report's Table 2: greedy, the training task, ``episodes_per_gap`` episodes per gap (100)."""


class SampledProtocol(_EpisodesOfTheTrainingTask):
    """The sampled (stochastic) policy on the training task: how reliably it builds, not its best construction."""

    greedy = False


class LayoutsProtocol(_Grouped):
    """Greedy on every training layout of each gap, at the centre of every training friction band."""

    def _tasks(self, distribution, rng):
        return {"": [TaskDraw(g, x, _centre(band)) for g in distribution.settings.gaps
                     for x in distribution.layouts(g, TRAIN) for band in distribution.friction_bands(TRAIN)]}


HELDOUT_MU = ("drawn", "centres")


class HeldoutProtocol(_Grouped):
    """Greedy on what training never saw: held-out layouts (at the centre of every training μ band), and every
    layout at μ from each held-out band: drawn in the band (``heldout_mu="drawn"``, on the protocol's seed
    stream) or its centre (``"centres"``: the same tasks in every run, which the search certifies once,
    ``launch/certify.py``).

    Raises:
        ValueError: if the task holds nothing out, or for an unknown ``heldout_mu``.
    """

    def __init__(self, heldout_mu: str = "drawn", gap_groups: Sequence[Sequence[int]] | None = None):
        if heldout_mu not in HELDOUT_MU:
            raise ValueError(f"heldout_mu must be one of {', '.join(HELDOUT_MU)}; got {heldout_mu!r}")
        super().__init__(gap_groups)
        self.heldout_mu = heldout_mu

    def _tasks(self, distribution, rng):
        if not distribution.holds_out_anything():
            raise ValueError("eval=heldout needs a task with a held-out part: set sim.heldout_fraction > 0 with "
                             "sim.gap_position=random and/or a sim.friction_range")
        mu = _centre if self.heldout_mu == "centres" else (lambda band: float(rng.uniform(*band)))
        tasks = []
        for g in distribution.settings.gaps:
            tasks += [TaskDraw(g, x, _centre(band)) for x in distribution.layouts(g, HELDOUT)
                      for band in distribution.friction_bands(TRAIN)]
            tasks += [TaskDraw(g, x, mu(band)) for x in distribution.all_layouts(g)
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


class BeyondProtocol(_Grouped):
    """Greedy past what training saw: every layout the search bridges of wider gaps on a larger grid.

    Args:
        grid_size: the grid the episodes are played on (``None``: the training grid + 6).
        gaps: the gaps (``None``: the three past the training's widest; each must fit the grid).
        friction: μ of every episode (``None``: the training task's fixed μ, or its range's top).

    Only a network that does not depend on the grid (the egocentric agent, ``agent.network.view_radius``) can
    be judged on another grid; the checks refuse the others before any run.
    """

    def __init__(self, grid_size: int | None = None, gaps: Sequence[int] | None = None,
                 friction: float | None = None, gap_groups: Sequence[Sequence[int]] | None = None):
        super().__init__(gap_groups)
        self.grid_size = None if grid_size is None else int(grid_size)
        self.gaps = None if gaps is None else tuple(int(g) for g in gaps)
        self.friction = None if friction is None else float(friction)

    def judged_settings(self, settings):
        grid = settings.grid_size + 6 if self.grid_size is None else self.grid_size
        gaps = self.gaps or tuple(range(max(settings.gaps) + 1, max(settings.gaps) + 4))
        mu = settings.highest_friction if self.friction is None else self.friction
        if any(not 1 <= g <= grid - 2 for g in gaps):
            raise ValueError(f"gaps {list(gaps)} do not all fit a grid of {grid}: each in 1..{grid - 2} "
                             f"(set grid_size or gaps)")
        return settings.replace(grid_size=grid, gaps=gaps, friction=mu, friction_range=None,
                                gap_position="random", heldout_fraction=0.0)

    def tasks(self, distribution, rng):
        wider = task_distribution(self.judged_settings(distribution.settings))
        check_gap_groups(self.gap_groups, wider.settings.gaps)
        return {"": [TaskDraw(g, x, wider.settings.friction) for g in wider.settings.gaps
                     for x in wider.all_layouts(g)]}


def _centre(band: tuple[float, float]) -> float:
    return 0.5 * (band[0] + band[1])


def protocol_metrics(name: str, results: Results, gap_groups: Sequence[Sequence[int]] | None = None) -> dict[str, float]:
    """MLflow metrics of a protocol's results: ``final/<name>/[<condition>/]…`` (``final/…`` for ``report``,
    the report's Table 2 names), with the distinct constructions and interval of every gap; with ``gap_groups``,
    also each group's pooled success and what it rests on (``…success_gaps1-3``, ``…independent_gaps1-3``) and
    the mean over groups (``…success_groups_mean``)."""
    metrics = {}
    for condition, per_gap in results.items():
        prefix = ("final/" if name == "report" else f"final/{name}/") + (f"{condition}/" if condition else "")
        metrics.update(gap_metrics(per_gap, prefix, detail=True))
        if gap_groups:
            pooled = group_results(per_gap, gap_groups)
            for group in pooled:
                metrics[f"{prefix}success_gaps{group.label}"] = group.success_rate
                metrics[f"{prefix}independent_gaps{group.label}"] = group.independent
            metrics[f"{prefix}success_groups_mean"] = float(np.mean([group.success_rate for group in pooled]))
    return metrics


def format_results(name: str, results: Results, gap_groups: Sequence[Sequence[int]] | None = None) -> str:
    """A per-gap table of a protocol's results, for the terminal (and a line per group of gaps, if given)."""
    lines = [f"{name}: gap  success [95 % interval]  distinct / independent / episodes  blocks (fewest)"
             f"  return under θ* (optimum)  layouts without a bridge, left out  successes with a tower first"]
    for condition, per_gap in results.items():
        for g, r in per_gap.items():
            lines.append(f"{condition:>8} {g:>3}  {r.success_rate:5.2f} [{r.interval[0]:.2f}, {r.interval[1]:.2f}]"
                         f"  {r.distinct:>8} / {r.independent:>4} / {r.episodes:>4}"
                         f"  {r.mean_blocks:6.1f} ({r.fewest_blocks:4.1f})  {r.mean_return:6.2f} ({r.optimum:5.2f})"
                         f"  {r.excluded_layouts:>3}  {r.tower_first:5.2f}")
        for group in group_results(per_gap, gap_groups or ()):
            lines.append(f"{condition:>8} gaps {group.label}: {group.success_rate:5.2f} [{group.interval[0]:.2f}, "
                         f"{group.interval[1]:.2f}] over {group.independent} independent episodes")
    return "\n".join(lines)
