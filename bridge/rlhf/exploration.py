"""RUNE's exploration bonus: the reward ensemble's disagreement added to the reward the policy is trained on.

RUNE (Liang, Shu, Abbeel and Lee, *Reward Uncertainty for Exploration in Preference-based Reinforcement
Learning*, ICLR 2022) trains the policy on ``r̂_mean(s, a) + β_t · r̂_std(s, a)``: the members' mean reward plus
their standard deviation, an intrinsic reward for the transitions the preferences have not pinned down yet, with
``β_t = β_0 · (1 − ρ)^t`` decaying with the policy's transitions ``t``. Only the policy sees the bonus: the
preference fit, the query strategies and the judge use the ensemble's mean (:class:`RewardEnsemble`) as before.
"""

from __future__ import annotations

from typing import Callable

import torch
from torch import nn

from bridge.devices import module_device
from bridge.rlhf.reward_models import RewardEnsemble


def exploration_beta(bonus: float, decay: float, frames: int) -> float:
    """``β_t = β_0 · (1 − ρ)^t``: the bonus ``bonus`` (β_0) after ``frames`` policy transitions at ``decay``
    (ρ)."""
    return bonus * (1.0 - decay) ** frames


def check_ensemble(bonus: float, size: int, shown: str | None = None) -> None:
    """Refuse a bonus (``rlhf.exploration_bonus`` > 0) on fewer than two reward models, whose disagreement is nil.

    Args:
        bonus: β_0. size: the number of reward models. shown: ``reward_model.ensemble_size`` as it was set
            (``null`` when the query strategy chose ``size``); ``size`` if not given.

    Raises:
        ValueError: naming ``reward_model.ensemble_size`` and ``rlhf.exploration_bonus``.
    """
    if bonus > 0 and size < 2:
        given = size if shown is None else f"{shown} ({size} reward model{'s' if size != 1 else ''})"
        raise ValueError(f"reward_model.ensemble_size={given}: allowed: ≥ 2 with rlhf.exploration_bonus={bonus:g} "
                         f"(the bonus is the members' disagreement), or rlhf.exploration_bonus=0")


class ExplorationReward(nn.Module):
    """``r̂_mean + β · r̂_std`` over the members of ``ensemble`` (the standard deviation with ddof 0, as
    :func:`~bridge.rlhf.reward_models.preference_variance`): a reward with the ensemble's call signature and the
    attributes the environment and the relabelling read (``needs_observations``, ``device``).

    Args:
        ensemble: the reward models (moved with this module: it is a submodule).
        beta: β, a number or a function of no argument that returns the current one (the loop's decaying
            :func:`exploration_beta`, read at every call).
    """

    def __init__(self, ensemble: RewardEnsemble, beta: float | Callable[[], float]):
        super().__init__()
        self.ensemble = ensemble
        self._beta = beta

    @property
    def beta(self) -> float:
        """The β of the next call."""
        return float(self._beta()) if callable(self._beta) else float(self._beta)

    @property
    def needs_observations(self) -> bool:
        return self.ensemble.needs_observations

    @property
    def device(self) -> torch.device:
        return module_device(self)

    def forward(self, features: torch.Tensor, next_observation: torch.Tensor | None = None) -> torch.Tensor:
        """The members' mean reward plus β times their standard deviation, per transition."""
        rewards = self.ensemble.member_rewards(features, next_observation)
        return rewards.mean(0) + self.beta * rewards.std(0, unbiased=False)

    def extra_repr(self) -> str:
        return f"beta={self.beta:.4g}"
