"""Reward models learned from preferences: linear over the six features, a CNN over the planes, ensembles.

Every model maps a transition to a reward, ``forward(features, next_observation) -> (...)``: the same
function is fitted to the preferences, relabels the replay buffer and rewards the policy (the original code
fitted w on unit-normalised features but rewarded the policy with raw ones; docs/algorithm.md).

An ensemble's members differ by their initialisation, their order of the pairs and, by default, their own
bootstrap resample of the comparisons (Christiano et al. 2017; B-Pref), so that their disagreement measures
what the comparisons leave open rather than the noise of one optimum reached L times.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import warnings
from typing import Callable, Sequence

import numpy as np
import torch
from torch import nn

from bridge.agents.networks import NetworkSpec, make_encoder, make_mlp
from bridge.devices import module_device
from bridge.rlhf.preferences import Comparison, EpisodeBatch, bradley_terry_loss
from bridge.sim import FEATURE_NAMES, NUM_FEATURES, THETA_STAR, Feature
from bridge.sim.observation import NUM_PLANES

THETA_NORM = float(np.linalg.norm(THETA_STAR))  # 5.404: learned rewards keep the scale SAC was tuned for
NORMALISATIONS = ("report", "ball", "none")
OPTIMIZERS = {"adam": torch.optim.Adam, "nadam": torch.optim.NAdam}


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
        lr: learning rate (the report: 1e-4, one step per pair).
        norm: the norm of the normalisation (‖θ*‖ = 5.40).
        optimizer: ``"adam"`` (the original code) or ``"nadam"`` (the report's annex A.2, Table 6).

    Raises:
        ValueError: for an unknown normalisation or optimiser.
    """

    def __init__(self, seed: int = 0, normalisation: str = "report", lr: float = 1e-4, norm: float = THETA_NORM,
                 optimizer: str = "adam"):
        super().__init__()
        if normalisation not in NORMALISATIONS:
            raise ValueError(f"unknown normalisation {normalisation!r}; allowed: {', '.join(NORMALISATIONS)}")
        if optimizer not in OPTIMIZERS:
            raise ValueError(f"unknown reward_model.model.optimizer {optimizer!r}; allowed: {', '.join(OPTIMIZERS)}")
        self.normalisation, self.lr, self.norm, self.optimizer = normalisation, lr, norm, optimizer
        generator = torch.Generator().manual_seed(seed)
        self.w = nn.Parameter(torch.randn(NUM_FEATURES, generator=generator))
        self.after_step()

    def forward(self, features: torch.Tensor, next_observation: torch.Tensor | None = None) -> torch.Tensor:
        return features.to(self.w.dtype) @ self.w

    def make_optimizer(self) -> torch.optim.Optimizer:
        return OPTIMIZERS[self.optimizer](self.parameters(), lr=self.lr)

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
        lr, weight_decay: NAdam settings.
        grid_size: the task's grid (the planes are ``grid_size + 1`` wide). bound: the largest reward.
        step_features: names of the features (``bridge.sim.FEATURE_NAMES``) the reward reads beside the planes;
            empty: the state after the transition only.
        outcome: how they enter, ``"joined"`` or ``"added"`` (above).
        outcome_lr: the learning rate of the added weights (``None``: ``lr``). At the network's 3e-5 they move
            by at most about 3e-5 a step, a few tenths over a whole run.

    Raises:
        ValueError: for a name that is not a feature, or another ``outcome``.
    """

    OUTCOMES = ("joined", "added")

    needs_observations = True

    def __init__(self, seed: int = 0, network: dict | NetworkSpec | None = None, lr: float = 3e-5,
                 weight_decay: float = 1e-4, grid_size: int = 15, bound: float = THETA_NORM,
                 step_features: Sequence[str] = ("success", "failure"), outcome: str = "joined",
                 outcome_lr: float | None = None):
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
        self.lr, self.weight_decay, self.bound = lr, weight_decay, bound
        self.outcome_lr = lr if outcome_lr is None else outcome_lr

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
        return _discounted_returns(self(batch.features[mask], batch.observations[mask]), mask, batch.discounts)

    @property
    def rows_are_independent(self) -> bool:
        """True if a transition's reward depends on that transition alone, in training too: no batch norm (whose
        statistics mix the rows of a pass) and no dropout. Then a step that occurs twice needs one pass, and
        both sides of a pair can share one (:class:`StepTable`)."""
        return not any(isinstance(m, (nn.modules.batchnorm._BatchNorm, nn.modules.dropout._DropoutNd))
                       for m in self.modules())

    def make_optimizer(self) -> torch.optim.Optimizer:
        if self.outcome != "added" or self.outcome_lr == self.lr:
            return torch.optim.NAdam(self.parameters(), lr=self.lr, weight_decay=self.weight_decay)
        network = [p for name, p in self.named_parameters() if name != "outcome_weight"]
        return torch.optim.NAdam([{"params": network}, {"params": [self.outcome_weight], "lr": self.outcome_lr}],
                                 lr=self.lr, weight_decay=self.weight_decay)


class RewardEnsemble(nn.Module):
    """L reward models with their own initialisation, order of the pairs and bootstrap resample; their mean is
    the reward.

    Args:
        members: the models (at least one, all of the same kind).
        bootstrap: fit each member on its own resample, with replacement, of the comparisons (drawn anew at
            every fit); ``None``: on for an ensemble of two or more members, off for one model. On a single
            model it would only throw comparisons away, so ``True`` there is ignored with a warning.
    """

    def __init__(self, members: Sequence[RewardModel], bootstrap: bool | None = None):
        super().__init__()
        if not members:
            raise ValueError("a reward ensemble needs at least one member")
        self.members = nn.ModuleList(members)
        self.optimizers = [m.make_optimizer() for m in members]
        if bootstrap and len(members) == 1:
            warnings.warn("reward_model.bootstrap=true is ignored for a single reward model (ensemble size 1): "
                          "it would fit the one model on a resample and lose about a third of the comparisons",
                          UserWarning, stacklevel=2)
        self.bootstrap = len(members) > 1 and bootstrap is not False
        self._initial = copy.deepcopy(self.state_dict())  # what reset() goes back to

    def reset(self) -> None:
        """Every member back at the parameters it was built with, and fresh optimisers: the next fit starts from
        scratch, as a new ensemble of the same seeds would (``rlhf.reward_init=fresh``)."""
        self.load_state_dict(self._initial)
        self.optimizers = [m.make_optimizer() for m in self.members]

    @property
    def needs_observations(self) -> bool:
        return self.members[0].needs_observations

    @property
    def device(self) -> torch.device:
        """Where the members are (``ensemble.to(device)`` moves them; batches follow them there)."""
        return module_device(self)

    def forward(self, features: torch.Tensor, next_observation: torch.Tensor | None = None) -> torch.Tensor:
        """The mean reward of the members (what the policy is trained on)."""
        return torch.stack([m(features, next_observation) for m in self.members]).mean(0)

    @torch.no_grad()
    def preference_probabilities(self, first: EpisodeBatch, second: EpisodeBatch) -> torch.Tensor:
        """``P_i(first ≻ second)`` per member, shape ``(L, E)``, on the CPU."""
        first, second = first.to(self.device), second.to(self.device)
        return torch.stack([torch.sigmoid(m.returns(first) - m.returns(second)) for m in self.members]).cpu()

    def preference_metrics(self, first: EpisodeBatch, second: EpisodeBatch, labels: torch.Tensor) -> dict[str, float]:
        """``accuracy``: how often the members' mean ``P(first ≻ second)`` is on the side of the hard ``labels``;
        for an ensemble, ``p_variance``: the mean over the pairs of the members' variance of that probability."""
        probabilities = self.preference_probabilities(first, second)
        metrics = {"accuracy": float(((probabilities.mean(0) > 0.5).float() == labels).float().mean())}
        if len(self.members) > 1:
            metrics["p_variance"] = float(preference_variance(probabilities).mean())
        return metrics

    def fit(self, comparisons: Sequence[Comparison], gamma: float, epochs: int, batch_size: int,
            rng: np.random.Generator, dedupe: bool = True) -> float:
        """Train every member on ``comparisons`` (Bradley–Terry, mini-batches); returns the last epoch's mean loss.

        Each member draws its bootstrap resample (if :attr:`bootstrap`) and sees it in its own shuffled order.

        Args:
            dedupe: CNN members read their mini-batches from a :class:`StepTable` built once per fit. Without
                batch norm (:attr:`CNNRewardModel.rows_are_independent`), each distinct step of a mini-batch
                goes through the network once, both sides of the pairs in one pass: the same loss and gradients
                up to the order of float sums. With batch norm, two passes over every real step as before, only
                gathered from the table: the same numbers. ``False``: every mini-batch as two
                :meth:`RewardModel.returns` of its episodes (the straightforward path, which
                ``benchmarks/bench_reward_fit.py`` and the tests compare with).
        """
        if not comparisons:
            return float("nan")
        device = self.device
        first = EpisodeBatch.of([c.first for c in comparisons], gamma, self.needs_observations).to(device).precomputed()
        second = EpisodeBatch.of([c.second for c in comparisons], gamma, self.needs_observations).to(device).precomputed()
        labels = torch.tensor([c.label for c in comparisons], dtype=torch.float32, device=device)
        n = len(comparisons)
        batches = max(1, math.ceil(n / batch_size))
        if self._fits_linear_in_closed_form():
            orders = []  # the generator is drawn in the order of the general path below: the same batches
            for _ in self.members:
                sample = rng.integers(0, n, size=n) if self.bootstrap else np.arange(n)
                orders.append(np.stack([sample[rng.permutation(n)] for _ in range(epochs)]))
            return self._fit_linear(first.discounted_features - second.discounted_features, labels,
                                    np.stack(orders, axis=1), batches)
        last, tables = [], {}
        for member, optimizer in zip(self.members, self.optimizers):
            sample = rng.integers(0, n, size=n) if self.bootstrap else np.arange(n)
            batch_loss = _batch_loss(member, first, second, labels, tables if dedupe else None)
            member.train()
            for _ in range(epochs):
                losses = []
                for index in np.array_split(sample[rng.permutation(n)], batches):
                    loss = batch_loss(torch.from_numpy(index))
                    optimizer.zero_grad(set_to_none=True)
                    loss.backward()
                    optimizer.step()
                    member.after_step()
                    losses.append(loss.detach())  # read once the epoch is over: no device sync per step
            last.append(sum(float(loss) for loss in losses) / len(losses))
            member.eval()
        return float(np.mean(last))

    def _fits_linear_in_closed_form(self) -> bool:
        """True for linear members under plain Adam: :meth:`_fit_linear` then does their whole fit at once."""
        return all(isinstance(m, LinearRewardModel) and type(o) is torch.optim.Adam for m, o in
                   zip(self.members, self.optimizers)) and all(_plain_adam(o) for o in self.optimizers)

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
        params = [m.w for m in self.members]
        states = [o.state[p] for o, p in zip(self.optimizers, params)]
        w = torch.stack([p.detach() for p in params])
        zeros = torch.zeros_like(w)
        m = torch.stack([s["exp_avg"] for s in states]) if states[0] else zeros.clone()
        v = torch.stack([s["exp_avg_sq"] for s in states]) if states[0] else zeros.clone()
        step = float(states[0]["step"]) if states[0] else 0.0
        group = self.optimizers[0].param_groups[0]
        lr, (beta1, beta2), eps = group["lr"], group["betas"], group["eps"]
        model = self.members[0]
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

    def optimizer_state(self) -> list[dict]:
        return [o.state_dict() for o in self.optimizers]

    def load_optimizer_state(self, states: list[dict]) -> None:
        for o, s in zip(self.optimizers, states):
            o.load_state_dict(s)


