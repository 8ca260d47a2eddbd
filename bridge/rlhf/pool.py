"""The recorded pool of episodes that the reward-only mode asks about (docs/algorithm.md#the-reward-only-mode).

A pool is what a query strategy chooses from when no policy is trained: random play on the training tasks plus
the sampled episodes of a few forward-RL policies, so that it holds bridges of every gap (random play on its own
rarely bridges the wide gaps). The policies are one forward-RL training on θ*, snapshotted at a few budgets, made
once per machine and kept on disk; each seed's pool is its own draw of episodes from them and from random play,
kept on disk too and recorded in the run's folder (``pool.jsonl``), which a resumed run reads back.

θ* only trains the policies that *generate* candidates, as the synthetic teacher's θ* labels them: no reward
model, query choice or stopping reads θ*'s values here. Every episode is played on training tasks: a held-out
layout or μ never enters a pool.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import hashlib
import json
import logging
import os
from pathlib import Path
from typing import Callable, Iterator, Sequence

import numpy as np
import torch

from bridge.sim import TaskSettings
from bridge.sim.distribution import layout_cache_path, task_distribution
from bridge.sim.episode import Episode
from bridge.sim.simulator import BridgeSim, play_random_episode
from bridge.sim.stability_cache import new_cache

log = logging.getLogger(__name__)

POOL_FILE = "pool.jsonl"


@dataclasses.dataclass(frozen=True)
class PoolSettings:
    """What a seed's pool holds.

    Attributes:
        random_episodes: episodes of uniformly random play (over the valid directions).
        policy_frames: the forward-RL budgets (transitions on θ*) at which a policy is snapshotted, increasing;
            empty: random play only.
        episodes_per_policy: sampled episodes of each snapshot.
        policy_seed: the seed of the one forward-RL training the snapshots come from (shared by every seed's pool).
    """

    random_episodes: int = 1000
    policy_frames: tuple[int, ...] = (2000, 5000, 10000)
    episodes_per_policy: int = 500
    policy_seed: int = 0

    def __post_init__(self):
        object.__setattr__(self, "policy_frames", tuple(int(f) for f in self.policy_frames))
        if self.random_episodes < 0 or self.episodes_per_policy < 0:
            raise ValueError(f"pool.random_episodes={self.random_episodes}, pool.episodes_per_policy="
                             f"{self.episodes_per_policy}: allowed: ≥ 0")
        if any(b <= a for a, b in zip((0,) + self.policy_frames, self.policy_frames)):
            raise ValueError(f"pool.policy_frames={list(self.policy_frames)}: allowed: increasing budgets > 0")
        if self.size == 0:
            raise ValueError("pool.random_episodes=0 with no policy episodes: allowed: a pool of at least one episode")

    @property
    def size(self) -> int:
        """Episodes in a pool."""
        return self.random_episodes + len(self.policy_frames) * self.episodes_per_policy


def cache_folder() -> Path:
    """Where pools and their policies are kept between processes (beside the certified layouts)."""
    return layout_cache_path().parent / "pools"


@contextlib.contextmanager
def locked(path: Path) -> Iterator[None]:
    """Hold an exclusive lock on ``path``'s lock file: two jobs that need the same file make it once."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_suffix(path.suffix + ".lock"), "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _key(*parts) -> str:
    return hashlib.sha256(repr(parts).encode()).hexdigest()[:24]


def policy_snapshots(settings: TaskSettings, pool: PoolSettings, agent_key: str, make_agent: Callable,
                     train: Callable[[object, int, int], None]) -> list[dict]:
    """The actors' state dicts at ``pool.policy_frames`` of one forward-RL training, made once and kept on disk.

    Args:
        agent_key: what the agent depends on (its settings, as text): part of the cache key.
        make_agent: a new agent (seeded by the caller). train: ``train(agent, frames, seed)`` continues its
            training on θ* for ``frames`` more transitions.
    """
    if not pool.policy_frames:
        return []
    path = cache_folder() / f"policies-{_key(settings, pool.policy_frames, pool.policy_seed, agent_key)}.pt"
    with locked(path):
        if path.exists():
            return torch.load(path, weights_only=True)
        torch.manual_seed(pool.policy_seed)
        agent, done, snapshots = make_agent(), 0, []
        for frames in pool.policy_frames:
            log.info("pool: forward RL on θ* to %d transitions (once per machine)", frames)
            train(agent, frames - done, pool.policy_seed * 1_000_003 + done)
            done = frames
            snapshots.append({k: v.detach().clone() for k, v in agent.actor.state_dict().items()})
        torch.save(snapshots, path.with_suffix(".tmp"))
        os.replace(path.with_suffix(".tmp"), path)
        return snapshots


def random_play(settings: TaskSettings, count: int, rng: np.random.Generator, cache=None) -> list[Episode]:
    """``count`` episodes of uniformly random play on training tasks (gaps uniformly)."""
    distribution = task_distribution(settings)
    out = []
    for _ in range(count):
        draw = distribution.draw(rng)
        sim = BridgeSim(draw.gap, settings, cache=cache, right_support_x=draw.right_support_x, friction=draw.friction)
        play_random_episode(sim, rng)
        out.append(Episode.from_sim(sim))
    return out


def build_pool(settings: TaskSettings, pool: PoolSettings, seed: int, policies: Sequence[Callable]) -> list[Episode]:
    """Seed ``seed``'s pool: random play, then ``pool.episodes_per_policy`` sampled episodes of each policy
    (``policies``: logits functions, as :func:`bridge.agents.evaluate.policy_logits` gives), on training tasks."""
    from bridge.agents.evaluate import play_episodes

    rng, cache = np.random.default_rng([seed, 77]), new_cache(settings)
    episodes = random_play(settings, pool.random_episodes, rng, cache)
    distribution = task_distribution(settings)
    for k, logits in enumerate(policies):
        tasks = [distribution.draw(rng) for _ in range(pool.episodes_per_policy)]
        sims = play_episodes(logits, tasks, greedy=False, seed=seed * 1_000_003 + k, settings=settings, cache=cache)
        episodes += [Episode.from_sim(sim) for sim in sims]
    return episodes


def save_pool(episodes: Sequence[Episode], path: Path) -> None:
    """One JSON line an episode, written atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text("".join(json.dumps(e.to_dict()) + "\n" for e in episodes))
    os.replace(tmp, path)


def load_pool(path: Path) -> list[Episode]:
    """The episodes :func:`save_pool` wrote."""
    return [Episode.from_dict(json.loads(line)) for line in Path(path).read_text().splitlines() if line]


def recorded_pool(settings: TaskSettings, pool: PoolSettings, seed: int, run_dir: Path,
                  policies: Callable[[], Sequence[Callable]], agent_key: str) -> list[Episode]:
    """The run's pool: the one recorded in ``run_dir`` (a resumed run), else seed ``seed``'s from the disk cache
    (made there by the first run that needs it), recorded in ``run_dir``.

    Raises:
        ValueError: when the recorded pool does not hold ``pool.size`` episodes (another pool's folder).
    """
    mine = Path(run_dir) / POOL_FILE
    if mine.exists():
        episodes = load_pool(mine)
        if len(episodes) != pool.size:
            raise ValueError(f"{mine} holds {len(episodes)} episodes, the settings ask for {pool.size}: that folder "
                             f"was started with another pool; pass another name=... or delete the folder")
        log.info("pool: the %d recorded episodes of %s", len(episodes), mine)
        return episodes
    shared = cache_folder() / f"pool-{_key(settings, pool, seed, agent_key)}.jsonl"
    with locked(shared):
        if shared.exists():
            episodes = load_pool(shared)
        else:
            episodes = build_pool(settings, pool, seed, policies())
            save_pool(episodes, shared)
    save_pool(episodes, mine)
    return episodes


def pool_statistics(episodes: Sequence[Episode]) -> dict[str, float]:
    """``pool/episodes``, ``pool/bridges`` and per gap ``pool/bridges_gap<g>`` (how many of its episodes bridge)."""
    out = {"pool/episodes": float(len(episodes)), "pool/bridges": float(sum(e.success for e in episodes))}
    for gap in sorted({e.gap for e in episodes}):
        out[f"pool/bridges_gap{gap}"] = float(sum(e.success for e in episodes if e.gap == gap))
    return out
