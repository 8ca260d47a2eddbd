"""A finished (or running) episode as a small, serialisable record: enough to compare, score and redraw it.

The simulator is deterministic, so the gap, the task settings and the directions rebuild every state; the
features of each transition are kept too so that rewards can be computed without replaying.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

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
        sim_kwargs: the other ``BridgeSim`` settings (grid_size, friction, max_blocks, right_support_x).
    """

    gap: int
    directions: tuple[int, ...]
    features: np.ndarray
    success: bool
    failure_reason: str | None = None
    sim_kwargs: dict = dataclasses.field(default_factory=dict)

    @classmethod
    def from_sim(cls, sim: BridgeSim) -> "Episode":
        """The record of ``sim``'s episode so far."""
        features = np.array([s.features for s in sim.history]).reshape(-1, 6)
        kwargs = {"grid_size": sim.grid_size, "friction": sim.friction, "max_blocks": sim.max_blocks,
                  "right_support_x": sim.right_support_x}
        return cls(sim.gap, tuple(sim.directions), features, sim.success, sim.failure_reason, kwargs)

    def __len__(self) -> int:
        return len(self.directions)

    def discounted_return(self, theta: np.ndarray, gamma: float) -> float:
        """``Σ_t γ^t θ·φ_t``."""
        rewards = self.features @ np.asarray(theta, dtype=float)
        return float(rewards @ gamma ** np.arange(len(rewards)))

    def replay(self) -> BridgeSim:
        """The episode rebuilt in a simulator (for pictures and observations)."""
        return replay(self.gap, self.directions, **self.sim_kwargs)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {
            "gap": self.gap, "directions": list(self.directions), "features": self.features.tolist(),
            "success": self.success, "failure_reason": self.failure_reason, "sim_kwargs": dict(self.sim_kwargs),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "Episode":
        """Inverse of :meth:`to_dict`."""
        return cls(
            int(data["gap"]), tuple(int(d) for d in data["directions"]),
            np.array(data["features"], dtype=float).reshape(-1, 6), bool(data["success"]),
            data.get("failure_reason"), dict(data.get("sim_kwargs", {})),
        )
