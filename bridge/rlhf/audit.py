"""Is it the reward or the policy? A learned reward judged against the exact search, layout by layout.

Where a policy trained on a learned reward fails a bridgeable task, either the reward ranks a bridge below what
the policy built (the reward is wrong there, and the policy did its job), or it ranks the bridge higher and the
policy did not find it. :func:`audit_reward` plays the greedy policy on every layout of the task's gaps, rebuilds
the search's fewest-block bridge of the same layout (:mod:`bridge.sim.search`), and scores both under the
learned reward and under θ*. It can also play sampled episodes on every layout: more failures, from the
distribution the policy was trained on, each ranked against the layout's bridge.
"""

from __future__ import annotations

import collections
import dataclasses
from typing import Iterable, Mapping, Sequence

import numpy as np
import torch

from bridge.agents.evaluate import LogitsFn, play_episodes
from bridge.rlhf.preferences import Comparison, EpisodeBatch
from bridge.rlhf.reward_models import RewardEnsemble
from bridge.sim import THETA_STAR, TaskSettings
from bridge.sim.distribution import PARTS, TaskDraw, task_distribution
from bridge.sim.episode import Episode
from bridge.sim.search import solve_layout


@dataclasses.dataclass(frozen=True)
class LayoutAudit:
    """One layout: what the policy built, the search's fewest-block bridge, and both returns under each reward.

    Attributes:
        part: ``"train"`` or ``"heldout"``. gap, right_support_x: the task.
        policy_success, policy_blocks: the greedy policy's episode.
        fewest_blocks: the search's bridge.
        policy_learned, fewest_learned: discounted returns under the learned reward.
        policy_theta, fewest_theta: the same under θ*.
        same: the policy built exactly the search's bridge (the same directions).
        sampled_failed: of the sampled episodes played on the layout, those that failed.
        sampled_ranked_above: of those, the ones the learned reward scores at least as high as the bridge.
        labelled: episodes on this layout among the compared ones the reward was fitted on (``None``: not given).
        labelled_bridges: of those, the ones that bridged the gap: the successes the teacher was shown there.
        sampled: the sampled episodes played on the layout (0: none), of which ``sampled - sampled_failed`` bridged.
    """

    part: str
    gap: int
    right_support_x: int
    policy_success: bool
    policy_blocks: int
    fewest_blocks: int
    policy_learned: float
    fewest_learned: float
    policy_theta: float
    fewest_theta: float
    same: bool
    sampled_failed: int = 0
    sampled_ranked_above: int = 0
    labelled: int | None = None
    labelled_bridges: int | None = None
    sampled: int = 0

    @property
    def reward_prefers_policy(self) -> bool:
        """What the policy built is another construction, and the learned reward scores it at least as high."""
        return not self.same and self.policy_learned >= self.fewest_learned


def labelled_layouts(comparisons: Iterable[Comparison], bridged: bool = False) -> collections.Counter:
    """How many of the compared episodes were played on each layout, keyed by (gap, right support x); with
    ``bridged``, only those that bridged the gap."""
    return collections.Counter((e.gap, e.right_support_x) for c in comparisons for e in (c.first, c.second)
                               if e.success or not bridged)


