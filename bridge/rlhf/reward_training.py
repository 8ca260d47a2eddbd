"""Fitting reward models to comparisons: the optimisers, the bootstrap and the Bradley–Terry fit.

:class:`RewardTraining` is the ``reward_model.trainer`` settings, the one place where reward training is set
(``conf/reward_model/*.yaml``); :class:`RewardTrainer` holds an ensemble's optimisers and fits it round after
round. Linear members under plain Adam are fitted in one vectorised pass (:meth:`RewardTrainer._fit_linear`,
checked step for step against the general path); CNN members read their mini-batches from a
:class:`bridge.rlhf.step_table.StepTable` of the fit's distinct steps.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import warnings
from typing import Callable, Sequence

import numpy as np
import torch

from bridge.rlhf.preferences import Comparison, EpisodeBatch, bradley_terry_loss
from bridge.rlhf.reward_models import LinearRewardModel, RewardEnsemble, RewardModel
from bridge.rlhf.step_table import batch_loss as _batch_loss

OPTIMIZERS = {"adam": torch.optim.Adam, "nadam": torch.optim.NAdam}
# Where a round's fit starts (RewardTraining.init).
STARTS = ("continue", "fresh")


@dataclasses.dataclass(frozen=True)
class RewardTraining:
    """How the reward models are fitted (``reward_model.trainer``; defaults: the linear reward's).

    Attributes:
        epochs: passes over the reward buffer per round (the report: 1000).
        batch_size: pairs per optimiser step (the report: 1, a step per pair; 32 here, with a larger ``lr``).
        buffer: the fit uses the last N comparisons (FIFO; the report: 100).
        init: where each round's fit starts: ``"continue"`` from the previous round's reward (the report's loop),
            or ``"fresh"`` from the members' initial parameters with new optimisers, so that every round's reward,
            the final one included, is a fit from scratch on its comparisons.
        optimizer: ``"adam"`` (the original code) or ``"nadam"`` (the report's annex A.2, Table 6).
        lr: learning rate. weight_decay: the optimiser's weight decay.
        outcome_lr: the learning rate of a CNN's added outcome weights (``None``: ``lr``).
        bootstrap: fit each member on its own resample, with replacement, of the comparisons (drawn anew at every
            fit); ``None``: on for an ensemble of two or more members, off for one model. On a single model it
            would only throw comparisons away, so ``True`` there is ignored with a warning.
        validation: the share of a fit's comparisons held back from it, drawn anew at every fit (0: none, every
            comparison fitted). Each member's Bradley–Terry loss on them is measured after every epoch, and the
            member ends the fit at the parameters of its epoch with the lowest. Labels only: θ* never enters.
        patience: with ``validation``, stop a member's fit once this many epochs have passed without a lower
            validation loss (``None``: every one of ``epochs``).
    """

    epochs: int = 1000
    batch_size: int = 32
    buffer: int = 100
    init: str = "continue"
    optimizer: str = "adam"
    lr: float = 1e-2
    weight_decay: float = 0.0
    outcome_lr: float | None = None
    bootstrap: bool | None = None
    validation: float = 0.0
    patience: int | None = None

    def __post_init__(self):
        for key, allowed in (("init", STARTS), ("optimizer", tuple(OPTIMIZERS))):
            if getattr(self, key) not in allowed:
                raise ValueError(f"reward_model.trainer.{key}={getattr(self, key)!r}: allowed are "
                                 f"{', '.join(map(repr, allowed))}")
        if not 0 <= self.validation < 1:
            raise ValueError(f"reward_model.trainer.validation={self.validation}: allowed: a share in [0, 1) of a "
                             f"fit's comparisons to hold back (0: none)")
        if self.patience is not None and (self.patience < 1 or not self.validation):
            raise ValueError(f"reward_model.trainer.patience={self.patience}: allowed: null, or ≥ 1 epochs with "
                             f"reward_model.trainer.validation > 0 (it stops on the held-back comparisons' loss)")


def make_optimizer(model: RewardModel, settings: RewardTraining) -> torch.optim.Optimizer:
    """The optimiser of one member under ``settings``."""
    return OPTIMIZERS[settings.optimizer](model.parameter_groups(settings.outcome_lr), lr=settings.lr,
                                          weight_decay=settings.weight_decay)


class RewardTrainer:
    """Fits an ensemble to comparisons round after round, with an optimiser per member.

    Args:
        ensemble: the reward models (fitted in place).
        settings: how (:class:`RewardTraining`).
    """

    def __init__(self, ensemble: RewardEnsemble, settings: RewardTraining | None = None):
        self.ensemble, self.settings = ensemble, settings or RewardTraining()
        members = ensemble.members
        if self.settings.bootstrap and len(members) == 1:
            warnings.warn("reward_model.trainer.bootstrap=true is ignored for a single reward model (ensemble size "
                          "1): it would fit the one model on a resample and lose about a third of the comparisons",
                          UserWarning, stacklevel=2)
        self.bootstrap = len(members) > 1 and self.settings.bootstrap is not False
        self.epochs_run: list[int] = []  # with validation: per member, the epochs of its last fit and its best
        self.validation_losses: list[float] = []  # loss on the held-back comparisons (fit_metrics)
        self.optimizers = [make_optimizer(m, self.settings) for m in members]
        self._initial = copy.deepcopy(ensemble.state_dict())  # what reset() goes back to

    def reset(self) -> None:
        """Every member back at the parameters it was built with, and fresh optimisers: the next fit starts from
        scratch, as a new ensemble of the same seeds would (``reward_model.trainer.init=fresh``)."""
        self.ensemble.load_state_dict(self._initial)
        self.optimizers = [make_optimizer(m, self.settings) for m in self.ensemble.members]

    def fit_round(self, comparisons: Sequence[Comparison], gamma: float, rng: np.random.Generator) -> float:
        """A round's fit: from scratch if ``init`` is ``"fresh"``, on the last ``buffer`` of ``comparisons``."""
        if self.settings.init == "fresh":
            self.reset()
        return self.fit(list(comparisons)[-self.settings.buffer:], gamma, rng)

    def fit(self, comparisons: Sequence[Comparison], gamma: float, rng: np.random.Generator,
            dedupe: bool = True) -> float:
        """Train every member on ``comparisons`` (Bradley–Terry, ``settings.epochs`` passes in mini-batches of
        ``settings.batch_size``); returns the last epoch's mean loss.

        Each member draws its bootstrap resample (if :attr:`bootstrap`) and sees it in its own shuffled order.
        With ``settings.validation``, a share of the comparisons is held back and each member ends at its best
        epoch on them (:meth:`_fit_validated`); without it, no draw is added and the fit is as it was.

        Args:
            dedupe: CNN members read their mini-batches from a :class:`bridge.rlhf.step_table.StepTable` built
                once per fit. Without batch norm (:attr:`CNNRewardModel.rows_are_independent`), each distinct
                step of a mini-batch goes through the network once, both sides of the pairs in one pass: the same loss and gradients
                up to the order of float sums. With batch norm, two passes over every real step as before, only
                gathered from the table: the same numbers. ``False``: every mini-batch as two
                ``RewardModel.returns`` of its episodes (the straightforward path, which
                ``benchmarks/bench_reward_fit.py`` and the tests compare with).
        """
        epochs, batch_size, ensemble = self.settings.epochs, self.settings.batch_size, self.ensemble
        if not comparisons:
            return float("nan")
        device = ensemble.device
        first, second = (EpisodeBatch.of([getattr(c, side) for c in comparisons], gamma, ensemble.needs_observations)
                         .to(device).precomputed() for side in ("first", "second"))
        labels = torch.tensor([c.label for c in comparisons], dtype=torch.float32, device=device)
        n = len(comparisons)
        held = self._held_back(n, rng)
        if len(held):
            return self._fit_validated(first, second, labels, held, rng, tables={} if dedupe else None)
        batches = max(1, math.ceil(n / batch_size))
        if self._fits_linear_in_closed_form():
            orders = []  # the generator is drawn in the order of the general path below: the same batches
            for _ in ensemble.members:
                sample = rng.integers(0, n, size=n) if self.bootstrap else np.arange(n)
                orders.append(np.stack([sample[rng.permutation(n)] for _ in range(epochs)]))
            return self._fit_linear(first.discounted_features - second.discounted_features, labels,
                                    np.stack(orders, axis=1), batches)
        last, tables = [], {}
        for member, optimizer in zip(ensemble.members, self.optimizers):
            sample = rng.integers(0, n, size=n) if self.bootstrap else np.arange(n)
            batch_loss = _batch_loss(member, first, second, labels, tables if dedupe else None)
            member.train()
            for _ in range(epochs):
                losses = _epoch(member, optimizer, batch_loss, np.array_split(sample[rng.permutation(n)], batches))
            last.append(_mean(losses))
            member.eval()
        return float(np.mean(last))

    def _held_back(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """The comparisons a fit holds back (``validation``), at least one and at least one fitted; none without
        ``validation`` (and then no draw from ``rng``: the fit is the one it was without the setting)."""
        if not self.settings.validation or n < 2:
            return np.array([], dtype=np.int64)
        size = min(n - 1, max(1, round(self.settings.validation * n)))
        return np.sort(rng.permutation(n)[:size])

    def _fit_validated(self, first: EpisodeBatch, second: EpisodeBatch, labels: torch.Tensor, held: np.ndarray,
                       rng: np.random.Generator, tables: dict | None) -> float:
        """:meth:`fit` on the comparisons not ``held`` back; each member measured on the held-back ones after every
        epoch, ending at its best epoch's parameters (stopped after ``patience`` epochs without a better one).
        Records the epochs each member ran and its best validation loss (:meth:`fit_metrics`). Returns, as
        :meth:`fit` does, the members' mean training loss over their last epoch."""
        epochs, patience = self.settings.epochs, self.settings.patience
        pool = np.setdiff1d(np.arange(len(labels)), held)
        m = len(pool)
        batches = max(1, math.ceil(m / self.settings.batch_size))
        held_index = torch.from_numpy(held)
        held_first, held_second, held_labels = first.subset(held_index), second.subset(held_index), labels[held_index]
        last, self.validation_losses, self.epochs_run = [], [], []
        for member, optimizer in zip(self.ensemble.members, self.optimizers):
            sample = pool[rng.integers(0, m, size=m)] if self.bootstrap else pool
            batch_loss = _batch_loss(member, first, second, labels, tables)
            best, best_state, since, epoch = math.inf, None, 0, 0
            for epoch in range(1, epochs + 1):
                member.train()
                losses = _epoch(member, optimizer, batch_loss, np.array_split(sample[rng.permutation(m)], batches))
                member.eval()
                with torch.no_grad():
                    loss = float(bradley_terry_loss(member.returns(held_first), member.returns(held_second),
                                                    held_labels))
                if loss < best:
                    best, since = loss, 0
                    best_state = {k: v.detach().clone() for k, v in member.state_dict().items()}
                else:
                    since += 1
                    if patience is not None and since >= patience:
                        break
            member.load_state_dict(best_state)
            last.append(_mean(losses))
            self.validation_losses.append(best)
            self.epochs_run.append(epoch)
        return float(np.mean(last))

    def fit_metrics(self) -> dict[str, float]:
        """What the last fit measured beyond its loss: with ``validation``, the members' mean best loss on the
        held-back comparisons (``validation_loss``) and the mean epochs they ran (``fit_epochs``); else nothing."""
        if not self.epochs_run:
            return {}
        return {"validation_loss": float(np.mean(self.validation_losses)), "fit_epochs": float(np.mean(self.epochs_run))}

    def _fits_linear_in_closed_form(self) -> bool:
        """True for linear members under plain Adam: :meth:`_fit_linear` then does their whole fit at once."""
        return all(isinstance(m, LinearRewardModel) and type(o) is torch.optim.Adam for m, o in
                   zip(self.ensemble.members, self.optimizers)) and all(_plain_adam(o) for o in self.optimizers)

    @torch.no_grad()
    def _fit_linear(self, difference: torch.Tensor, labels: torch.Tensor, orders: np.ndarray, batches: int) -> float:
        """Every linear member's Bradley–Terry fit by Adam in one vectorised pass over the members.

        The same steps as the general path (the loss's gradient ``Δφᵀ(σ(Δφ·w) − μ)/b`` written out, torch's Adam
        update, the normalisation after each step), without autograd and optimiser calls on a 6-vector: a
        round's fit takes milliseconds instead of seconds. The members' Adam state is read from and written
        back to their optimisers, so checkpoints and later fits continue it.

        Args:
            difference: ``Σγ^tφ`` of the first episodes minus the second's, ``(n, 6)``. labels: μ, ``(n,)``.
            orders: the comparisons each step of each member uses, ``(epochs, L, n)``, split into ``batches``.
        """
        params = [m.w for m in self.ensemble.members]
        states = [o.state[p] for o, p in zip(self.optimizers, params)]
        w = torch.stack([p.detach() for p in params])
        zeros = torch.zeros_like(w)
        m = torch.stack([s["exp_avg"] for s in states]) if states[0] else zeros.clone()
        v = torch.stack([s["exp_avg_sq"] for s in states]) if states[0] else zeros.clone()
        step = float(states[0]["step"]) if states[0] else 0.0
        group = self.optimizers[0].param_groups[0]
        lr, (beta1, beta2), eps = group["lr"], group["betas"], group["eps"]
        model = self.ensemble.members[0]
        losses = torch.zeros(len(params), device=w.device)
        splits = np.array_split(np.arange(orders.shape[-1]), batches)
        for epoch, order in enumerate(torch.from_numpy(orders).to(w.device)):
            for part in splits:
                index = order[:, part]                                      # (L, b)
                d, mu = difference[index], labels[index]                     # (L, b, 6), (L, b)
                z = torch.einsum("lbk,lk->lb", d, w)
                gradient = torch.einsum("lbk,lb->lk", d, torch.sigmoid(z) - mu) / index.shape[1]
                step += 1
                m.lerp_(gradient, 1 - beta1)
                v.mul_(beta2).addcmul_(gradient, gradient, value=1 - beta2)
                denominator = (v.sqrt() / math.sqrt(1 - beta2**step)).add_(eps)
                w.addcdiv_(m, denominator, value=-lr / (1 - beta1**step))
                w = _normalised(w, model.normalisation, model.norm)
                if epoch == len(orders) - 1:
                    losses += torch.nn.functional.binary_cross_entropy_with_logits(z, mu, reduction="none").mean(1)
        for p, o, wi, mi, vi in zip(params, self.optimizers, w, m, v):
            p.copy_(wi)
            o.state[p] = {"step": torch.tensor(step), "exp_avg": mi.clone(), "exp_avg_sq": vi.clone()}
        return float((losses / len(splits)).mean())

    def optimizer_state(self) -> list[dict]:
        """The members' optimiser states (for a checkpoint)."""
        return [o.state_dict() for o in self.optimizers]

    def load_optimizer_state(self, states: list[dict]) -> None:
        """Continue from :meth:`optimizer_state`."""
        for o, s in zip(self.optimizers, states):
            o.load_state_dict(s)


def _epoch(member: RewardModel, optimizer: torch.optim.Optimizer, batch_loss: Callable[[torch.Tensor], torch.Tensor],
           parts: Sequence[np.ndarray]) -> list[torch.Tensor]:
    """One pass of a member's fit: an optimiser step per mini-batch of comparison indices; their losses."""
    losses = []
    for index in parts:
        loss = batch_loss(torch.from_numpy(index))
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        member.after_step()
        losses.append(loss.detach())  # read once the fit is over (_mean): no device sync per step
    return losses


def _mean(losses: Sequence[torch.Tensor]) -> float:
    return sum(float(loss) for loss in losses) / len(losses)


def _plain_adam(optimizer: torch.optim.Optimizer) -> bool:
    """Adam as :meth:`RewardTrainer._fit_linear` writes it out: one group, no weight decay, amsgrad or
    maximisation (what :func:`make_optimizer` builds for ``adam``)."""
    groups = optimizer.param_groups
    return len(groups) == 1 and not groups[0]["weight_decay"] and not groups[0]["amsgrad"] and not groups[0]["maximize"]


def _normalised(w: torch.Tensor, normalisation: str, norm: float) -> torch.Tensor:
    """``LinearRewardModel.after_step`` on every row of ``w`` (the members' coefficients)."""
    if normalisation == "report":
        w = w - w.mean(-1, keepdim=True)
        return w * (norm / w.norm(dim=-1, keepdim=True).clamp_min(1e-12))
    if normalisation == "ball":
        return w * (norm / w.norm(dim=-1, keepdim=True)).clamp_max(1.0)
    return w
