"""Discrete soft actor-critic on torchrl's ``DiscreteSACLoss``, with masked actions: its settings and its agent.

Factories in the style of torchrl's ``sota-implementations/discrete_sac`` (``make_actor``, ``make_qnet``,
``make_loss``, ``make_optimizers``; the replay buffer's is :func:`bridge.agents.replay.make_replay_buffer`), and
:class:`SACAgent`, which holds them and performs one update on one screen. The loss and the soft target update are
:mod:`bridge.agents.sac_loss`; how transitions are stored, :mod:`bridge.agents.replay`.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import InteractionType, TensorDictModule
from torchrl.modules import MaskedCategorical, ProbabilisticActor
from torchrl.objectives import DiscreteSACLoss

from bridge.agents.networks import NetworkSpec, PolicyNet, QNet
from bridge.agents.replay import (compact, expand, load_transitions, make_replay_buffer, relabel_rewards,
                                  save_transitions, stored_rewards)
from bridge.agents.sac_loss import MASKED_LOGIT, BoundedDiscreteSACLoss, FusedSoftUpdate
from bridge.devices import resolve_device
from bridge.sim import NUM_DIRECTIONS

# ``target_lower_bound`` that follows the rewards the agent learns from (see SACConfig).
LOWEST_REWARD = "lowest_reward"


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
        target_lower_bound: lower bound on the Q target: a number (the report's −2, the failure penalty of θ*),
            ``None`` for none, or ``"lowest_reward"``: the lowest one-step reward among the stored transitions,
            kept up to date as they are stored and relabelled. The report's −2 is a bound on θ*'s scale; a
            learned reward has its own (a CNN reward's failing step can cost −7), and a fixed −2 then lifts
            every failure's value to about −2 and can rank a span that falls above a tower that stands.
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
    target_lower_bound: float | str | None = -2.0
    updates_per_step: float = 1.0
    warmup: int = 512
    buffer_capacity: int = 1_000_000
    loss_function: str = "smooth_l1"

    def __post_init__(self):
        bound = self.target_lower_bound
        if isinstance(bound, str) and bound != LOWEST_REWARD:
            raise ValueError(f"agent.sac.target_lower_bound={bound!r}: allowed are a number, null or {LOWEST_REWARD!r}")

    @property
    def follows_rewards(self) -> bool:
        """True if the target's lower bound is the lowest stored reward rather than a constant."""
        return self.target_lower_bound == LOWEST_REWARD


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
        target_lower_bound=None if cfg.follows_rewards else cfg.target_lower_bound,  # set by SACAgent then
    )
    loss.make_value_estimator(gamma=cfg.gamma)
    return loss


def make_optimizers(loss: DiscreteSACLoss, cfg: SACConfig) -> dict[str, torch.optim.Optimizer]:
    """NAdam for actor and critics, Adam for log α."""
    actor_params = list(loss.actor_network_params.flatten_keys().values())
    critic_params = list(loss.qvalue_network_params.flatten_keys().values())
    return {
        "actor": torch.optim.NAdam(actor_params, lr=cfg.lr, weight_decay=cfg.weight_decay),
        "critic": torch.optim.NAdam(critic_params, lr=cfg.lr, weight_decay=cfg.weight_decay),
        "alpha": torch.optim.Adam([loss.log_alpha], lr=cfg.alpha_lr),
    }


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
        self._shape = (in_planes, grid)
        self.cfg, self.network = cfg, network
        self.device = resolve_device(device)
        self.actor = make_actor(in_planes, grid, network)
        self.loss = make_loss(self.actor, make_qnet(in_planes, grid, network), cfg, network.batch_norm)
        self.loss.to(self.device)
        self.target_updater = FusedSoftUpdate(self.loss, tau=cfg.tau)
        self.optimizers = make_optimizers(self.loss, cfg)
        self.buffer = make_replay_buffer(cfg.buffer_capacity, cfg.batch_size)
        self.num_updates = 0
        self.loss.eval()  # acting uses batch-norm running statistics; update() switches to training

    def reinitialise(self) -> None:
        """New networks, targets, α, optimisers and an empty replay buffer, drawn from torch's generator as a new
        agent of the same settings would be; the same object, so that whoever holds the agent sees the new one."""
        self.__init__(*self._shape, self.network, self.cfg, self.device)

    def store(self, transitions: TensorDictBase) -> None:
        """Add a flat batch of transitions to the replay buffer."""
        self.buffer.extend(compact(transitions.select(*self.stored_keys(), strict=False).clone()))
        if self.cfg.follows_rewards and transitions.numel():
            lowest = float(transitions.get(("next", "reward")).min())
            current = self.loss.target_lower_bound
            self.loss.target_lower_bound = lowest if current is None else min(current, lowest)

    @property
    def target_lower_bound(self) -> float | None:
        """The lower bound on the critic's target now in use (``None``: none)."""
        return self.loss.target_lower_bound

    def _bound_from_buffer(self) -> None:
        """With ``target_lower_bound="lowest_reward"``: the lowest reward the buffer holds (after a relabelling
        or a reload; between them, :meth:`store` only lowers it, so a reward overwritten in a full buffer
        can keep it lower than the buffer's lowest, a looser bound)."""
        n = len(self.buffer)
        if self.cfg.follows_rewards and n:
            self.loss.target_lower_bound = float(stored_rewards(self.buffer).min())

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
        relabel_rewards(self.buffer, reward, chunk)
        self._bound_from_buffer()

    def save_buffer(self, path: Path) -> None:
        """Write the stored transitions (not the whole preallocated capacity) to the folder ``path``
        (:func:`bridge.agents.replay.save_transitions`)."""
        save_transitions(self.buffer, path)

    def load_buffer(self, path: Path) -> None:
        """Refill the (empty) replay buffer from :meth:`save_buffer`'s folder."""
        load_transitions(self.buffer, path)
        self._bound_from_buffer()
