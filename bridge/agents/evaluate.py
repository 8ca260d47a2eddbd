"""Evaluation as in the report's Table 2: success rate and return under θ* per gap.

Runs plain :class:`~bridge.sim.BridgeSim` episodes, all gaps at once, one batched forward pass of the policy
per step; no environment wrapper is needed to look at a policy.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Sequence

import numpy as np
import torch

from bridge.sim import THETA_STAR, BridgeSim, StabilityCache, TaskSettings
from bridge.sim.observation import observation_planes
from bridge.sim.stability_cache import new_cache

_THETA_STAR = np.array(THETA_STAR)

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
        example: one finished episode (the first), for pictures.
    """

    gap: int
    episodes: int
    success_rate: float
    mean_return: float
    mean_discounted_return: float
    mean_actions: float
    example: BridgeSim | None = None


def policy_logits(actor) -> LogitsFn:
    """The logits function of a :func:`bridge.agents.sac.make_actor` actor."""
    net = actor.module[0].module if hasattr(actor, "module") else actor

    def logits(observation: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return net(observation, mask)[0]

    return logits


@torch.no_grad()
def play_episodes(
    logits_fn: LogitsFn,
    gaps: Sequence[int],
    greedy: bool,
    seed: int = 0,
    settings: TaskSettings | None = None,
    cache: StabilityCache | None = None,
) -> list[BridgeSim]:
    """Play one episode per entry of ``gaps`` with the policy, all at once; return the finished simulators.

    Args:
        logits_fn: the policy's logits given observations and masks.
        gaps: the gap of each episode.
        greedy: take the most probable valid direction (the report's evaluation) or sample.
        seed: seed of the sampling (and of random gap positions).
        settings: the task (the report's by default).
        cache: stability cache to share (by default a new one, if ``settings.cache`` is on).
    """
    settings = TaskSettings() if settings is None else settings
    rng = np.random.default_rng(seed)
    generator = torch.Generator().manual_seed(seed)
    cache = cache if cache is not None else new_cache(settings)
    sims = [BridgeSim(int(g), settings, rng=rng, cache=cache) for g in gaps]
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
    """Play ``episodes_per_gap`` episodes on every gap with the policy (arguments as :func:`play_episodes`).

    Args:
        gaps: the gaps to evaluate (default: ``settings.gaps``).

    Returns:
        One :class:`GapEvaluation` per gap, returns under θ* (undiscounted, and discounted by ``gamma``).
    """
    settings = TaskSettings() if settings is None else settings
    gaps = settings.gaps if gaps is None else tuple(gaps)
    all_gaps = [g for g in gaps for _ in range(episodes_per_gap)]
    sims = play_episodes(logits_fn, all_gaps, greedy, seed, settings, cache)
    results = {}
    for k, g in enumerate(gaps):
        group = sims[k * episodes_per_gap : (k + 1) * episodes_per_gap]
        rewards = [np.array([s.features for s in sim.history]) @ _THETA_STAR for sim in group]
        results[g] = GapEvaluation(
            gap=g,
            episodes=episodes_per_gap,
            success_rate=float(np.mean([s.success for s in group])),
            mean_return=float(np.mean([r.sum() for r in rewards])),
            mean_discounted_return=float(np.mean([r @ gamma ** np.arange(len(r)) for r in rewards])),
            mean_actions=float(np.mean([s.num_actions for s in group])),
            example=group[0],
        )
    return results


def gap_metrics(results: dict[int, GapEvaluation], prefix: str, mean_suffix: str = "_mean") -> dict[str, float]:
    """An evaluation's success and return per gap and their means over gaps, as metrics named ``prefix…``.

    The one place that names these metrics: ``{prefix}success_gap<g>``, ``{prefix}return_gap<g>``, and the
    means ``{prefix}success{mean_suffix}``, ``{prefix}return{mean_suffix}``,
    ``{prefix}discounted_return{mean_suffix}``. A greedy evaluation with ``prefix="final/"`` is the report's
    Table 2 (``final/success_mean``, ``final/return_mean``).
    """
    metrics = {f"{prefix}success_gap{g}": r.success_rate for g, r in results.items()}
    metrics.update({f"{prefix}return_gap{g}": r.mean_return for g, r in results.items()})
    for name, attribute in (("success", "success_rate"), ("return", "mean_return"),
                            ("discounted_return", "mean_discounted_return")):
        metrics[f"{prefix}{name}{mean_suffix}"] = float(np.mean([getattr(r, attribute) for r in results.values()]))
    return metrics
