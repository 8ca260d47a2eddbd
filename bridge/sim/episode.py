"""A finished (or running) episode as a small, serialisable record: enough to compare, score and redraw it.

The simulator is deterministic, so the gap, the task settings and the directions rebuild every state; the
features of each transition are kept too so that rewards can be computed without replaying.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from bridge.sim.features import NUM_FEATURES
from bridge.sim.settings import TaskSettings
from bridge.sim.simulator import BridgeSim, replay


@dataclasses.dataclass(frozen=True)
class Episode:
    """One episode.

    Attributes:
        gap: the episode's gap.
        directions: the action of every transition.
        features: ``φ`` of every transition, shape ``(T, 6)``.
        success: whether it ended in success.
        failure_reason: why it failed, if it did.
        settings: the task it was played in.
        right_support_x: where its right support stood (``None``: where ``settings`` puts it).
        friction: its blocks' μ (``None``: ``settings.friction``).
    """

    gap: int
    directions: tuple[int, ...]
    features: np.ndarray
    success: bool
    failure_reason: str | None = None
    settings: TaskSettings = dataclasses.field(default_factory=TaskSettings)
    right_support_x: int | None = None
    friction: float | None = None

    @classmethod
    def from_sim(cls, sim: BridgeSim) -> "Episode":
        """The record of ``sim``'s episode so far."""
        features = np.array([s.features for s in sim.history]).reshape(-1, NUM_FEATURES)
        return cls(sim.gap, tuple(sim.directions), features, sim.success, sim.failure_reason, sim.settings,
                   sim.right_support_x, sim.friction)

    def __len__(self) -> int:
        return len(self.directions)

    def discounted_return(self, theta: np.ndarray, gamma: float) -> float:
        """``Σ_t γ^t θ·φ_t``."""
        rewards = self.features @ np.asarray(theta, dtype=float)
        return float(rewards @ gamma ** np.arange(len(rewards)))

    def replay(self) -> BridgeSim:
        """The episode rebuilt in a simulator (for pictures and observations)."""
        return replay(self.gap, self.directions, self.settings, self.right_support_x, self.friction)

    def start(self) -> BridgeSim:
        """A simulator at the episode's first state (before any action)."""
        return replay(self.gap, (), self.settings, self.right_support_x, self.friction)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {
            "gap": self.gap, "directions": list(self.directions), "features": self.features.tolist(),
            "success": self.success, "failure_reason": self.failure_reason, "settings": self.settings.to_dict(),
            "right_support_x": self.right_support_x, "friction": self.friction,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "Episode":
        """Inverse of :meth:`to_dict` (also reads records written before the settings had a type of their own)."""
        if "sim_kwargs" in data:
            settings = dict(data["sim_kwargs"])
            right_support_x = settings.pop("right_support_x", None)
        else:
            settings, right_support_x = data.get("settings", {}), data.get("right_support_x")
        return cls(
            int(data["gap"]), tuple(int(d) for d in data["directions"]),
            np.array(data["features"], dtype=float).reshape(-1, NUM_FEATURES), bool(data["success"]),
            data.get("failure_reason"), TaskSettings.from_dict(settings),
            None if right_support_x is None else int(right_support_x),
            None if data.get("friction") is None else float(data["friction"]),
        )
