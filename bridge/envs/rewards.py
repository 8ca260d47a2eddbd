"""Rewards of a transition, pluggable into :class:`~bridge.envs.bridge_env.BridgeEnv`.

The contract (:class:`RewardFn`): ``reward(features, next_observation) -> Tensor`` with ``features`` of shape
``(..., 6)`` (``φ = (action, closer, success, failure, sides, opposing)``, docs/task-and-physics.md#features) and ``next_observation``
of shape ``(..., 15, N+1, N+1)``; it returns one reward per transition, shape ``(...)``. The handcrafted rewards
here read only the features; a learned reward model (RLHF) may read the observation too.
"""

from __future__ import annotations

from typing import Protocol, Sequence

import torch
from torch import nn

from bridge.sim.features import FEATURE_NAMES, NUM_FEATURES, THETA_STAR, Feature

REWARD_NAMES = ("linear", "modular")


class RewardFn(Protocol):
    """What the environment calls after every step (batched over sub-environments)."""

    def __call__(self, features: torch.Tensor, next_observation: torch.Tensor) -> torch.Tensor: ...


class LinearFeatureReward(nn.Module):
    """``r = θ·φ``: a linear reward over the six transition features.

    θ is a buffer (moves with ``.to(device)``, not trained); a learned linear reward model can subclass this
    or copy its weights in.

    Args:
        theta: six coefficients, in the order of ``FEATURE_NAMES``; defaults to :data:`THETA_STAR`.

    Raises:
        ValueError: if ``theta`` does not have six finite entries.
    """

    def __init__(self, theta: Sequence[float] | torch.Tensor = THETA_STAR):
        super().__init__()
        theta = torch.as_tensor(theta, dtype=torch.float32).flatten()
        if theta.shape != (NUM_FEATURES,) or not torch.isfinite(theta).all():
            raise ValueError(f"theta must have {NUM_FEATURES} finite entries {FEATURE_NAMES}, got {theta.tolist()}")
        self.register_buffer("theta", theta)

    def forward(self, features: torch.Tensor, next_observation: torch.Tensor | None = None) -> torch.Tensor:
        """θ·φ for each transition, shape ``features.shape[:-1]``."""
        return features.to(self.theta.dtype) @ self.theta

    def extra_repr(self) -> str:
        return f"theta={[round(v, 4) for v in self.theta.tolist()]}"


class ModularReward(nn.Module):
    """The variant Vallat's own agent was trained with (docs/task-and-physics.md#features).

    −2 on failure alone; otherwise −0.2 + 5·success + 0.4·[closer = +1] + 0.05·sides.
    """

    def forward(self, features: torch.Tensor, next_observation: torch.Tensor | None = None) -> torch.Tensor:
        """The modular reward of each transition, shape ``features.shape[:-1]``."""
        features = features.float()
        alive = (
            -0.2
            + 5.0 * features[..., Feature.SUCCESS]
            + 0.4 * (features[..., Feature.CLOSER] > 0.5).float()
            + 0.05 * features[..., Feature.SIDES]
        )
        return torch.where(features[..., Feature.FAILURE] > 0.5, torch.full_like(alive, -2.0), alive)


def make_reward(name: str) -> nn.Module:
    """The handcrafted reward called ``name``.

    Args:
        name: ``"linear"`` (θ*·φ) or ``"modular"``.

    Raises:
        ValueError: for any other name.
    """
    if name == "linear":
        return LinearFeatureReward(THETA_STAR)
    if name == "modular":
        return ModularReward()
    raise ValueError(f"unknown reward {name!r}; allowed: {', '.join(REWARD_NAMES)}")
