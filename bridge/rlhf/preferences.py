"""Comparisons, their durable log, and the Bradley–Terry preference model (docs/algorithm.md)."""

from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import torch

from bridge.sim.episode import Episode
from bridge.sim.features import NUM_FEATURES
from bridge.sim.observation import observation_planes


@dataclasses.dataclass(frozen=True)
class Comparison:
    """Two episodes and the preference μ for the first (1: first, 0.5: same, 0: second).

    Attributes:
        round: the RLHF round that asked. index: its position in that round (with ``round``, its identity).
        first, second: the episodes. label: μ. source: who answered ("synthetic", "human:<name>").
        time: when the answer arrived (Unix time).
    """

    round: int
    index: int
    first: Episode
    second: Episode
    label: float
    source: str
    time: float

    def to_dict(self) -> dict:
        return {"round": self.round, "index": self.index, "first": self.first.to_dict(),
                "second": self.second.to_dict(), "label": self.label, "source": self.source, "time": self.time}

    @classmethod
    def from_dict(cls, d: dict) -> "Comparison":
        return cls(int(d["round"]), int(d["index"]), Episode.from_dict(d["first"]), Episode.from_dict(d["second"]),
                   float(d["label"]), str(d["source"]), float(d["time"]))


class PreferenceLog:
    """Every comparison of a run, one JSON line each, flushed to disk as it arrives.

    A comparison is identified by ``(round, index)``; adding one that is already logged is a no-op, which lets
    a resumed round re-derive its comparisons without doubling them.

    Args:
        path: the JSONL file (created if missing; an unreadable last line, from a kill mid-write, is ignored).
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.comparisons: list[Comparison] = []
        if self.path.exists():
            for line in self.path.read_text().splitlines():
                try:
                    self.comparisons.append(Comparison.from_dict(json.loads(line)))
                except (json.JSONDecodeError, KeyError):
                    continue  # a torn last line: that comparison is asked again
        self._keys = {(c.round, c.index) for c in self.comparisons}

    def __len__(self) -> int:
        return len(self.comparisons)

    def has(self, round: int, index: int) -> bool:
        """True if comparison ``(round, index)`` is logged."""
        return (round, index) in self._keys

    def add(self, comparisons: Iterable[Comparison]) -> None:
        """Append new comparisons and fsync before returning."""
        new = [c for c in comparisons if (c.round, c.index) not in self._keys]
        if not new:
            return
        with self.path.open("a") as f:
            for c in new:
                f.write(json.dumps(c.to_dict()) + "\n")
            f.flush()
            os.fsync(f.fileno())
        self.comparisons += new
        self._keys |= {(c.round, c.index) for c in new}

    def latest(self, n: int) -> list[Comparison]:
        """The last ``n`` comparisons (the report's FIFO buffer of 100)."""
        return self.comparisons[-n:] if n > 0 else []


@dataclasses.dataclass
class EpisodeBatch:
    """Episodes padded to a common length, as reward models read them.

    Attributes:
        features: ``(E, T, 6)`` float32. mask: ``(E, T)`` True for real transitions.
        discounts: ``(T,)`` ``γ^t``. observations: ``(E, T, C, H, W)`` next observations, or ``None``.
    """

    features: torch.Tensor
    mask: torch.Tensor
    discounts: torch.Tensor
    observations: torch.Tensor | None = None

    _discounted: torch.Tensor | None = None

    @property
    def discounted_features(self) -> torch.Tensor:
        """``Σ_t γ^t φ_t`` per episode, ``(E, 6)``: a linear reward's return is this times w."""
        if self._discounted is not None:
            return self._discounted
        return (self.features * (self.mask * self.discounts)[..., None]).sum(1)

    def precomputed(self) -> "EpisodeBatch":
        """The same batch with its discounted features computed once (for many passes)."""
        self._discounted = self.discounted_features
        return self

    @classmethod
    def of(cls, episodes: Sequence[Episode], gamma: float, with_observations: bool = False) -> "EpisodeBatch":
        """Build the batch; observations (replayed from the simulator) only when asked for.

        Raises:
            ValueError: for no episodes (a batch has at least one).
        """
        if not episodes:
            raise ValueError("an EpisodeBatch needs at least one episode; got none")
        length = max(len(e) for e in episodes)
        features = np.zeros((len(episodes), length, NUM_FEATURES), dtype=np.float32)
        mask = np.zeros((len(episodes), length), dtype=bool)
        for i, e in enumerate(episodes):
            features[i, : len(e)] = e.features
            mask[i, : len(e)] = True
        observations = None
        if with_observations:
            observations = torch.from_numpy(np.stack([_next_observations(e, length) for e in episodes]))
        return cls(torch.from_numpy(features), torch.from_numpy(mask), gamma ** torch.arange(length).float(),
                   observations)

    def to(self, device: torch.device | str) -> "EpisodeBatch":
        """The same batch on ``device`` (itself if it is there already)."""
        if self.features.device == torch.device(device):
            return self
        move = lambda t: None if t is None else t.to(device)  # noqa: E731
        return EpisodeBatch(move(self.features), move(self.mask), move(self.discounts), move(self.observations),
                            move(self._discounted))

    def subset(self, index: torch.Tensor) -> "EpisodeBatch":
        """The episodes at ``index``."""
        obs = None if self.observations is None else self.observations[index]
        discounted = None if self._discounted is None else self._discounted[index]
        return EpisodeBatch(self.features[index], self.mask[index], self.discounts, obs, discounted)


def _next_observations(episode: Episode, length: int) -> np.ndarray:
    """The observation after each transition of ``episode``, zero-padded to ``length``."""
    sim = episode.start()  # stepped below, one plane set a step
    planes = observation_planes(sim)
    out = np.zeros((length, *planes.shape), dtype=np.float32)
    for t, d in enumerate(episode.directions):
        sim.step(d)
        out[t] = observation_planes(sim)
    return out


def bradley_terry_loss(return_first: torch.Tensor, return_second: torch.Tensor, label: torch.Tensor) -> torch.Tensor:
    """Cross-entropy of ``P(first ≻ second) = σ(R̂₁ − R̂₂)`` against the soft label μ, averaged."""
    return torch.nn.functional.binary_cross_entropy_with_logits(return_first - return_second, label)


def now() -> float:
    """The time stamp of an answer."""
    return time.time()
