"""The real transitions of a reward fit's comparisons as one table of distinct rows, and the Bradley–Terry loss
of a member's mini-batch read from it (:class:`bridge.rlhf.reward_training.RewardTrainer`'s CNN members)."""

from __future__ import annotations

import dataclasses
from typing import Callable, Sequence

import torch

from bridge.rlhf.preferences import EpisodeBatch, bradley_terry_loss
from bridge.rlhf.reward_models import CNNRewardModel, RewardModel, discounted_returns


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
            layout would be gathered and then copied to it at every step).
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
        first, second = (discounted_returns(*args) for args in zip(rewards, masks, self.discounts))
        return first, second


def batch_loss(member: RewardModel, first: EpisodeBatch, second: EpisodeBatch, labels: torch.Tensor,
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
