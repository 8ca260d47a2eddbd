"""Playing a policy on tasks and summarising it per gap: success, its interval, distinct constructions, return.

Runs plain :class:`~bridge.sim.BridgeSim` episodes, all at once, one batched forward pass of the policy per
step; no environment wrapper is needed to look at a policy. Which tasks to play is an evaluation protocol's
business (:mod:`bridge.agents.eval_protocols`); :func:`evaluate` is the simplest one, episodes drawn from the
training part of the task.

A greedy policy on one task always builds the same construction, so its figures rest on as many independent
episodes as there are distinct tasks, not on how often they were replayed: every :class:`GapEvaluation` says
how many distinct constructions it saw, and its interval counts independent episodes only.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from typing import Callable, Sequence

import numpy as np
import torch

from bridge.devices import module_device
from bridge.sim import THETA_STAR, BridgeSim, StabilityCache, TaskSettings
from bridge.sim.distribution import TaskDraw, draw_episode
from bridge.sim.observation import observation_planes
from bridge.sim.stability_cache import new_cache
from bridge.sim.towers import starts_with_a_tower

_THETA_STAR = np.array(THETA_STAR)
WILSON_Z = 1.959964  # 95 %

# (observation (B, C, H, W) float32, action_mask (B, 6) bool) -> logits (B, 6)
LogitsFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


@dataclasses.dataclass
class GapEvaluation:
    """Results on one gap.

    Attributes:
        gap: the gap. episodes: how many were played.
        success_rate: fraction of successful episodes.
        mean_return: mean undiscounted return under θ* (Table 2's "average return").
        mean_discounted_return: mean return under θ* discounted by γ.
        mean_actions: mean episode length.
        example: one finished episode (the first success if any, else the first), for pictures.
        distinct: distinct constructions among the episodes (task and actions).
        independent: independent episodes the rate rests on (distinct tasks when greedy, episodes when sampled).
        interval: 95 % Wilson interval of the success rate over the independent episodes.
        mean_blocks: hexagons per successful construction (NaN without a success).
        failure: one failed episode (``None`` without a failure), to see how it fails.
        optimum: the best return under θ* of the same tasks (the exact search; NaN where not computed).
        fewest_blocks: the search's fewest blocks of the same tasks (NaN where not computed or none bridges).
        excluded_layouts: layouts of this gap that no construction bridges, so never drawn (set by protocols).
        tower_first: share of the successful constructions that begin with a tower on the right support
            (:func:`bridge.sim.towers.starts_with_a_tower`; NaN without a success): at low friction, whether the
            policy builds the towers the search says the gap needs.
    """

    gap: int
    episodes: int
    success_rate: float
    mean_return: float
    mean_discounted_return: float
    mean_actions: float
    example: BridgeSim | None = None
    distinct: int = 1
    independent: int = 1
    interval: tuple[float, float] = (0.0, 1.0)
    mean_blocks: float = math.nan
    failure: BridgeSim | None = None
    optimum: float = math.nan
    fewest_blocks: float = math.nan
    excluded_layouts: int = 0
    tower_first: float = math.nan


def policy_logits(actor) -> LogitsFn:
    """The logits function of a :func:`bridge.agents.sac.make_actor` actor."""
    net = actor.module[0].module if hasattr(actor, "module") else actor
    device = module_device(net)  # the episodes are played on the CPU, the forward passes run on this

    def logits(observation: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        # Batch norm (agent=paper) must use its running statistics here, not this batch's.
        training = net.training
        net.eval()
        try:
            return net(observation.to(device), mask.to(device))[0].to(observation.device)
        finally:
            net.train(training)

    return logits


def stream_seed(seed: int, stream: str) -> int:
    """A seed for the named stream of run ``seed`` (probe, protocol, …), independent of the other streams."""
    return int.from_bytes(hashlib.sha256(f"{seed}:{stream}".encode()).digest()[:4], "little")


@torch.no_grad()
def play_episodes(
    logits_fn: LogitsFn,
    tasks: Sequence[int | TaskDraw],
    greedy: bool,
    seed: int = 0,
    settings: TaskSettings | None = None,
    cache: StabilityCache | None = None,
) -> list[BridgeSim]:
    """Play one episode per entry of ``tasks`` with the policy, all at once; return the finished simulators.

    Args:
        logits_fn: the policy's logits given observations and masks.
        tasks: each episode's task, or just its gap (the rest drawn from the training part of the task).
        greedy: take the most probable valid direction (the report's evaluation) or sample.
        seed: seed of the sampling (and of what a bare gap leaves to draw).
        settings: the task (the report's by default).
        cache: stability cache to share (by default a new one, if ``settings.cache`` is on).
    """
    settings = TaskSettings() if settings is None else settings
    rng = np.random.default_rng(seed)
    generator = torch.Generator().manual_seed(seed)
    cache = cache if cache is not None else new_cache(settings)
    sims = [BridgeSim(t.gap, settings, cache=cache, right_support_x=t.right_support_x, friction=t.friction)
            if isinstance(t, TaskDraw) else draw_episode(int(t), settings, rng, cache) for t in tasks]
    while True:
        active = [i for i, sim in enumerate(sims) if not sim.done]
        if not active:
            return sims
        obs = torch.from_numpy(np.stack([observation_planes(sims[i]) for i in active]))
        mask = torch.from_numpy(np.stack([sims[i].valid_directions() for i in active]))
        logits = logits_fn(obs, mask).masked_fill(~mask, -torch.inf)
        if greedy:
            actions = logits.argmax(-1)
        else:
            actions = torch.multinomial(torch.softmax(logits, -1), 1, generator=generator).squeeze(-1)
        for i, d in zip(active, actions.tolist()):
            sims[i].step(int(d))


def summarize(sims: Sequence[BridgeSim], greedy: bool, gamma: float = 0.9) -> dict[int, GapEvaluation]:
    """Per-gap figures of finished episodes, gaps in the order they first appear."""
    by_gap: dict[int, list[BridgeSim]] = {}
    for sim in sims:
        by_gap.setdefault(sim.gap, []).append(sim)
    return {g: _summarize_gap(g, group, greedy, gamma) for g, group in by_gap.items()}


def _summarize_gap(gap: int, group: list[BridgeSim], greedy: bool, gamma: float) -> GapEvaluation:
    rewards = [np.array([s.features for s in sim.history]) @ _THETA_STAR for sim in group]
    successes = [sim for sim in group if sim.success]
    tasks = [_task_of(sim) for sim in group]
    independent = len(set(tasks)) if greedy else len(group)
    rate = len(successes) / len(group)
    return GapEvaluation(
        gap=gap,
        episodes=len(group),
        success_rate=rate,
        mean_return=float(np.mean([r.sum() for r in rewards])),
        mean_discounted_return=float(np.mean([r @ gamma ** np.arange(len(r)) for r in rewards])),
        mean_actions=float(np.mean([s.num_actions for s in group])),
        example=successes[0] if successes else group[0],
        distinct=len({(task, tuple(sim.directions)) for task, sim in zip(tasks, group)}),
        independent=independent,
        interval=wilson_interval(rate * independent, independent),
        mean_blocks=float(np.mean([s.num_blocks for s in successes])) if successes else math.nan,
        failure=next((sim for sim in group if not sim.success), None),
        tower_first=float(np.mean([starts_with_a_tower(s) for s in successes])) if successes else math.nan,
    )


def _task_of(sim: BridgeSim) -> tuple:
    return sim.gap, sim.right_support_x, round(sim.friction, 9)


def wilson_interval(successes: float, n: int, z: float = WILSON_Z) -> tuple[float, float]:
    """The Wilson score interval of a success rate of ``successes`` out of ``n`` (``(0, 1)`` for ``n = 0``)."""
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclasses.dataclass(frozen=True)
class GroupEvaluation:
    """Gaps pooled: what a success rate of a group of gaps rests on (a suite tier's gap groups).

    Attributes:
        gaps: the group's gaps. independent: the independent episodes pooled (distinct tasks when greedy).
        successes: how many of them succeeded. success_rate: their share. interval: its 95 % Wilson interval.
    """

    gaps: tuple[int, ...]
    independent: int
    successes: float
    success_rate: float
    interval: tuple[float, float]

    @property
    def label(self) -> str:
        """``"3"`` or ``"1-3"``: the group's name in metric names."""
        return str(self.gaps[0]) if len(self.gaps) == 1 else f"{self.gaps[0]}-{self.gaps[-1]}"


def group_results(per_gap: dict[int, GapEvaluation], groups: Sequence[Sequence[int]]) -> list[GroupEvaluation]:
    """Each group's gaps pooled: successes and independent episodes summed over its gaps that were played (a
    group none of whose gaps was played is left out)."""
    pooled = []
    for group in groups:
        played = [per_gap[g] for g in group if g in per_gap]
        if not played:
            continue
        independent = sum(r.independent for r in played)
        successes = float(sum(round(r.success_rate * r.independent, 9) for r in played))
        rate = successes / independent
        pooled.append(GroupEvaluation(tuple(int(g) for g in group), independent, successes, rate,
                                      wilson_interval(successes, independent)))
    return pooled


def check_gap_groups(groups: Sequence[Sequence[int]] | None, gaps: Sequence[int]) -> None:
    """Raise ``ValueError`` unless ``groups`` (if given) are non-empty lists of increasing gaps, no gap in two,
    and every one of ``gaps`` in one (a group may name gaps the task does not have: they are not played)."""
    if groups is None:
        return
    flat = [g for group in groups for g in group]
    if any(not group for group in groups) or len(set(flat)) != len(flat) or not set(gaps) <= set(flat) or \
            any(list(group) != sorted(group) for group in groups):
        raise ValueError(f"gap_groups must put each of the task's gaps {list(gaps)} in exactly one group of "
                         f"increasing gaps; got {[list(group) for group in groups]}")


def evaluate(
    logits_fn: LogitsFn,
    settings: TaskSettings | None = None,
    episodes_per_gap: int = 100,
    greedy: bool = True,
    seed: int = 0,
    gamma: float = 0.9,
    cache: StabilityCache | None = None,
    gaps: Sequence[int] | None = None,
) -> dict[int, GapEvaluation]:
    """Play ``episodes_per_gap`` episodes on every gap, tasks drawn from the training part of ``settings``.

    Args:
        gaps: the gaps to evaluate (default: ``settings.gaps``). The others as :func:`play_episodes`.

    Returns:
        One :class:`GapEvaluation` per gap, returns under θ* (undiscounted, and discounted by ``gamma``).
    """
    settings = TaskSettings() if settings is None else settings
    gaps = settings.gaps if gaps is None else tuple(gaps)
    all_gaps = [g for g in gaps for _ in range(episodes_per_gap)]
    return summarize(play_episodes(logits_fn, all_gaps, greedy, seed, settings, cache), greedy, gamma)


def gap_metrics(results: dict[int, GapEvaluation], prefix: str, mean_suffix: str = "_mean",
                detail: bool = False) -> dict[str, float]:
    """An evaluation's success and return per gap and their means over gaps, as metrics named ``prefix…``.

    The one place that names these metrics: ``{prefix}success_gap<g>``, ``{prefix}return_gap<g>``, and the
    means ``{prefix}success{mean_suffix}``, ``{prefix}return{mean_suffix}``,
    ``{prefix}discounted_return{mean_suffix}``. A greedy evaluation with ``prefix="final/"`` is the report's
    Table 2 (``final/success_mean``, ``final/return_mean``). With ``detail``, also the distinct constructions of
    every gap, ``{prefix}distinct_gap<g>`` (what a success rate rests on), and where the planner baseline was
    computed ``{prefix}optimum{mean_suffix}`` (the best return under θ* the same tasks allow); the rest of each
    gap's detail (interval, blocks, towers, layouts left out) is the protocol's table
    (:func:`bridge.tracking.results.evaluation_table`), not a chart of one point each.
    """
    metrics = {f"{prefix}success_gap{g}": r.success_rate for g, r in results.items()}
    metrics.update({f"{prefix}return_gap{g}": r.mean_return for g, r in results.items()})
    for name, attribute in (("success", "success_rate"), ("return", "mean_return"),
                            ("discounted_return", "mean_discounted_return")):
        metrics[f"{prefix}{name}{mean_suffix}"] = float(np.mean([getattr(r, attribute) for r in results.values()]))
    if detail:
        metrics.update({f"{prefix}distinct_gap{g}": r.distinct for g, r in results.items()})
        optima = [r.optimum for r in results.values()]
        if not any(math.isnan(o) for o in optima):
            metrics[f"{prefix}optimum{mean_suffix}"] = float(np.mean(optima))
    return metrics
