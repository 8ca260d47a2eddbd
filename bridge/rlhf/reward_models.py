"""Reward models learned from preferences: linear over the six features, a CNN over the planes, ensembles.

The models only; how they are fitted to the comparisons (optimisers, bootstrap, the fit itself) is
:mod:`bridge.rlhf.reward_training`.

Every model maps a transition to a reward, ``forward(features, next_observation) -> (...)``: the same
function is fitted to the preferences, relabels the replay buffer and rewards the policy (the original code
fitted w on unit-normalised features but rewarded the policy with raw ones; docs/algorithm.md).

An ensemble's members differ by their initialisation and, in their fit, by their order of the pairs and their
own bootstrap resample of the comparisons (Christiano et al. 2017; B-Pref).
"""

from __future__ import annotations

import copy
from typing import Sequence

import numpy as np
import torch
from torch import nn

from bridge.agents.networks import NetworkSpec, make_encoder, make_mlp
from bridge.devices import module_device
from bridge.rlhf.preferences import EpisodeBatch
from bridge.sim import FEATURE_NAMES, NUM_FEATURES, THETA_STAR, Feature
from bridge.sim.observation import NUM_PLANES

THETA_NORM = float(np.linalg.norm(THETA_STAR))  # 5.404: learned rewards keep the scale SAC was tuned for
NORMALISATIONS = ("report", "ball", "none")


