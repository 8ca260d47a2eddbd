"""The bridge task as a (batched) torchrl environment.

Each sub-environment is one :class:`~bridge.sim.BridgeSim` episode; the step is the simulator's step (release,
place, hold) and the reward a pluggable function of the transition's features and next observation
(:mod:`bridge.envs.rewards`). The simulator stays pure numpy; torch appears only here.

Keys (``B`` = ``batch_size``, ``H = W = grid_size + 1``):

| key | spec | shape | meaning |
|---|---|---|---|
| ``"observation"`` | float32 in [−½, max(1, μ)] | ``(*B, 16, H, W)`` | :func:`bridge.sim.observation.observation_planes` |
| ``"action_mask"`` | bool | ``(*B, 6)`` | valid directions (all True at a terminal state, see below) |
| ``"features"`` | float32 | ``(*B, 6)`` | φ of the transition that led here (zeros after a reset) |
| ``"gap"`` | int64 | ``B`` | this episode's gap |
| ``"action"`` | ``Categorical(6)``, int64 | ``B`` | direction d |
| ``"reward"`` | float32 | ``(*B, 1)`` | ``reward(features, next observation)`` |
| ``"done"``, ``"terminated"`` | bool | ``(*B, 1)`` | the episode ended (success or failure) |
| ``"truncated"`` | bool | ``(*B, 1)`` | always False: the block cap is part of the task, a failure |

``("next", "features")`` is what an RLHF loop needs to relabel rewards with another linear reward.

Terminal states carry an all-True ``"action_mask"``: no action is ever taken there, and an all-False mask makes
masked distributions NaN (``MaskedCategorical`` with ``-inf``) and ``Categorical.rand`` raise.

The action spec is kept mask-aware (its mask is the current ``"action_mask"`` after every reset and step), so
``env.rand_action()`` and rollouts without a policy only pick valid directions. A collector's default random
policy clones the spec once and would go stale: give collectors :class:`MaskedRandomPolicy` instead. The same
holds under ``SerialEnv`` / ``ParallelEnv``, whose specs are copies (and torchrl's ``ActionMask`` transform on
such a wrapper failed on partial resets in our check): batch with ``batch_size`` here, or use the policy.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from bridge.devices import module_device, on_device_of
from bridge.envs.rewards import THETA_STAR, LinearFeatureReward, RewardFn, make_reward
from bridge.sim import NUM_DIRECTIONS, NUM_FEATURES, BridgeSim, StabilityCache, TaskSettings
from bridge.sim.distribution import TRAIN, task_distribution
from bridge.sim.stability_cache import new_cache
from bridge.sim.observation import NUM_PLANES, observation_planes


class BridgeEnv(EnvBase):
    """Two robots build a bridge of hexagons across a gap; one central policy picks each robot's direction.

    Args:
        batch_size: ``()`` for one episode, ``(B,)`` (or any shape) for that many independent episodes.
        settings: the task; at every (partial) reset an episode's task (gap, layout, μ) is drawn from the
            training part of its distribution (:mod:`bridge.sim.distribution`). The report's task by default.
        reward: ``reward(features, next_observation) -> Tensor[...]``, a name for
            :func:`~bridge.envs.rewards.make_reward` (``"linear"``, ``"modular"``), or ``None`` for θ*·φ.
        seed: seed of the generator that draws gaps (and gap positions); ``None`` for fresh entropy.
        device: where the output tensors live.
        cache: a :class:`~bridge.sim.StabilityCache` to share (e.g. with other envs); by default one per env,
            shared by its sub-environments, when ``settings.cache`` is on.

    Raises:
        ValueError: for any argument outside its allowed values.
    """

    def __init__(
        self,
        batch_size: int | Sequence[int] | torch.Size = (),
        settings: TaskSettings | None = None,
        reward: RewardFn | str | None = None,
        seed: int | None = None,
        device: str | torch.device = "cpu",
        cache: StabilityCache | None = None,
    ):
        batch_size = torch.Size([batch_size] if isinstance(batch_size, int) else batch_size)
        if any(b < 1 for b in batch_size):
            raise ValueError(f"batch_size must have positive entries, got {tuple(batch_size)}")
        settings = TaskSettings() if settings is None else settings
        if not isinstance(settings, TaskSettings):
            raise ValueError(f"settings must be a TaskSettings, got {type(settings).__name__}")
        super().__init__(device=device, batch_size=batch_size)
        self.settings, self.distribution = settings, task_distribution(settings)
        self.reward_fn = self._make_reward_fn(reward)
        self.cache = new_cache(settings) if cache is None else cache
        self._num_envs = math.prod(batch_size)
        self._sims: list[BridgeSim | None] = [None] * self._num_envs
        size = settings.grid_size + 1
        self._observation = np.zeros((self._num_envs, NUM_PLANES, size, size), dtype=np.float32)
        self._features = np.zeros((self._num_envs, NUM_FEATURES), dtype=np.float32)
        self._mask = np.ones((self._num_envs, NUM_DIRECTIONS), dtype=bool)
        self._rng = np.random.default_rng(seed)
        self._make_specs(batch_size, size)

    # ------------------------------------------------------------------ construction
    def _make_reward_fn(self, reward) -> RewardFn:
        if reward is None:
            reward = LinearFeatureReward(THETA_STAR)
        elif isinstance(reward, str):
            reward = make_reward(reward)
        elif not callable(reward):
            raise ValueError(f"reward must be a callable, a reward name or None, got {type(reward).__name__}")
        if isinstance(reward, torch.nn.Module) and module_device(reward).type == "cpu":
            reward = reward.to(self.device)  # a model on another device (a GPU) stays there: see _step
        return reward

    def _make_specs(self, batch: torch.Size, size: int) -> None:
        self.observation_spec = Composite(
            observation=Bounded(-0.5, max(1.0, self.settings.highest_friction), shape=(*batch, NUM_PLANES, size, size),
                                dtype=torch.float32, device=self.device),
            action_mask=Binary(n=NUM_DIRECTIONS, shape=(*batch, NUM_DIRECTIONS), dtype=torch.bool, device=self.device),
            features=Unbounded(shape=(*batch, NUM_FEATURES), dtype=torch.float32, device=self.device),
            gap=Bounded(min(self.settings.gaps), max(self.settings.gaps), shape=batch, dtype=torch.int64, device=self.device),
            shape=batch,
        )
        self.action_spec = Categorical(NUM_DIRECTIONS, shape=batch, dtype=torch.int64, device=self.device)
        self.reward_spec = Unbounded(shape=(*batch, 1), dtype=torch.float32, device=self.device)
        flag = Categorical(2, shape=(*batch, 1), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), shape=batch)

    # ------------------------------------------------------------------ queries
    @property
    def sims(self) -> list[BridgeSim | None]:
        """The sub-environments' episodes, flattened over the batch (``None`` before the first reset)."""
        return list(self._sims)

    # ------------------------------------------------------------------ torchrl hooks
    def _set_seed(self, seed: int | None) -> None:
        self._rng = np.random.default_rng(seed)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        flags = tensordict.get("_reset", None) if tensordict is not None else None
        if flags is None:
            to_reset = range(self._num_envs)
        else:
            flags = flags.reshape(self._num_envs).cpu().numpy()
            to_reset = [i for i, sim in enumerate(self._sims) if flags[i] or sim is None]
        for i in to_reset:
            self._new_episode(i)
        return self._output()

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        actions = tensordict.get("action").reshape(self._num_envs).cpu().numpy()
        self._check_actions(actions)
        for i, (sim, d) in enumerate(zip(self._sims, actions)):
            self._features[i] = sim.step(int(d)).features
            self._observe(i)
        out = self._output()
        with torch.no_grad():
            reward = on_device_of(self.reward_fn, out.get("features"), out.get("observation"))
        if reward.numel() != self._num_envs:
            raise ValueError(
                f"the reward function returned shape {tuple(reward.shape)}; expected one reward per "
                f"sub-environment, shape {tuple(self.batch_size)}"
            )
        out.set("reward", reward.reshape(*self.batch_size, 1).to(device=self.device, dtype=torch.float32))
        return out

    # ------------------------------------------------------------------ internals
    def _new_episode(self, i: int) -> None:
        task = self.distribution.draw(self._rng, TRAIN)  # training never sees the held-out part
        self._sims[i] = BridgeSim(task.gap, self.settings, cache=self.cache, right_support_x=task.right_support_x,
                                  friction=task.friction)
        self._features[i] = 0.0
        self._observe(i)

    def _observe(self, i: int) -> None:
        sim = self._sims[i]
        observation_planes(sim, out=self._observation[i])
        # A terminal state has no valid direction; an all-True mask keeps masked distributions finite.
        self._mask[i] = True if sim.done else sim.valid_directions()

    def _check_actions(self, actions: np.ndarray) -> None:
        """Raise before any sub-environment moves, so that a bad batch leaves every episode untouched."""
        problems = []
        for i, (sim, d) in enumerate(zip(self._sims, actions)):
            if sim is None:
                problems.append(f"sub-environment {i} was never reset")
            elif sim.done:
                problems.append(f"sub-environment {i}: the episode has ended; reset it first")
            elif not 0 <= d < NUM_DIRECTIONS:
                problems.append(f"sub-environment {i}: direction {d} is not in 0..{NUM_DIRECTIONS - 1}")
            elif not self._mask[i, d]:
                problems.append(
                    f"sub-environment {i}: direction {d} is masked; valid: {np.flatnonzero(self._mask[i]).tolist()}"
                )
        if problems:
            raise ValueError("invalid actions, no sub-environment was stepped: " + "; ".join(problems))

    def _output(self) -> TensorDictBase:
        """The current state of every sub-environment (also refreshes the action spec's mask)."""
        batch, device = self.batch_size, self.device
        size = self.settings.grid_size + 1
        mask = torch.from_numpy(self._mask.copy()).reshape(*batch, NUM_DIRECTIONS)
        done = torch.tensor([sim.done for sim in self._sims], dtype=torch.bool).reshape(*batch, 1)
        gap = torch.tensor([sim.gap for sim in self._sims], dtype=torch.int64).reshape(batch)
        self.action_spec.update_mask(mask.to(device))
        return TensorDict(
            {
                "observation": torch.from_numpy(self._observation.copy()).reshape(*batch, NUM_PLANES, size, size),
                "action_mask": mask,
                "features": torch.from_numpy(self._features.copy()).reshape(*batch, NUM_FEATURES),
                "gap": gap,
                "done": done,
                "terminated": done.clone(),
                "truncated": torch.zeros_like(done),
            },
            batch_size=batch,
        ).to(device)


