"""Discrete soft actor-critic on torchrl's ``DiscreteSACLoss``, with masked actions.

Factories in the style of torchrl's ``sota-implementations/discrete_sac`` (``make_actor``, ``make_qnet``,
``make_loss``, ``make_replay_buffer``, ``make_optimizers``), and :class:`SACAgent`, which holds them and
performs one update on one screen.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import InteractionType, TensorDictModule
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers import RandomSampler
from torchrl.modules import MaskedCategorical, ProbabilisticActor
from torchrl.objectives import DiscreteSACLoss, SoftUpdate

from bridge.agents.networks import NetworkSpec, PolicyNet, QNet
from bridge.devices import on_device_of, resolve_device
from bridge.sim import NUM_DIRECTIONS
from bridge.sim.observation import FRICTION_PLANE

# Masked logits are −1e8, not −inf: with −inf the first actor loss is NaN (0·(−inf)); docs/contributing.md#torchrl-traps.
MASKED_LOGIT = -1e8
OBSERVATION_KEYS = ("observation", ("next", "observation"))


@dataclasses.dataclass(frozen=True)
class SACConfig:
    """Hyperparameters of discrete SAC (defaults: the report's annex A.2, Table 5).

    Attributes:
        gamma: discount factor.
        batch_size: transitions per update.
        lr: learning rate of actor and critics (NAdam).
        weight_decay: NAdam weight decay of actor and critics.
        tau: soft target update rate.
        alpha_init: initial entropy temperature α.
        alpha_lr: learning rate of log α (Adam).
        target_entropy: target policy entropy, nats.
        target_lower_bound: lower bound on the Q target (the report's −2); ``None`` for none.
        updates_per_step: updates per environment transition once ``warmup`` transitions are stored.
        warmup: transitions stored before the first update.
        buffer_capacity: transitions kept in the replay buffer.
        loss_function: critic loss, ``"smooth_l1"`` or ``"l2"``.
    """

    gamma: float = 0.9
    batch_size: int = 512
    lr: float = 1e-4
    weight_decay: float = 1e-4
    tau: float = 5e-4
    alpha_init: float = 1.0
    alpha_lr: float = 1e-3
    target_entropy: float = 0.5
    target_lower_bound: float | None = -2.0
    updates_per_step: float = 1.0
    warmup: int = 512
    buffer_capacity: int = 1_000_000
    loss_function: str = "smooth_l1"


def make_actor(in_planes: int, grid: int, spec: NetworkSpec) -> ProbabilisticActor:
    """A masked categorical policy: reads ``observation`` and ``action_mask``, writes ``action``."""
    net = TensorDictModule(
        PolicyNet(in_planes, grid, spec), in_keys=["observation", "action_mask"], out_keys=["logits", "safe_mask"]
    )
    return ProbabilisticActor(
        net,
        in_keys={"logits": "logits", "mask": "safe_mask"},
        out_keys=["action"],
        distribution_class=MaskedCategorical,
        distribution_kwargs={"neg_inf": MASKED_LOGIT},
        return_log_prob=False,
        default_interaction_type=InteractionType.RANDOM,  # explore by sampling; evaluate with DETERMINISTIC
    )


def make_qnet(in_planes: int, grid: int, spec: NetworkSpec) -> TensorDictModule:
    """Soft Q-values of all six directions, written to ``action_value``."""
    return TensorDictModule(QNet(in_planes, grid, spec), in_keys=["observation"], out_keys=["action_value"])


class BoundedDiscreteSACLoss(DiscreteSACLoss):
    """``DiscreteSACLoss`` with the report's optional lower bound on the critic's target.

    Every return of the task is at least the failure penalty, so clamping the target there removes a
    source of over-pessimistic bootstrapping early in training.
    """

    def __init__(self, *args, target_lower_bound: float | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.target_lower_bound = target_lower_bound
        self._q_values = self._vmap_qnetworkN0
        self._vmap_qnetworkN0 = self._shared_q_values
        self._online = None  # (observation, detached Q-values) of the critic loss, for the actor loss

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        try:
            return super().forward(tensordict)
        finally:
            self._online = None

    def _shared_q_values(self, tensordict: TensorDictBase, params) -> TensorDictBase:
        """The twin critics' Q-values, computed once per update for the batch's observations.

        ``DiscreteSACLoss`` evaluates the critics on the same observations twice: with their parameters in the
        critic loss, and with the same parameters detached in the actor loss. The actor loss takes no gradient
        through the critics, so the critic loss's values, detached, are the same numbers: the second pass is
        skipped (a quarter of the forward convolutions of an update).
        """
        observation = tensordict.get("observation")
        online = self._online
        if online is not None and online[0] is observation and params is not self.qvalue_network_params:
            return tensordict.empty().expand(online[1].shape[0], *tensordict.batch_size).clone().set(
                "action_value", online[1])
        out = self._q_values(tensordict, params)
        if params is self.qvalue_network_params:
            self._online = (observation, out.get("action_value").detach())
        return out

    def _compute_target(self, tensordict: TensorDictBase) -> torch.Tensor:
        target = super()._compute_target(tensordict)
        if self.target_lower_bound is None:
            return target
        return target.clamp_min(self.target_lower_bound)


def make_loss(actor: ProbabilisticActor, qnet: TensorDictModule, cfg: SACConfig, batch_norm: bool) -> BoundedDiscreteSACLoss:
    """Twin soft Q critics with delayed targets, learned α, TD(0) with ``cfg.gamma``."""
    loss = BoundedDiscreteSACLoss(
        actor,
        qnet,
        action_space="categorical",
        num_actions=NUM_DIRECTIONS,
        num_qvalue_nets=2,
        loss_function=cfg.loss_function,
        alpha_init=cfg.alpha_init,
        target_entropy=cfg.target_entropy,
        delay_qvalue=True,
        # Batch norm updates running statistics in place, which vmap over the twin critics forbids.
        deactivate_vmap=batch_norm,
        target_lower_bound=cfg.target_lower_bound,
    )
    loss.make_value_estimator(gamma=cfg.gamma)
    return loss


def make_replay_buffer(capacity: int, batch_size: int, device: str = "cpu") -> TensorDictReplayBuffer:
    """Uniform replay (prioritised replay does not load with torch 2.13; docs/contributing.md#torchrl-traps)."""
    return TensorDictReplayBuffer(
        storage=LazyTensorStorage(capacity, device=device), sampler=RandomSampler(), batch_size=batch_size
    )


def make_optimizers(loss: DiscreteSACLoss, cfg: SACConfig) -> dict[str, torch.optim.Optimizer]:
    """NAdam for actor and critics, Adam for log α."""
    actor_params = list(loss.actor_network_params.flatten_keys().values())
    critic_params = list(loss.qvalue_network_params.flatten_keys().values())
    return {
        "actor": torch.optim.NAdam(actor_params, lr=cfg.lr, weight_decay=cfg.weight_decay),
        "critic": torch.optim.NAdam(critic_params, lr=cfg.lr, weight_decay=cfg.weight_decay),
        "alpha": torch.optim.Adam([loss.log_alpha], lr=cfg.alpha_lr),
    }


def _friction_key(key):
    """Where the μ of an observation key is kept (beside it, as one float per transition)."""
    return (*key[:-1], f"{key[-1]}_friction") if isinstance(key, tuple) else f"{key}_friction"


def compact(td: TensorDictBase) -> TensorDictBase:
    """Store observations as int8: 4× less replay memory.

    Every plane value is a multiple of ½, except the friction plane's μ: that constant plane is kept exactly,
    as one float per transition beside the observation, and put back by :func:`expand`.
    """
    for key in OBSERVATION_KEYS:
        if key in td.keys(include_nested=True):
            planes = td.get(key)
            td.set(_friction_key(key), planes[..., FRICTION_PLANE, 0, 0].to(torch.float32))
            td.set(key, (planes * 2).to(torch.int8))
    return td


def expand(td: TensorDictBase) -> TensorDictBase:
    """Undo :func:`compact` on a sampled batch."""
    for key in OBSERVATION_KEYS:
        if key in td.keys(include_nested=True):
            planes = td.get(key).to(torch.float32).mul_(0.5)
            planes[..., FRICTION_PLANE, :, :] = td.get(_friction_key(key))[..., None, None]
            td.set(key, planes)
    return td


class SACAgent:
    """Actor, twin critics, their targets, α, optimisers and the replay buffer of one learner.

    Args:
        in_planes: observation planes. grid: their side (``grid_size + 1``).
        network: network shape. cfg: SAC hyperparameters.
        device: where the networks run and each sampled batch goes (``bridge.devices``); the replay buffer's
            storage stays in host memory.
    """

    def __init__(self, in_planes: int, grid: int, network: NetworkSpec, cfg: SACConfig,
                 device: str | torch.device = "cpu"):
        self.cfg, self.network = cfg, network
        self.device = resolve_device(device)
        self.actor = make_actor(in_planes, grid, network)
        self.loss = make_loss(self.actor, make_qnet(in_planes, grid, network), cfg, network.batch_norm)
        self.loss.to(self.device)
        self.target_updater = SoftUpdate(self.loss, tau=cfg.tau)
        self.optimizers = make_optimizers(self.loss, cfg)
        self.buffer = make_replay_buffer(cfg.buffer_capacity, cfg.batch_size)
        self.num_updates = 0
        self.loss.eval()  # acting uses batch-norm running statistics; update() switches to training

    def store(self, transitions: TensorDictBase) -> None:
        """Add a flat batch of transitions to the replay buffer."""
        self.buffer.extend(compact(transitions.select(*self.stored_keys(), strict=False).clone()))

    @staticmethod
    def stored_keys() -> list:
        """What a transition keeps: enough to learn from it and to relabel its reward."""
        return [
            "observation", "action_mask", "action", "gap",
            ("next", "observation"), ("next", "action_mask"), ("next", "reward"), ("next", "done"),
            ("next", "terminated"), ("next", "features"),
        ]

    def ready(self) -> bool:
        """True once enough transitions are stored to update."""
        return len(self.buffer) >= max(self.cfg.warmup, 1)

    def update(self) -> dict[str, float]:
        """One gradient step on actor, critics and α from a sampled batch, then a soft target update."""
        self.loss.train()
        batch = expand(self.buffer.sample().to(self.device, non_blocking=True))
        losses = self.loss(batch)
        total = losses["loss_actor"] + losses["loss_qvalue"] + losses["loss_alpha"]
        for optimizer in self.optimizers.values():
            optimizer.zero_grad(set_to_none=True)
        total.backward()
        for optimizer in self.optimizers.values():
            optimizer.step()
        self.target_updater.step()
        self.num_updates += 1
        self.loss.eval()
        return {k: float(v.detach()) for k, v in losses.items()}

    def state_dict(self) -> dict:
        """Everything but the replay buffer (saved apart with :meth:`save_buffer`)."""
        return {
            "loss": self.loss.state_dict(),
            "optimizers": {k: o.state_dict() for k, o in self.optimizers.items()},
            "num_updates": self.num_updates,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` saved."""
        self.loss.load_state_dict(state["loss"])
        for k, o in self.optimizers.items():
            o.load_state_dict(state["optimizers"][k])
        self.num_updates = state["num_updates"]

    @torch.no_grad()
    def relabel(self, reward, chunk: int = 4096) -> None:
        """Recompute every stored ``("next", "reward")`` with ``reward(features, next_observation)``.

        This keeps the replay buffer across RLHF rounds: each transition is rewarded by the current reward
        model, not the one of its collection time (docs/algorithm.md#relabelling).
        """
        n = len(self.buffer)
        if n == 0:
            return
        storage = self.buffer.storage._storage
        rewards = storage.get(("next", "reward"))
        for start in range(0, n, chunk):
            part = storage[start : min(start + chunk, n)]
            kept = part.select(("next", "observation"), _friction_key(("next", "observation"))).clone()
            observation = expand(kept).get(("next", "observation"))
            new = on_device_of(reward, part.get(("next", "features")), observation)
            rewards[start : start + new.shape[0]] = new.reshape(rewards[start : start + new.shape[0]].shape)

    def save_buffer(self, path: Path) -> None:
        """Write the stored transitions (not the whole preallocated capacity) to the folder ``path``.

        ``TensorDictReplayBuffer.dumps`` writes the full capacity, gigabytes for a few transitions.
        """
        n = len(self.buffer)
        path.mkdir(parents=True, exist_ok=True)
        if n:
            self.buffer.storage._storage[:n].memmap(str(path / "transitions"))
        torch.save({"count": n, "cursor": self.buffer._writer._cursor}, path / "cursor.pt")

    def load_buffer(self, path: Path) -> None:
        """Refill the (empty) replay buffer from :meth:`save_buffer`'s folder."""
        from tensordict import TensorDict

        meta = torch.load(path / "cursor.pt")
        if meta["count"]:
            self.buffer.extend(TensorDict.load_memmap(str(path / "transitions")).clone())
        self.buffer._writer._cursor = meta["cursor"]