class RewardModel(nn.Module):
    """A per-transition reward.

    Subclasses set ``needs_observations`` and implement ``forward``; ``after_step`` is called after every
    optimiser step of a fit (the linear model's normalisation); ``parameter_groups`` says which parameters a fit
    may step at another learning rate.
    """

    needs_observations = False

    def forward(self, features: torch.Tensor, next_observation: torch.Tensor | None = None) -> torch.Tensor:
        raise NotImplementedError

    def parameter_groups(self, outcome_lr: float | None) -> list[dict]:
        """The parameters as optimiser groups: one group, unless a subclass steps some at ``outcome_lr``."""
        return [{"params": list(self.parameters())}]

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
        norm: the norm of the normalisation (‖θ*‖ = 5.40).

    Raises:
        ValueError: for an unknown normalisation.
    """

    def __init__(self, seed: int = 0, normalisation: str = "report", norm: float = THETA_NORM):
        super().__init__()
        if normalisation not in NORMALISATIONS:
            raise ValueError(f"unknown normalisation {normalisation!r}; allowed: {', '.join(NORMALISATIONS)}")
        self.normalisation, self.norm = normalisation, norm
        generator = torch.Generator().manual_seed(seed)
        self.w = nn.Parameter(torch.randn(NUM_FEATURES, generator=generator))
        self.after_step()

    def forward(self, features: torch.Tensor, next_observation: torch.Tensor | None = None) -> torch.Tensor:
        return features.to(self.w.dtype) @ self.w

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
        return self.w.detach().cpu().numpy().copy()


class CNNRewardModel(RewardModel):
    """A reward of the step as a person judging it sees it: the state after it, and how it ended the episode.

    A convolutional encoder reads the planes after the transition (planes 6–7 mark the block just placed, so
    the action shows in them); the transition's ``step_features`` (by default success and failure, which the
    planes cannot show: a collapse or a finished bridge ends the episode) enter in one of two ways:

    - ``outcome="joined"``: they join the encoder's output before the fully connected layers, and the output is
      bounded, ``bound·tanh(head(planes, features))`` (the original: 5.40·tanh). What a success is worth is
      then learned anew for every picture of it.
    - ``outcome="added"``: ``bound·tanh(head(planes)) + w·features``, with ``w`` one learned weight per feature
      (starting at 0): a success is worth the same on every layout, whatever the picture.

    Args:
        seed: seed of the initialisation (torch's global generator is left as it was).
        network: encoder and layer sizes (``conf/reward_model/cnn_small.yaml``, ``cnn_report.yaml``).
        grid_size: the task's grid (the planes are ``grid_size + 1`` wide). bound: the largest reward.
        step_features: names of the features (``bridge.sim.FEATURE_NAMES``) the reward reads beside the planes;
            empty: the state after the transition only.
        outcome: how they enter, ``"joined"`` or ``"added"`` (above).

    Raises:
        ValueError: for a name that is not a feature, or another ``outcome``.
    """

    OUTCOMES = ("joined", "added")

    needs_observations = True

    def __init__(self, seed: int = 0, network: dict | NetworkSpec | None = None, grid_size: int = 15,
                 bound: float = THETA_NORM, step_features: Sequence[str] = ("success", "failure"),
                 outcome: str = "joined"):
        super().__init__()
        unknown = [name for name in step_features if name not in FEATURE_NAMES]
        if unknown:
            raise ValueError(f"reward_model.model.step_features: unknown feature(s) {', '.join(map(repr, unknown))}; "
                             f"allowed: {', '.join(FEATURE_NAMES)}")
        if outcome not in self.OUTCOMES:
            raise ValueError(f"reward_model.model.outcome: {outcome!r} is not one of {', '.join(self.OUTCOMES)}")
        spec = network if isinstance(network, NetworkSpec) else NetworkSpec(**(network or {}))
        self.step_index = [int(Feature[name.upper()]) for name in step_features]
        self.outcome = outcome
        joined = len(self.step_index) if outcome == "joined" else 0
        with torch.random.fork_rng(devices=[]):  # seeded layers, without reseeding the caller's generator
            torch.manual_seed(seed)
            self.encoder, size = make_encoder(NUM_PLANES, grid_size + 1, spec)
            self.head = make_mlp(size + joined, spec, 1)
        if outcome == "added":
            self.outcome_weight = nn.Parameter(torch.zeros(len(self.step_index)))
        self.bound = bound

    def forward(self, features: torch.Tensor, next_observation: torch.Tensor | None = None) -> torch.Tensor:
        if next_observation is None:
            raise ValueError("the CNN reward model reads the next observation; none was given")
        lead = next_observation.shape[:-3]
        encoded = self.encoder(next_observation.reshape((-1,) + next_observation.shape[-3:]))
        if not self.step_index:
            return self.bound * torch.tanh(self.head(encoded).reshape(lead))
        step = features.reshape(-1, features.shape[-1])[:, self.step_index].to(encoded.dtype)
        if self.outcome == "added":
            return (self.bound * torch.tanh(self.head(encoded)).squeeze(-1) + step @ self.outcome_weight).reshape(lead)
        return self.bound * torch.tanh(self.head(torch.cat([encoded, step], dim=-1)).reshape(lead))

    def returns(self, batch: EpisodeBatch) -> torch.Tensor:
        # Only the real transitions go through the network: episodes are padded to the longest of the batch,
        # often twice or three times the mean length, and a padded step's reward is masked out anyway (with
        # batch norm, the padding would also have entered its statistics).
        mask = batch.mask
        return discounted_returns(self(batch.features[mask], batch.observations[mask]), mask, batch.discounts)

    @property
    def rows_are_independent(self) -> bool:
        """True if a transition's reward depends on that transition alone, in training too: no batch norm (whose
        statistics mix the rows of a pass) and no dropout. Then a step that occurs twice needs one pass, and
        both sides of a pair can share one (:class:`StepTable`)."""
        return not any(isinstance(m, (nn.modules.batchnorm._BatchNorm, nn.modules.dropout._DropoutNd))
                       for m in self.modules())

    def parameter_groups(self, outcome_lr: float | None) -> list[dict]:
        """The network's parameters, and the added weights apart when they step at their own ``outcome_lr``
        (at the network's 3e-5 they move by at most about 3e-5 a step, a few tenths over a whole run)."""
        if self.outcome != "added" or outcome_lr is None:
            return super().parameter_groups(outcome_lr)
        network = [p for name, p in self.named_parameters() if name != "outcome_weight"]
        return [{"params": network}, {"params": [self.outcome_weight], "lr": outcome_lr}]


# Rows × members that RewardEnsemble.stacked_mean evaluates in one pass (its activations are held at once).
STACKED_ROWS = 8192


class RewardEnsemble(nn.Module):
    """L reward models with their own initialisation; their mean is the reward (fitted by
    :class:`bridge.rlhf.reward_training.RewardTrainer`).

    Args:
        members: the models (at least one, all of the same kind).
    """

    _skeleton = None  # stacked_mean's meta copy of a member (kept out of the module's state: set in __dict__)

    def __init__(self, members: Sequence[RewardModel]):
        super().__init__()
        if not members:
            raise ValueError("a reward ensemble needs at least one member")
        self.members = nn.ModuleList(members)

    @property
    def needs_observations(self) -> bool:
        return self.members[0].needs_observations

    @property
    def device(self) -> torch.device:
        """Where the members are (``ensemble.to(device)`` moves them; batches follow them there)."""
        return module_device(self)

    def forward(self, features: torch.Tensor, next_observation: torch.Tensor | None = None) -> torch.Tensor:
        """The mean reward of the members (what the policy is trained on; with ``rlhf.exploration_bonus``, plus
        their spread: :class:`bridge.rlhf.exploration.ExplorationReward`)."""
        return self.member_rewards(features, next_observation).mean(0)

    def member_rewards(self, features: torch.Tensor, next_observation: torch.Tensor | None = None) -> torch.Tensor:
        """Every member's reward of each transition, shape ``(L, ...)``."""
        return torch.stack([m(features, next_observation) for m in self.members])

    @torch.no_grad()
    def stacked_mean(self, features: torch.Tensor, next_observation: torch.Tensor | None = None) -> torch.Tensor:
        """:meth:`forward`'s mean reward with the members evaluated in one batched pass (``torch.func.vmap`` over
        their stacked parameters), where they are alike (CNNs of one kind and shape, in eval mode); equal up to the
        order of float sums. Without gradients: for measuring a reward (the exact judge), not for training on it."""
        if len(self.members) < 2 or not self._members_alike():
            return self(features, next_observation)
        params, buffers = torch.func.stack_module_state(list(self.members))
        if self._skeleton is None:  # the members' structure, without their numbers, for functional_call
            self.__dict__["_skeleton"] = copy.deepcopy(self.members[0]).to("meta")

        def mean(rows: slice) -> torch.Tensor:
            def one(p, b):
                return torch.func.functional_call(self._skeleton, (p, b), (features[rows], next_observation[rows]))

            return torch.func.vmap(one)(params, buffers).mean(0)

        # The members' activations of a chunk are held at once: at most STACKED_ROWS rows × members of them.
        step = max(1, STACKED_ROWS // len(self.members))
        return torch.cat([mean(slice(start, start + step)) for start in range(0, len(features), step)])

    def _members_alike(self) -> bool:
        first = self.members[0]
        shapes = [(name, tuple(t.shape)) for name, t in first.state_dict().items()]
        alike = all(type(m) is type(first) and not m.training for m in self.members)
        return first.needs_observations and alike and all(
            [(name, tuple(t.shape)) for name, t in m.state_dict().items()] == shapes for m in self.members[1:])

    @torch.no_grad()
    def preference_probabilities(self, first: EpisodeBatch, second: EpisodeBatch) -> torch.Tensor:
        """``P_i(first ≻ second)`` per member, shape ``(L, E)``, on the CPU."""
        return torch.sigmoid(self.member_returns(first) - self.member_returns(second))

    @torch.no_grad()
    def member_returns(self, batch: EpisodeBatch) -> torch.Tensor:
        """Every member's discounted return of every episode of ``batch``, shape ``(L, E)``, on the CPU."""
        batch = batch.to(self.device)
        return torch.stack([m.returns(batch) for m in self.members]).cpu()

    def preference_metrics(self, first: EpisodeBatch, second: EpisodeBatch, labels: torch.Tensor) -> dict[str, float]:
        """``accuracy``: how often the members' mean ``P(first ≻ second)`` is on the side of the hard ``labels``;
        for an ensemble, ``p_variance``: the mean over the pairs of the members' variance of that probability."""
        probabilities = self.preference_probabilities(first, second)
        metrics = {"accuracy": float(((probabilities.mean(0) > 0.5).float() == labels).float().mean())}
        if len(self.members) > 1:
            metrics["p_variance"] = float(preference_variance(probabilities).mean())
        return metrics

    @property
    def member_coefficients(self) -> np.ndarray | None:
        """Every member's linear coefficients, ``(L, 6)`` (``None`` for non-linear models)."""
        if not isinstance(self.members[0], LinearRewardModel):
            return None
        return np.stack([m.coefficients for m in self.members])

    @property
    def coefficients(self) -> np.ndarray | None:
        """Mean linear coefficients of the members (``None`` for non-linear models)."""
        w = self.member_coefficients
        return None if w is None else w.mean(0)

    def coefficient_metrics(self) -> dict[str, float]:
        """``w_<feature>`` (the members' mean), the cosine of that mean with θ* (plain and demeaned) and, for an
        ensemble, ``member_std_<feature>``: the members' spread (standard deviation over members, ddof 0).
        For CNN members with ``outcome="added"``, ``outcome_<feature>``: what a success or a failure is worth
        (the members' mean weight). Empty for other models."""
        members = self.member_coefficients
        if members is None:
            first = self.members[0]
            if getattr(first, "outcome", None) != "added":
                return {}
            weights = torch.stack([m.outcome_weight.detach() for m in self.members]).mean(0).cpu()
            return {f"outcome_{FEATURE_NAMES[i]}": float(v) for i, v in zip(first.step_index, weights)}
        w, theta = members.mean(0), np.array(THETA_STAR)
        metrics = {f"w_{name}": float(v) for name, v in zip(FEATURE_NAMES, w)}
        metrics["cosine_theta"] = cosine(w, theta)
        metrics["cosine_theta_demeaned"] = cosine(w - w.mean(), theta - theta.mean())
        if len(members) > 1:
            metrics.update({f"member_std_{name}": float(v) for name, v in zip(FEATURE_NAMES, members.std(0))})
        return metrics


def discounted_returns(rewards: torch.Tensor, mask: torch.Tensor, discounts: torch.Tensor) -> torch.Tensor:
    """``Σ_t γ^t r̂_t`` per episode from the rewards of its real steps (``rewards`` in the order of ``mask``)."""
    per_step = torch.zeros(mask.shape, dtype=rewards.dtype, device=rewards.device).index_put((mask,), rewards)
    return (per_step * discounts).sum(-1)


def preference_variance(probabilities: torch.Tensor) -> torch.Tensor:
    """The members' variance (ddof 0) of ``P_i(σ¹ ≻ σ²)`` per pair, from probabilities of shape ``(L, P)``."""
    return probabilities.var(0, unbiased=False)


def cosine(a: np.ndarray, b: np.ndarray) -> float:
    """Cosine similarity of two vectors."""
    return float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b) + 1e-12))
