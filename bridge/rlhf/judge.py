"""The exact judge of a learned reward: what a perfect optimiser of it would build, on every episode of a task.

No policy and no seed of SAC enters the figure. For a task (gap, layout, μ), every episode is a path in one
finite tree (:mod:`bridge.sim.episode_tree`); the learned reward is evaluated once on every node, in batches,
and the discounted return of every episode follows along the tree. Then, against θ* on the same tree with the
same γ:

- the episode the learned reward ranks first (its *optimum*): is it a bridge, with how many blocks against the
  fewest, and its **regret**, the θ* optimum's return minus that episode's θ* return (0 when it is as good);
- the **rank agreement** of the two returns over the task's episodes (Kendall's τ-b), and the **preference
  accuracy** over pairs of them that θ* orders strictly (every pair, or a fixed sample of them).

The judge *measures*: θ* and the trees are read here only to score what was learned. Nothing it computes may
reach training, query choice or stopping; the loop logs it after a round's work is done (``reward_exact/*``),
and a test trains a tiny run with the judge on and off to the same bits.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Sequence

import numpy as np
import torch

from bridge.agents.evaluate import wilson_interval
from bridge.sim import THETA_STAR, TaskSettings
from bridge.sim.distribution import HELDOUT, TRAIN, task_distribution
from bridge.sim.episode_tree import EpisodeTree, cached_episode_tree
from bridge.sim.stability_cache import StabilityCache

# Pairs of episodes of one task on which the preference accuracy is measured (all of them when fewer exist).
ACCURACY_PAIRS = 20_000
# Nodes a reward sees in one pass.
BATCH_NODES = 8192
# The planes of the trees an ExactJudge keeps in memory for a reward that reads observations (the rest are read
# from disk again at each judgement).
KEEP_PLANES_BYTES = 2 * 2**30

Reward = Callable[[torch.Tensor, "torch.Tensor | None"], torch.Tensor]


@dataclasses.dataclass(frozen=True)
class CellJudgement:
    """The exact judgement of a reward on one task.

    Attributes:
        gap, right_support_x, friction: the task. part: ``"train"`` or ``"heldout"`` (or ``""``).
        episodes: how many episodes the task has (all were scored).
        bridged: whether the learned optimum is a bridge. blocks: its hexagons. fewest: the fewest of any bridge
            of the task (``None``: the task has none).
        regret: θ* optimum return minus the learned optimum's θ* return (≥ 0).
        optimum_return: the learned optimum's θ* return. best_return: the θ* optimum's.
        tau: Kendall's τ-b of the learned and θ* returns over the task's episodes.
        accuracy: the share of the sampled pairs θ* orders strictly that the learned returns order alike
            (a tie counts one half). pairs: how many pairs that rests on.
        directions: the learned optimum's actions. best_directions: the θ* optimum's.
    """

    gap: int
    right_support_x: int
    friction: float
    part: str
    episodes: int
    bridged: bool
    blocks: int
    fewest: int | None
    regret: float
    optimum_return: float
    best_return: float
    tau: float
    accuracy: float
    pairs: int
    directions: tuple[int, ...]
    best_directions: tuple[int, ...]


def node_rewards(reward: Reward, tree: EpisodeTree, device: torch.device | str = "cpu",
                 needs_observations: bool = False) -> np.ndarray:
    """``reward(features, next_observation)`` on every node of ``tree``, in batches of :data:`BATCH_NODES`; a
    reward that reads observations is evaluated once on each of the tree's distinct steps
    (:attr:`EpisodeTree.observation_row`).

    Raises:
        ValueError: when the reward reads observations and the tree has none.
    """
    if needs_observations and tree.observations is None:
        raise ValueError("this reward reads the observation after each step: build the tree with observations=True")
    features = tree.features[tree.row_nodes()] if needs_observations else tree.features
    out = np.empty(len(features), dtype=np.float64)
    with torch.no_grad():
        for start in range(0, len(features), BATCH_NODES):
            part = slice(start, start + BATCH_NODES)
            observations = None
            if needs_observations:
                observations = torch.from_numpy(tree.observations[part].astype(np.float32)).to(device)
            out[part] = reward(torch.from_numpy(features[part]).to(device), observations).double().cpu().numpy()
    return out[tree.observation_row] if needs_observations else out


def judge_tree(tree: EpisodeTree, rewards: np.ndarray, gamma: float, part: str = "", seed: int = 0,
               theta: Sequence[float] = THETA_STAR) -> CellJudgement:
    """The judgement of the learned per-node ``rewards`` on ``tree`` (:func:`node_rewards`) against ``theta``.

    Ties between episodes of the same learned return go to the first in the tree's order, for the learned
    optimum as for θ*'s.
    """
    leaves = tree.leaves
    learned = tree.returns(rewards, gamma)[leaves]
    truth = tree.returns(tree.features.astype(np.float64) @ np.asarray(theta, dtype=np.float64), gamma)[leaves]
    mine, best = int(np.argmax(learned)), int(np.argmax(truth))
    success = tree.success[leaves]
    fewest = int(tree.blocks[leaves][success].min()) if success.any() else None
    accuracy, pairs = preference_accuracy(learned, truth, np.random.default_rng(seed))
    return CellJudgement(
        gap=tree.gap, right_support_x=tree.right_support_x, friction=tree.friction, part=part,
        episodes=len(leaves), bridged=bool(success[mine]), blocks=int(tree.blocks[leaves][mine]), fewest=fewest,
        regret=float(max(truth[best] - truth[mine], 0.0)), optimum_return=float(truth[mine]),
        best_return=float(truth[best]), tau=kendall_tau(learned, truth), accuracy=accuracy, pairs=pairs,
        directions=tree.directions(int(leaves[mine])), best_directions=tree.directions(int(leaves[best])))


def kendall_tau(a: np.ndarray, b: np.ndarray) -> float:
    """Kendall's τ-b of two score vectors (NaN when either is constant)."""
    from scipy.stats import kendalltau

    if len(a) < 2 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return float("nan")
    return float(kendalltau(a, b).statistic)


