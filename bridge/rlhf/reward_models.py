"""Reward models learned from preferences: linear over the six features, a CNN over the planes, ensembles.

Every model maps a transition to a reward, ``forward(features, next_observation) -> (...)``: the same
function is fitted to the preferences, relabels the replay buffer and rewards the policy (the original code
fitted w on unit-normalised features but rewarded the policy with raw ones; docs/algorithm.md).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import torch
from torch import nn

from bridge.agents.networks import NetworkSpec, make_encoder, make_mlp
from bridge.rlhf.preferences import Comparison, EpisodeBatch, bradley_terry_loss
from bridge.sim import NUM_FEATURES, THETA_STAR
from bridge.sim.observation import NUM_PLANES

THETA_NORM = float(np.linalg.norm(THETA_STAR))  # 5.404: learned rewards keep the scale SAC was tuned for
NORMALISATIONS = ("report", "ball", "none")


class RewardModel(nn.Module):
    """A per-transition reward with its own optimiser settings.

    Subclasses set ``needs_observations`` and implement ``forward``; ``after_step`` is called after every
    optimiser step (the linear model's normalisation).
    """

    needs_observations = False

    def forward(self, features: torch.Tensor, next_observation: torch.Tensor | None = None) -> torch.Tensor:
        raise NotImplementedError

    def make_optimizer(self) -> torch.optim.Optimizer:
        raise NotImplementedError

    def after_step(self) -> None:
        """Hook after each optimiser step."""

    def returns(self, batch: EpisodeBatch) -> torch.Tensor:
        """Discounted return ``Σ_t γ^t r̂_t`` of every episode, shape ``(E,)``."""
        rewards = self(batch.features, batch.observations)
        return (rewards * batch.mask * batch.discounts).sum(-1)


class LinearRewardModel(RewardModel):
    """``r̂ = w·φ`` over the six features, ``w ~ N(0, I)``.

    Args:
        seed: seed of the initialisation.
        normalisation: after each step, ``"report"``: zero mean and norm 5.40 (what the report describes),
            ``"ball"``: projection onto ‖w‖ ≤ 5.40 (what the original code did), ``"none"``.
        lr: Adam learning rate (the report: 1e-4).
        norm: the norm of the normalisation (‖θ*‖ = 5.40).

    Raises:
        ValueError: for an unknown normalisation.
    """

    def __init__(self, seed: int = 0, normalisation: str = "report", lr: float = 1e-4, norm: float = THETA_NORM):
        super().__init__()
        if normalisation not in NORMALISATIONS:
            raise ValueError(f"unknown normalisation {normalisation!r}; allowed: {', '.join(NORMALISATIONS)}")
        self.normalisation, self.lr, self.norm = normalisation, lr, norm
        generator = torch.Generator().manual_seed(seed)
        self.w = nn.Parameter(torch.randn(NUM_FEATURES, generator=generator))
        self.after_step()

    def forward(self, features: torch.Tensor, next_observation: torch.Tensor | None = None) -> torch.Tensor:
        return features.to(self.w.dtype) @ self.w

    def make_optimizer(self) -> torch.optim.Optimizer:
        return torch.optim.Adam(self.parameters(), lr=self.lr)

    def returns(self, batch: EpisodeBatch) -> torch.Tensor:
        # Linear in φ: the return is w·Σγ^tφ_t, with no pass over the transitions.
        return batch.discounted_features @ self.w

    @torch.no_grad()
    def after_step(self) -> None:
        w = self.w
        if self.normalisation == "report":
            w -= w.mean()
            w *= self.norm / w.norm().clamp_min(1e-12)
        elif self.normalisation == "ball" and w.norm() > self.norm:
            w *= self.norm / w.norm()

    @property
    def coefficients(self) -> np.ndarray:
        """w, in the order of the features."""
        return self.w.detach().numpy().copy()


class CNNRewardModel(RewardModel):
    """A reward from the state after the transition: an encoder like the policy's, then fully connected layers.

    The output is bounded, ``bound·tanh(·)`` (the original: 5.40·tanh).

    Args:
        seed: seed of the initialisation (torch's global generator is left as it was).
        network: encoder and layer sizes. lr, weight_decay: NAdam settings.
        grid_size: the task's grid (the planes are ``grid_size + 1`` wide). bound: the largest reward.
    """

    needs_observations = True

    def __init__(self, seed: int = 0, network: dict | NetworkSpec | None = None, lr: float = 3e-5,
                 weight_decay: float = 1e-4, grid_size: int = 15, bound: float = THETA_NORM):
        super().__init__()
        spec = network if isinstance(network, NetworkSpec) else NetworkSpec(**(network or {}))
        with torch.random.fork_rng(devices=[]):  # seeded layers, without reseeding the caller's generator
            torch.manual_seed(seed)
            self.encoder, size = make_encoder(NUM_PLANES, grid_size + 1, spec)
            self.head = make_mlp(size, spec, 1)
        self.lr, self.weight_decay, self.bound = lr, weight_decay, bound

    def forward(self, features: torch.Tensor, next_observation: torch.Tensor | None = None) -> torch.Tensor:
        if next_observation is None:
            raise ValueError("the CNN reward model reads the next observation; none was given")
        lead = next_observation.shape[:-3]
        flat = next_observation.reshape((-1,) + next_observation.shape[-3:])
        out = self.head(self.encoder(flat)).reshape(lead)
        return self.bound * torch.tanh(out)

    def make_optimizer(self) -> torch.optim.Optimizer:
        return torch.optim.NAdam(self.parameters(), lr=self.lr, weight_decay=self.weight_decay)


class RewardEnsemble(nn.Module):
    """L independently initialised and trained reward models; their mean is the reward.

    Args:
        members: the models (at least one, all of the same kind).
    """

    def __init__(self, members: Sequence[RewardModel]):
        super().__init__()
        if not members:
            raise ValueError("a reward ensemble needs at least one member")
        self.members = nn.ModuleList(members)
        self.optimizers = [m.make_optimizer() for m in members]

    @property
    def needs_observations(self) -> bool:
        return self.members[0].needs_observations

    def forward(self, features: torch.Tensor, next_observation: torch.Tensor | None = None) -> torch.Tensor:
        """The mean reward of the members (what the policy is trained on)."""
        return torch.stack([m(features, next_observation) for m in self.members]).mean(0)

    @torch.no_grad()
    def preference_probabilities(self, first: EpisodeBatch, second: EpisodeBatch) -> torch.Tensor:
        """``P_i(first ≻ second)`` per member, shape ``(L, E)``."""
        return torch.stack([torch.sigmoid(m.returns(first) - m.returns(second)) for m in self.members])

    def fit(self, comparisons: Sequence[Comparison], gamma: float, epochs: int, batch_size: int,
            rng: np.random.Generator) -> float:
        """Train every member on ``comparisons`` (Bradley–Terry, mini-batches); returns the last epoch's mean loss.

        Each member sees the pairs in its own shuffled order.
        """
        if not comparisons:
            return float("nan")
        first = EpisodeBatch.of([c.first for c in comparisons], gamma, self.needs_observations).precomputed()
        second = EpisodeBatch.of([c.second for c in comparisons], gamma, self.needs_observations).precomputed()
        labels = torch.tensor([c.label for c in comparisons], dtype=torch.float32)
        last = []
        for member, optimizer in zip(self.members, self.optimizers):
            member.train()
            for _ in range(epochs):
                losses = []
                for index in np.array_split(rng.permutation(len(comparisons)),
                                            max(1, math.ceil(len(comparisons) / batch_size))):
                    index = torch.from_numpy(index)
                    loss = bradley_terry_loss(member.returns(first.subset(index)),
                                              member.returns(second.subset(index)), labels[index])
                    optimizer.zero_grad(set_to_none=True)
                    loss.backward()
                    optimizer.step()
                    member.after_step()
                    losses.append(float(loss.detach()))
            last.append(sum(losses) / len(losses))
            member.eval()
        return float(np.mean(last))

    @property
    def coefficients(self) -> np.ndarray | None:
        """Mean linear coefficients of the members (``None`` for non-linear models)."""
        if not isinstance(self.members[0], LinearRewardModel):
            return None
        return np.mean([m.coefficients for m in self.members], axis=0)

    def optimizer_state(self) -> list[dict]:
        return [o.state_dict() for o in self.optimizers]

    def load_optimizer_state(self, states: list[dict]) -> None:
        for o, s in zip(self.optimizers, states):
            o.load_state_dict(s)


def cosine(a: np.ndarray, b: np.ndarray) -> float:
    """Cosine similarity of two vectors."""
    return float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b) + 1e-12))
