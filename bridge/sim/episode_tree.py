"""Every episode of one task, as one tree: the nodes a reward is evaluated on, once, for all episodes at once.

A task (a gap, a layout, μ) has finitely many episodes (the block cap ends every path), all of them paths in
one tree: a node is the state after one action, its parent the state before it. :func:`episode_tree` walks the
whole tree with the simulator's own :meth:`BridgeSim.step` on a :meth:`BridgeSim.copy` of the parent, and one
stability cache for the walk, as the exact search does (:mod:`bridge.sim.search`), but without pruning: it
records every node. A reward then only has to be evaluated on the nodes (each transition of every episode
exactly once), and the discounted return of every episode is a sum along the tree
(:meth:`EpisodeTree.returns`).

The whole tree of gap 7 on the report's layout at μ 0.7 has 13 528 nodes (9 832 episodes); every layout of gaps
1–7 at μ 0.7 together, 823 028 nodes (577 100 episodes), where the search, which prunes, visits 172 903.

Many nodes look alike: the same blocks placed in another order, held alike, with the same step features. A tree
walked with its observations keeps each distinct step (observation and features) once, and every node its row
(:attr:`EpisodeTree.observation_row`): about half the nodes, and a reward that reads observations is evaluated on
those rows only.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import tempfile

import numpy as np

from bridge.sim.certificates import cache_folder
from bridge.sim.observation import observation_planes
from bridge.sim.settings import TaskSettings
from bridge.sim.simulator import BridgeSim
from bridge.sim.stability_cache import StabilityCache

# A tree larger than this is refused: a reward evaluated on it would not fit in memory either.
MAX_NODES = 2_000_000


@dataclasses.dataclass(frozen=True)
class EpisodeTree:
    """The nodes of every episode of one task, in the order the walk recorded them (a parent before its children).

    Attributes:
        gap, right_support_x, friction: the task.
        parent: ``(N,)`` the parent node of each node, ``-1`` for the root's children (the first actions).
        direction: ``(N,)`` the action that led to the node.
        depth: ``(N,)`` the step index ``t`` of that action (0 for the first).
        features: ``(N, 6)`` the transition's features φ.
        done, success: ``(N,)`` whether the episode ends at the node, and whether in success.
        blocks: ``(N,)`` the hexagons placed after the action.
        observations: ``(U, 16, H, W)`` float16, the distinct observations after an action (what a CNN reward
            reads), or ``None`` when not asked for. observation_row: ``(N,)`` each node's row of ``observations``;
            two nodes share a row when their observations and their features are equal (so a reward of the
            two reads the same input).
    """

    gap: int
    right_support_x: int
    friction: float
    parent: np.ndarray
    direction: np.ndarray
    depth: np.ndarray
    features: np.ndarray
    done: np.ndarray
    success: np.ndarray
    blocks: np.ndarray
    observations: np.ndarray | None = None
    observation_row: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.parent)

    def node_observations(self) -> np.ndarray:
        """``(N, 16, H, W)``: the observation after every node's action (a copy; the tree keeps the distinct ones)."""
        if self.observations is None:
            raise ValueError("the tree was walked without observations (observations=True)")
        return self.observations[self.observation_row]

    def row_nodes(self) -> np.ndarray:
        """``(U,)``: the first node of each row of :attr:`observations` (its features are every such node's)."""
        first = np.empty(len(self.observations), dtype=np.int64)
        first[self.observation_row[::-1]] = np.arange(len(self) - 1, -1, -1)
        return first

    @property
    def leaves(self) -> np.ndarray:
        """The nodes where an episode ends: one per episode of the task."""
        return np.flatnonzero(self.done)

    def returns(self, rewards: np.ndarray, gamma: float) -> np.ndarray:
        """``Σ_t γ^t r_t`` from the root to every node (``rewards``: one per node); at a leaf, its episode's return."""
        rewards = np.asarray(rewards, dtype=np.float64)
        values = np.zeros(len(self), dtype=np.float64)
        for t in range(int(self.depth.max()) + 1 if len(self) else 0):
            at = np.flatnonzero(self.depth == t)
            before = np.where(self.parent[at] >= 0, values[np.maximum(self.parent[at], 0)], 0.0)
            values[at] = before + gamma**t * rewards[at]
        return values

    def directions(self, node: int) -> tuple[int, ...]:
        """The actions of the episode that reaches ``node``, first to last."""
        path = []
        while node >= 0:
            path.append(int(self.direction[node]))
            node = int(self.parent[node])
        return tuple(reversed(path))