def preference_accuracy(learned: np.ndarray, truth: np.ndarray, rng: np.random.Generator,
                        pairs: int = ACCURACY_PAIRS) -> tuple[float, int]:
    """How often ``learned`` orders pairs of episodes as ``truth`` does, over pairs ``truth`` orders strictly.

    Every pair when there are at most ``pairs`` of them, else ``pairs`` drawn (with replacement) by ``rng``.
    A tie of the learned returns counts one half. Returns the share and the number of pairs (NaN, 0 for none).
    """
    n = len(truth)
    if n < 2:
        return float("nan"), 0
    if n * (n - 1) // 2 <= pairs:
        i, j = np.triu_indices(n, k=1)
    else:
        i, j = rng.integers(0, n, size=pairs), rng.integers(0, n, size=pairs)
    strict = truth[i] != truth[j]
    i, j = i[strict], j[strict]
    if not len(i):
        return float("nan"), 0
    agree = np.sign(learned[i] - learned[j]) * np.sign(truth[i] - truth[j])
    return float(np.mean(np.where(agree == 0, 0.5, agree > 0))), int(len(i))


@dataclasses.dataclass(frozen=True)
class GapSummary:
    """The judgements of one gap (and part) summarised.

    Attributes:
        gap, part: what it summarises. cells: the tasks judged (those with a bridge). bridged: how many of their
        learned optima bridge. success: that share, with its 95 % Wilson interval ``(low, high)``.
        regret: the mean regret, with the 95 % interval of the mean (t, over the tasks).
        tau, accuracy: the means over the tasks.
    """

    gap: int
    part: str
    cells: int
    bridged: int
    success: float
    success_interval: tuple[float, float]
    regret: float
    regret_interval: tuple[float, float]
    tau: float
    accuracy: float


def summarise(judgements: Sequence[CellJudgement]) -> list[GapSummary]:
    """Per gap and part, over the tasks that have a bridge (a task with none cannot be solved by any reward)."""
    groups: dict[tuple[int, str], list[CellJudgement]] = {}
    for j in judgements:
        if j.fewest is not None:
            groups.setdefault((j.gap, j.part), []).append(j)
    out = []
    for (gap, part), cells in sorted(groups.items()):
        bridged = sum(j.bridged for j in cells)
        regrets = np.array([j.regret for j in cells])
        out.append(GapSummary(
            gap=gap, part=part, cells=len(cells), bridged=bridged, success=bridged / len(cells),
            success_interval=wilson_interval(bridged, len(cells)), regret=float(regrets.mean()),
            regret_interval=mean_interval(regrets), tau=float(np.nanmean([j.tau for j in cells])),
            accuracy=float(np.nanmean([j.accuracy for j in cells]))))
    return out


def mean_interval(values: np.ndarray) -> tuple[float, float]:
    """The 95 % t interval of the mean of ``values`` (the mean itself for one value)."""
    from scipy.stats import t

    n, mean = len(values), float(np.mean(values))
    if n < 2:
        return mean, mean
    half = float(t.ppf(0.975, n - 1) * np.std(values, ddof=1) / math.sqrt(n))
    return mean - half, mean + half


