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
from torch.func import functional_call
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers import RandomSampler
from torchrl.modules import MaskedCategorical, ProbabilisticActor
from torchrl.objectives import DiscreteSACLoss, SoftUpdate
from torchrl.objectives.utils import distance_loss

from bridge.agents.networks import NetworkSpec, PolicyNet, QNet
from bridge.devices import on_device_of, resolve_device
from bridge.sim import NUM_DIRECTIONS
from bridge.sim.observation import FRICTION_PLANE

# Masked logits are −1e8, not −inf: with −inf the first actor loss is NaN (0·(−inf)); docs/contributing.md#torchrl-traps.
MASKED_LOGIT = -1e8
# ``target_lower_bound`` that follows the rewards the agent learns from (see SACConfig).
LOWEST_REWARD = "lowest_reward"
OBSERVATION_KEYS = ("observation", ("next", "observation"))
# How a saved replay buffer lays out its observations (``compact``): planes last. Older buffers have none.
PLANES_LAST = "planes_last"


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


class BoundedDiscreteSACLoss(DiscreteSACLoss):
    """``DiscreteSACLoss`` with the report's optional lower bound on the critic's target, and a direct forward.

    Every return of the task is at least the failure penalty, so clamping the target there removes a
    source of over-pessimistic bootstrapping early in training.

    :meth:`forward` computes ``DiscreteSACLoss``'s three losses from the same parameters (torchrl's actor, its
    twin critics and their delayed targets, log α, the TD(0) estimator's γ) on plain tensors. With networks this
    small, half of torchrl's own forward is the per-operation cost of its TensorDict plumbing (swapping parameters
    into modules, building intermediate TensorDicts, evaluating the critics a second time, detached, for the actor
    loss); the direct forward computes each network once per input and is checked against torchrl's in the tests
    (the same losses and gradients). :meth:`reference_forward` is torchrl's own.
    """

    def __init__(self, *args, target_lower_bound: float | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.target_lower_bound = target_lower_bound
        policies = [m for m in self.actor_network.modules() if isinstance(m, PolicyNet)]
        critics = [m for m in self.qvalue_network.modules() if isinstance(m, QNet)]
        if len(policies) != 1 or len(critics) != 1:
            raise TypeError("BoundedDiscreteSACLoss needs an actor around one PolicyNet and a critic around one QNet")
        self._policy_net, self._critic_net = policies[0], critics[0]
        prefix = [n for n, m in self.qvalue_network.named_modules() if m is self._critic_net][0]
        self._critic_prefix = f"{prefix}." if prefix else ""

    def reference_forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """torchrl's ``DiscreteSACLoss.forward`` (with the lower bound), which :meth:`forward` must equal."""
        return super().forward(tensordict)

    def forward(self, tensordict: TensorDictBase) -> dict[str, torch.Tensor]:
        """``loss_actor``, ``loss_qvalue``, ``loss_alpha`` (to sum and back-propagate), ``alpha`` and ``entropy``."""
        observation, action = tensordict.get("observation"), tensordict.get("action")
        after = tensordict.get("next")
        alpha = self._alpha
        # The networks in torchrl's order, so that the actor's and the target critics' batch-norm statistics agree.
        with torch.no_grad():
            next_log_prob, next_prob = self._policy(after.get("observation"), after.get("action_mask"))
            next_log_prob = torch.log(torch.where(next_prob == 0, 1e-8, next_prob))
            next_q = self._critics(after.get("observation"), self.target_qvalue_network_params)
            next_value = (next_prob * (next_q.min(0)[0] - alpha * next_log_prob)).sum(-1, keepdim=True)
            not_terminated = (~after.get("terminated")).int()
            target = self._bounded(
                (after.get("reward") + self.value_estimator.gamma * not_terminated * next_value).squeeze(-1))
        q = self._critics(observation, self.qvalue_network_params)
        chosen = q.gather(-1, action.expand(q.shape[0], *action.shape).unsqueeze(-1)).squeeze(-1)
        loss_qvalue = distance_loss(chosen, target.expand_as(chosen), loss_function=self.loss_function).sum(0).mean()
        log_prob, prob = self._policy(observation, tensordict.get("action_mask"))
        loss_actor = (prob * (alpha * log_prob - q.detach().min(0)[0])).sum(-1).mean()
        negative_entropy = (log_prob * prob).sum(-1).detach()
        loss_alpha = (-self.log_alpha * (negative_entropy + self.target_entropy)).mean()
        return {"loss_actor": loss_actor, "loss_qvalue": loss_qvalue, "loss_alpha": loss_alpha,
                "alpha": alpha, "entropy": -negative_entropy.mean()}

    def _policy(self, observation: torch.Tensor, action_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised log-probabilities and probabilities of the masked policy (``MaskedCategorical``'s)."""
        logits, safe = self._policy_net(observation, action_mask)
        masked = logits.masked_fill(~safe, MASKED_LOGIT)
        log_prob = masked - masked.logsumexp(-1, keepdim=True)  # as torch's Categorical normalises them
        return log_prob, log_prob.softmax(-1)

    def _critics(self, observation: torch.Tensor, params) -> torch.Tensor:
        """Q-values of every critic, ``(num_qvalue_nets, B, 6)``: vmapped, or one after the other with batch norm."""
        n = len(self._critic_prefix)
        stacked = {k[n:]: v for k, v in params.flatten_keys(".").items()}
        if self.deactivate_vmap:
            return torch.stack([
                functional_call(self._critic_net, {k: v[i] for k, v in stacked.items()}, (observation,))
                for i in range(self.num_qvalue_nets)])
        return torch.vmap(lambda p: functional_call(self._critic_net, p, (observation,)))(stacked)

    def _compute_target(self, tensordict: TensorDictBase) -> torch.Tensor:
        return self._bounded(super()._compute_target(tensordict))

    def _bounded(self, target: torch.Tensor) -> torch.Tensor:
        """The critic's target clamped from below at ``target_lower_bound`` (unchanged if it is ``None``)."""
        return target if self.target_lower_bound is None else target.clamp_min(self.target_lower_bound)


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


class FusedSoftUpdate(SoftUpdate):
    """torchrl's ``SoftUpdate`` (every target parameter ``lerp_`` towards its source by τ) as one foreach call.

    torchrl's :meth:`SoftUpdate.step` walks its TensorDicts of parameters at every update (about 0.3 ms on this
    project's CPU, 2 % of a default update); the same ``lerp_`` of the same tensors over two fixed lists of them
    takes a tenth of that, bit for bit the same (``tests/test_agent.py``). The lists hold the parameters themselves,
    so a ``load_state_dict`` (which copies into them) keeps them valid; a new agent builds new ones.
    """

    def __init__(self, loss: DiscreteSACLoss, tau: float):
        super().__init__(loss, tau=tau)
        keys = [k if isinstance(k, tuple) else (k,) for k in self._sources.keys(True, True)]
        self._targets_list = [self._targets.get((f"target_{k[0]}", *k[1:])).data for k in keys]
        self._sources_list = [self._sources.get(k).data for k in keys]

    def step(self) -> None:
        torch._foreach_lerp_(self._targets_list, self._sources_list, 1 - self.eps)


def make_replay_buffer(capacity: int, batch_size: int, device: str = "cpu") -> TensorDictReplayBuffer:
    """Uniform replay (prioritised replay does not load with torch 2.13; docs/contributing.md#torchrl-traps), read
    row by row (:class:`RowStorage`)."""
    return TensorDictReplayBuffer(
        storage=RowStorage(capacity, device=device), sampler=RandomSampler(), batch_size=batch_size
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
    """Store observations as int8, planes last: 4× less replay memory, and batches that convolve fast.

    Every plane value is a multiple of ½, except the friction plane's μ: that constant plane is kept exactly,
    as one float per transition beside the observation, and put back by :func:`expand`. The planes are stored
    ``(…, H, W, C)``, so that :func:`expand` hands the networks channels-last observations without a transpose
    (:class:`bridge.agents.networks.ChannelsLastConv2d`).
    """
    for key in OBSERVATION_KEYS:
        if key in td.keys(include_nested=True):
            planes = td.get(key)
            td.set(_friction_key(key), planes[..., FRICTION_PLANE, 0, 0].to(torch.float32))
            td.set(key, _planes_last((planes * 2).to(torch.int8)))
    return td


def _planes_last(planes: torch.Tensor) -> torch.Tensor:
    """``(…, C, H, W)`` observations stored ``(…, H, W, C)``, as :func:`compact` keeps them."""
    return planes.movedim(-3, -1).contiguous()


def expand(td: TensorDictBase) -> TensorDictBase:
    """Undo :func:`compact` on a sampled batch: float32 observations ``(…, C, H, W)``, channels-last in memory."""
    for key in OBSERVATION_KEYS:
        if key in td.keys(include_nested=True):
            planes = td.get(key).to(torch.float32).mul_(0.5)
            planes[..., FRICTION_PLANE] = td.get(_friction_key(key))[..., None, None]
            td.set(key, planes.movedim(-1, -3))
    return td


class RowStorage(LazyTensorStorage):
    """``LazyTensorStorage`` that reads a sampled batch with ``index_select``.

    torchrl indexes every stored tensor with the batch's indices (``tensor[index]``), which for an int8
    observation is an element-by-element gather: about 0.5 ms for 128 observations on this project's CPU,
    against 25 µs for ``index_select``'s copy of whole rows. The same rows in the same order.
    """

    def get(self, index):
        if not (self.initialized and isinstance(index, torch.Tensor) and index.ndim == 1
                and not index.is_floating_point() and index.dtype != torch.bool):
            return super().get(index)
        rows = index.to(self.device)
        return self._storage.apply(lambda stored: stored.index_select(0, rows), batch_size=rows.shape)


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
            self.loss.target_lower_bound = float(self.buffer.storage._storage.get(("next", "reward"))[:n].min())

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
        self._bound_from_buffer()

    def save_buffer(self, path: Path) -> None:
        """Write the stored transitions (not the whole preallocated capacity) to the folder ``path``.

        ``TensorDictReplayBuffer.dumps`` writes the full capacity, gigabytes for a few transitions.
        """
        n = len(self.buffer)
        path.mkdir(parents=True, exist_ok=True)
        if n:
            self.buffer.storage._storage[:n].memmap(str(path / "transitions"))
        torch.save({"count": n, "cursor": self.buffer._writer._cursor, "layout": PLANES_LAST}, path / "cursor.pt")

    def load_buffer(self, path: Path) -> None:
        """Refill the (empty) replay buffer from :meth:`save_buffer`'s folder."""
        from tensordict import TensorDict

        meta = torch.load(path / "cursor.pt")
        if meta["count"]:
            transitions = TensorDict.load_memmap(str(path / "transitions")).clone()
            if meta.get("layout") != PLANES_LAST:  # saved before observations were stored planes last
                for key in OBSERVATION_KEYS:
                    if key in transitions.keys(include_nested=True):
                        transitions.set(key, _planes_last(transitions.get(key)))
            self.buffer.extend(transitions)
        self.buffer._writer._cursor = meta["cursor"]
        self._bound_from_buffer()
