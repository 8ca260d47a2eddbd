"""The discrete SAC loss the agent learns with, checked against torchrl's, and its fused soft target update.

:class:`BoundedDiscreteSACLoss` is torchrl's ``DiscreteSACLoss`` with an optional lower bound on the critic's
target and a direct forward on plain tensors; :meth:`BoundedDiscreteSACLoss.reference_forward` is torchrl's own,
which the tests hold it to bit for bit. :class:`FusedSoftUpdate` is torchrl's ``SoftUpdate`` as one foreach call,
held to it the same way.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torch.func import functional_call
from torchrl.objectives import DiscreteSACLoss, SoftUpdate
from torchrl.objectives.utils import distance_loss

from bridge.agents.networks import PolicyNet, QNet

# Masked logits are −1e8, not −inf: with −inf the first actor loss is NaN (0·(−inf)); docs/contributing.md#torchrl-traps.
MASKED_LOGIT = -1e8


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