def episode_tree(gap: int, settings: TaskSettings, right_support_x: int, friction: float | None = None,
                 observations: bool = False, cache: StabilityCache | None = None,
                 max_nodes: int = MAX_NODES) -> EpisodeTree:
    """The whole tree of the task ``(gap, right_support_x, μ)``.

    Args:
        settings: grid, block cap and solver path; μ is ``friction`` when given, else ``settings.friction``.
        observations: also record the observation after every action (16 planes, as float16), each distinct step
            once (:attr:`EpisodeTree.observation_row`).
        cache: the stability verdicts to share (a new cache by default).
        max_nodes: refuse a larger tree.

    Raises:
        ValueError: for a task whose tree has more than ``max_nodes`` nodes.
    """
    changes = {"gap_position": "right", "friction_range": None}
    if friction is not None:
        changes["friction"] = float(friction)
    task = settings.replace(**changes)
    root = BridgeSim(gap, task, cache=cache if cache is not None else StabilityCache(), right_support_x=right_support_x)
    parent, direction, depth, features, done, success, blocks, planes, rows = [], [], [], [], [], [], [], [], []
    seen: dict[bytes, int] = {}  # a distinct step's bytes (planes, features) → its row
    stack = [(root, -1)]
    while stack:
        sim, above = stack.pop()
        for d in np.flatnonzero(sim.valid_directions()):
            if len(parent) >= max_nodes:
                raise ValueError(f"the task (gap {gap}, layout {right_support_x}, μ {task.friction}) has more than "
                                 f"{max_nodes} nodes")
            child = sim.copy()
            step = child.step(int(d))
            parent.append(above), direction.append(int(d)), depth.append(sim.num_actions)
            features.append(step.features), done.append(child.done), success.append(child.success)
            blocks.append(child.num_blocks)
            if observations:
                view = observation_planes(child).astype(np.float16)
                row = seen.setdefault(view.tobytes() + np.asarray(step.features, dtype=np.float32).tobytes(),
                                      len(seen))
                if row == len(planes):
                    planes.append(view)
                rows.append(row)
            if not child.done:
                stack.append((child, len(parent) - 1))
    return EpisodeTree(
        gap=root.gap, right_support_x=root.right_support_x, friction=float(task.friction),
        parent=np.asarray(parent, dtype=np.int64), direction=np.asarray(direction, dtype=np.int8),
        depth=np.asarray(depth, dtype=np.int16), features=np.asarray(features, dtype=np.float32).reshape(-1, 6),
        done=np.asarray(done, dtype=bool), success=np.asarray(success, dtype=bool),
        blocks=np.asarray(blocks, dtype=np.int16), observations=np.stack(planes) if planes else None,
        observation_row=np.asarray(rows, dtype=np.int32) if planes else None)


ARRAYS = ("parent", "direction", "depth", "features", "done", "success", "blocks")
OBSERVATION_ARRAYS = ("observations", "observation_row")


def cached_episode_tree(gap: int, settings: TaskSettings, right_support_x: int, friction: float | None = None,
                        cache: StabilityCache | None = None, observations: bool = False) -> EpisodeTree:
    """:func:`episode_tree`, kept on disk beside the certified layouts (``$BRIDGE_CACHE_DIR`` or the user's cache
    folder), keyed by what the tree depends on: a task is walked once per machine, and once more the first time its
    observations are asked for (they are kept in a second file, compressed: about 0.1 kB a node)."""
    mu = float(settings.friction if friction is None else friction)
    key = (f"grid {settings.grid_size}, max_blocks {settings.max_blocks}, backend {settings.backend}, "
           f"solver {settings.solver}, gap {gap}, layout {right_support_x}, friction {mu!r}")
    path = cache_folder() / "episode_trees" / f"{hashlib.sha256(key.encode()).hexdigest()[:24]}.npz"
    planes_path = path.with_name(path.stem + "-observations.npz")
    arrays = _read(path, ARRAYS)
    if arrays is not None and observations:
        seen = _read(planes_path, OBSERVATION_ARRAYS)
        arrays = None if seen is None else {**arrays, **seen}
    if arrays is not None:
        return EpisodeTree(gap=gap, right_support_x=right_support_x, friction=mu, **arrays)
    tree = episode_tree(gap, settings, right_support_x, friction=mu, cache=cache, observations=observations)
    _write(path, {name: getattr(tree, name) for name in ARRAYS})
    if observations:
        _write(planes_path, {name: getattr(tree, name) for name in OBSERVATION_ARRAYS})
    return tree


def _read(path, names) -> dict[str, np.ndarray] | None:
    try:
        with np.load(path) as saved:
            return {name: saved[name] for name in names}
    except (OSError, KeyError, ValueError, EOFError):
        return None


def _write(path, arrays: dict[str, np.ndarray]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile(dir=path.parent, suffix=".npz", delete=False) as handle:
        np.savez_compressed(handle, **arrays)
    os.replace(handle.name, path)  # whole or not at all, with several processes writing the same tree