@dataclasses.dataclass(frozen=True)
class StepTable:
    """The real transitions of a fit's comparisons as rows of one table, and the row of every step.

    A fit passes over the same comparisons a thousand times, and many of their steps are the same transition:
    the episodes of one task begin with the same first placements, and a policy late in training repeats
    itself. Built once per fit, the table lets each mini-batch encode only the distinct rows it needs.

    Attributes:
        features: ``(U, 6)``. observations: ``(U, C, H, W)``: the rows, channels-last in memory. An encoder's
            first convolution runs on that layout (``bridge.agents.networks.ChannelsLastConv2d``); laid out so
            once per fit, a mini-batch's rows are read as whole rows (``index_select``) already in it (the plain
            layout was gathered and then copied to it at every step; ``docs/performance.md``).
        rows: per side (the first episodes, the second), the row of every step, ``(E, T)`` (0 at padding).
        masks, discounts: per side, the batch's (``EpisodeBatch.mask``, ``discounts``).
        steps: the real steps of both sides (``U`` of them are distinct).
    """

    features: torch.Tensor
    observations: torch.Tensor
    rows: tuple[torch.Tensor, torch.Tensor]
    masks: tuple[torch.Tensor, torch.Tensor]
    discounts: tuple[torch.Tensor, torch.Tensor]
    steps: int

    @classmethod
    def of(cls, first: EpisodeBatch, second: EpisodeBatch, columns: Sequence[int] | None) -> "StepTable":
        """The table of both sides' real steps (with their next observations).

        Args:
            columns: the features that, beside the planes, make a row distinct (the model's step features);
                ``None``: no deduplication, every real step its own row, in the order of ``batch[mask]``.
        """
        observations = torch.cat([first.observations[first.mask], second.observations[second.mask]])
        features = torch.cat([first.features[first.mask], second.features[second.mask]])
        steps = len(features)
        if columns is None:
            row = torch.arange(steps, device=features.device)
        else:
            key = torch.cat([observations.flatten(1), features[:, list(columns)].to(observations.dtype)], dim=1)
            _, row = torch.unique(key, dim=0, return_inverse=True)
            # Each distinct row taken from its first occurrence: the columns a model does not read may differ.
            where = torch.full((int(row.max()) + 1,), steps, device=row.device)
            where = where.scatter_reduce(0, row, torch.arange(steps, device=row.device), "amin")
            observations, features = observations[where], features[where]
        masks = (first.mask, second.mask)
        rows = tuple(torch.zeros(mask.shape, dtype=torch.long, device=row.device).index_put((mask,), part)
                     for mask, part in zip(masks, row.split([int(mask.sum()) for mask in masks])))
        observations = observations.contiguous(memory_format=torch.channels_last)
        return cls(features, observations, rows, masks, (first.discounts, second.discounts), steps)

    def planes(self, rows: torch.Tensor) -> torch.Tensor:
        """The observations of ``rows``, ``(n, C, H, W)``, channels-last: a copy of whole rows."""
        return self.observations.permute(0, 2, 3, 1).index_select(0, rows).permute(0, 3, 1, 2)

    def returns(self, model: "CNNRewardModel", index: torch.Tensor,
                together: bool) -> tuple[torch.Tensor, torch.Tensor]:
        """Both sides' discounted returns of the pairs at ``index`` (``CNNRewardModel.returns`` of their subsets).

        Args:
            together: one pass over the distinct rows of both sides (only for rows that are independent,
                :attr:`CNNRewardModel.rows_are_independent`); ``False``: a pass per side over every real step,
                in the order of ``returns(batch.subset(index))``, so that batch norm sees what it saw there.
        """
        masks = [mask[index] for mask in self.masks]
        rows = [row[index][mask] for row, mask in zip(self.rows, masks)]
        if together:
            needed, inverse = torch.unique(torch.cat(rows), return_inverse=True)
            rewards = model(self.features[needed], self.planes(needed))[inverse].split([len(r) for r in rows])
        else:
            rewards = [model(self.features[r], self.planes(r)) for r in rows]
        first, second = (_discounted_returns(*args) for args in zip(rewards, masks, self.discounts))
        return first, second