def audit_reward(logits_fn: LogitsFn, reward: RewardEnsemble, settings: TaskSettings, gamma: float,
                 parts: Sequence[str] = PARTS, theta: Sequence[float] = THETA_STAR, sampled: int = 0,
                 seed: int = 0, labelled: Mapping[tuple[int, int], int] | None = None,
                 labelled_bridges: Mapping[tuple[int, int], int] | None = None) -> list[LayoutAudit]:
    """Every bridgeable layout of every gap of ``settings`` (at its μ), in ``parts`` of its task distribution.

    Args:
        logits_fn: the policy (:func:`bridge.agents.evaluate.policy_logits`), played greedily.
        reward: the learned reward; its members' mean is what the policy was trained on, so a return under it
            is the mean of the members' returns.
        gamma: the discount of the returns (the run's ``rlhf.gamma``).
        sampled: sampled (not greedy) episodes of the policy to play on every layout as well, seeded by ``seed``.
        labelled: the episodes of the reward's labels per layout (:func:`labelled_layouts`), shown beside each.
        labelled_bridges: of those, the ones that bridged (``labelled_layouts(..., bridged=True)``), summed per gap.

    Raises:
        ValueError: for a part that is not ``"train"`` or ``"heldout"``.
    """
    unknown = [p for p in parts if p not in PARTS]
    if unknown:
        raise ValueError(f"unknown part(s) {unknown}; allowed: {', '.join(PARTS)}")
    distribution, theta = task_distribution(settings), np.asarray(theta, dtype=np.float64)
    tasks = [(part, TaskDraw(gap, x, settings.friction)) for part in parts for gap in settings.gaps
             for x in distribution.layouts(gap, part)]
    layouts = [task for _, task in tasks]
    played = play_episodes(logits_fn, layouts, greedy=True, settings=settings)
    samples = [play_episodes(logits_fn, layouts, greedy=False, seed=seed + k, settings=settings) for k in range(sampled)]
    rows = []
    for i, ((part, task), sim) in enumerate(zip(tasks, played)):
        solution = solve_layout(task.gap, settings, task.right_support_x, theta=None)
        if not solution.solvable:  # a distribution keeps only bridgeable layouts; a search that gave up is left out
            continue
        bridge = solution.replay()
        failures = [Episode.from_sim(s[i]) for s in samples if not s[i].success]
        episodes = [Episode.from_sim(sim), Episode.from_sim(bridge)] + failures
        batch = EpisodeBatch.of(episodes, gamma, with_observations=reward.needs_observations).to(reward.device)
        with torch.no_grad():
            learned = torch.stack([m.returns(batch) for m in reward.members]).mean(0).tolist()
        rows.append(LayoutAudit(part, task.gap, task.right_support_x, bool(sim.success), sim.num_blocks,
                                bridge.num_blocks, learned[0], learned[1],
                                episodes[0].discounted_return(theta, gamma), episodes[1].discounted_return(theta, gamma),
                                sim.directions == bridge.directions, len(failures),
                                sum(r >= learned[1] for r in learned[2:]),
                                None if labelled is None else labelled.get((task.gap, task.right_support_x), 0),
                                None if labelled_bridges is None else labelled_bridges.get((task.gap, task.right_support_x), 0),
                                sampled))
    return rows


def format_audit(rows: Sequence[LayoutAudit]) -> str:
    """One line per layout (with how many of its sampled episodes bridged, where some were played), then, over the
    layouts the policy failed, how often the reward is to blame (and, where the rows say how many labelled episodes
    each layout had, how many of the failed layouts had none, and how many of each gap's labelled episodes bridged
    it: a gap whose labels hold no bridge never showed the teacher one)."""
    counted = bool(rows) and all(r.labelled is not None for r in rows)
    sampled = any(r.sampled for r in rows)
    lines = ["part     gap  x " + (" labelled" if counted else "") + (" sampled bridged" if sampled else "") +
             "  policy: bridged blocks learned   θ*  | fewest bridge: blocks learned   θ*  | learned reward prefers"]
    for r in rows:
        lines.append(f"{r.part:8s} {r.gap:3d} {r.right_support_x:2d} " + (f"{r.labelled:9d}" if counted else "") +
                     (f"{f'{r.sampled - r.sampled_failed} of {r.sampled}':>16s}" if sampled else "") +
                     f"  {'yes' if r.policy_success else 'no':>6s} "
                     f"{r.policy_blocks:6d} {r.policy_learned:7.2f} {r.policy_theta:5.2f} | {r.fewest_blocks:14d} "
                     f"{r.fewest_learned:7.2f} {r.fewest_theta:5.2f} | "
                     f"{'(the same)' if r.same else 'the policy' if r.reward_prefers_policy else 'the bridge'}")
    failed = [r for r in rows if not r.policy_success]
    blamed = sum(r.reward_prefers_policy for r in failed)
    if counted and all(r.labelled_bridges is not None for r in rows):
        gaps = sorted({r.gap for r in rows})
        lines.append("labels: episodes that bridged, of the labelled ones, per gap: " + ", ".join(
            f"gap {g} {sum(r.labelled_bridges for r in rows if r.gap == g)} of {sum(r.labelled for r in rows if r.gap == g)}"
            for g in gaps))
    if counted:
        train = [r for r in rows if r.part == "train"]
        lines.append(f"labels: episodes on {sum(r.labelled > 0 for r in train)} of the {len(train)} training layouts; "
                     f"{sum(r.labelled == 0 for r in failed)} of the {len(failed)} failed layouts had none")
    lines.append(f"the policy failed {len(failed)} of {len(rows)} bridgeable layouts; on {blamed} of them the "
                 f"learned reward scores its failure at least as high as the search's bridge (the reward is wrong "
                 f"there), on {len(failed) - blamed} it prefers the bridge (the policy did not find it)")
    sampled_failed = sum(r.sampled_failed for r in rows)
    if sampled_failed:
        above = sum(r.sampled_ranked_above for r in rows)
        where = sorted({(r.gap, r.right_support_x) for r in rows if r.sampled_ranked_above})
        lines.append(f"sampled episodes: {sampled_failed} failed; the learned reward scores {above} of them at least as "
                     f"high as the layout's bridge" + (f" (gap, x: {', '.join(f'{g} {x}' for g, x in where)})"
                                                       if where else ""))
    return "\n".join(lines)