def family_tasks(settings: TaskSettings, parts: Sequence[str]) -> list[tuple[str, int, int, float]]:
    """``(part, gap, layout, μ)`` of every task of the family's ``parts``, μ at the centre of each band: the training
    layouts at the training bands; held out, the held-out layouts at the training bands and every layout at the
    held-out bands (what ``eval=heldout`` plays)."""
    distribution = task_distribution(settings)
    centres = {part: [(low + high) / 2 for low, high in distribution.friction_bands(part)] for part in (TRAIN, HELDOUT)}
    out = []
    for part in parts:
        for gap in settings.gaps:
            if part == TRAIN:
                out += [(part, gap, x, mu) for x in distribution.layouts(gap, TRAIN) for mu in centres[TRAIN]]
            else:
                out += [(part, gap, x, mu) for x in distribution.layouts(gap, HELDOUT) for mu in centres[TRAIN]]
                out += [(part, gap, x, mu) for x in distribution.all_layouts(gap) for mu in centres[HELDOUT]]
    return out


class ExactJudge:
    """The judge of a loop's reward, round after round, on a task family's tasks (a measurement only).

    The trees are walked once per machine and kept on disk (:func:`cached_episode_tree`), and in memory here: a
    linear reward's (features only) all of them; a reward that reads observations needs each distinct step's
    planes too (8 kB a step, as float16, about half as many steps as nodes), kept up to :data:`KEEP_PLANES_BYTES`
    in all, the first tasks first; a task beyond that is read from disk again at each judgement and let go.

    Args:
        settings: the task family (both parts when it holds something out).
        gamma: the agent's γ. tasks_per_part: judge at most this many tasks of each part, a fixed sample drawn by
            ``seed`` (``None``: all of them). parts: the parts to judge (default: both where the family holds
            something out, else the training part).
    """

    def __init__(self, settings: TaskSettings, gamma: float, tasks_per_part: int | None = None, seed: int = 0,
                 parts: Sequence[str] | None = None):
        if parts is None:
            parts = (TRAIN, HELDOUT) if task_distribution(settings).holds_out_anything() else (TRAIN,)
        tasks = family_tasks(settings, parts)
        if tasks_per_part is not None:
            rng, kept = np.random.default_rng(seed), []
            for part in parts:
                mine = [t for t in tasks if t[0] == part]
                keep = sorted(rng.choice(len(mine), size=min(tasks_per_part, len(mine)), replace=False))
                kept += [mine[i] for i in keep]
            tasks = kept
        self.settings, self.gamma, self.tasks = settings, gamma, tasks
        self.cache = StabilityCache()
        self._trees: dict[tuple, EpisodeTree] = {}
        self._planes: dict[tuple, EpisodeTree] = {}  # trees with their planes, within KEEP_PLANES_BYTES

    def tree(self, gap: int, x: int, mu: float, observations: bool) -> EpisodeTree:
        if observations:
            if (gap, x, mu) in self._planes:
                return self._planes[gap, x, mu]
            tree = cached_episode_tree(gap, self.settings, x, friction=mu, cache=self.cache, observations=True)
            kept = sum(t.observations.nbytes for t in self._planes.values())
            if tree.observations is not None and kept + tree.observations.nbytes <= KEEP_PLANES_BYTES:
                self._planes[gap, x, mu] = tree
            return tree
        if (gap, x, mu) not in self._trees:
            self._trees[gap, x, mu] = cached_episode_tree(gap, self.settings, x, friction=mu, cache=self.cache)
        return self._trees[gap, x, mu]

    def judge_task(self, ensemble, part: str, gap: int, x: int, mu: float) -> CellJudgement:
        """One task's judgement of ``ensemble``'s mean reward (no gradient, no random draw of torch's)."""
        tree = self.tree(gap, x, mu, ensemble.needs_observations)
        rewards = node_rewards(ensemble.stacked_mean, tree, ensemble.device, ensemble.needs_observations)
        return judge_tree(tree, rewards, self.gamma, part=part)

    def judge(self, ensemble) -> list[CellJudgement]:
        """Every task's judgement (:meth:`judge_task`)."""
        return [self.judge_task(ensemble, *task) for task in self.tasks]


def judge_metrics(judgements: Sequence[CellJudgement], prefix: str = "reward_exact") -> dict[str, float]:
    """``<prefix>/<part>_success_gap<g>`` (and regret, tau, accuracy) per gap, and per part the means over its
    gaps: ``<prefix>/<part>_success``, ``<prefix>/<part>_regret``, ``<prefix>/<part>_tau``, with
    ``<prefix>/<part>_tasks``, the tasks (with a bridge) those rest on."""
    summaries, out = summarise(judgements), {}
    for s in summaries:
        for name in ("success", "regret", "tau", "accuracy"):
            out[f"{prefix}/{s.part}_{name}_gap{s.gap}"] = float(getattr(s, name))
    for part in sorted({s.part for s in summaries}):
        mine = [s for s in summaries if s.part == part]
        for name in ("success", "regret", "tau"):
            out[f"{prefix}/{part}_{name}"] = float(np.nanmean([getattr(s, name) for s in mine]))
        out[f"{prefix}/{part}_tasks"] = float(sum(s.cells for s in mine))
    return out