def _batch_loss(member: RewardModel, first: EpisodeBatch, second: EpisodeBatch, labels: torch.Tensor,
                tables: dict | None) -> Callable[[torch.Tensor], torch.Tensor]:
    """The Bradley–Terry loss of the pairs at an index, for one member's fit.

    Args:
        tables: the fit's :class:`StepTable` by their columns (filled here, shared by the members), for CNN
            members; ``None``: the straightforward path, two ``returns`` of the subsets.
    """
    if tables is None or not isinstance(member, CNNRewardModel):
        return lambda index: bradley_terry_loss(member.returns(first.subset(index)),
                                                member.returns(second.subset(index)), labels[index])
    # Batch norm's statistics are those of each pass: one pass over the distinct rows of both sides would
    # normalise by other means and variances (and update the running ones otherwise) than the two passes over
    # every real step of the straightforward path. Such members (cnn_report) keep those two passes, only read
    # from a table without deduplication: the same inputs in the same order, the same numbers.
    together = member.rows_are_independent
    columns = tuple(member.step_index) if together else None
    if columns not in tables:
        tables[columns] = StepTable.of(first, second, columns)
    table = tables[columns]
    return lambda index: bradley_terry_loss(*table.returns(member, index, together), labels[index])


def _discounted_returns(rewards: torch.Tensor, mask: torch.Tensor, discounts: torch.Tensor) -> torch.Tensor:
    """``Σ_t γ^t r̂_t`` per episode from the rewards of its real steps (``rewards`` in the order of ``mask``)."""
    per_step = torch.zeros(mask.shape, dtype=rewards.dtype, device=rewards.device).index_put((mask,), rewards)
    return (per_step * discounts).sum(-1)


def _plain_adam(optimizer: torch.optim.Optimizer) -> bool:
    """Adam as :meth:`RewardEnsemble._fit_linear` writes it out: one group, no weight decay, amsgrad or
    maximisation (``LinearRewardModel.make_optimizer``'s)."""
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


def preference_variance(probabilities: torch.Tensor) -> torch.Tensor:
    """The members' variance (ddof 0) of ``P_i(σ¹ ≻ σ²)`` per pair, from probabilities of shape ``(L, P)``."""
    return probabilities.var(0, unbiased=False)


def cosine(a: np.ndarray, b: np.ndarray) -> float:
    """Cosine similarity of two vectors."""
    return float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b) + 1e-12))