def _sample_valid(mask: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """One uniformly random True index per row of ``mask`` (shape ``(..., 6)``), int64 of shape ``(...)``."""
    flat = mask.reshape(-1, mask.shape[-1]).float()
    if flat.numel() and not (flat.sum(-1) > 0).all():
        raise ValueError("cannot sample an action: some action_mask rows have no valid direction")
    samples = torch.multinomial(flat, 1, generator=generator) if flat.numel() else flat.new_zeros((0, 1)).long()
    return samples.reshape(mask.shape[:-1])


class MaskedRandomPolicy(TensorDictModuleBase):
    """Picks a uniformly random valid direction from ``"action_mask"``: a random policy for collectors.

    Args:
        seed: seed of its own torch generator (``None``: torch's global generator).
    """

    in_keys = ["action_mask"]
    out_keys = ["action"]

    def __init__(self, seed: int | None = None):
        super().__init__()
        self.generator = None
        if seed is not None:
            self.generator = torch.Generator().manual_seed(seed)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        mask = tensordict.get("action_mask")
        return tensordict.set("action", _sample_valid(mask.cpu(), self.generator).to(mask.device))


def masked_random_policy(tensordict: TensorDictBase) -> TensorDictBase:
    """Functional form of :class:`MaskedRandomPolicy` (torch's global generator)."""
    mask = tensordict.get("action_mask")
    return tensordict.set("action", _sample_valid(mask.cpu()).to(mask.device))
