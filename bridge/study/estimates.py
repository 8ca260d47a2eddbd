"""Means and standard errors over seeds.

The standard error is the sample standard deviation over seeds divided by √n (``scipy.stats.sem`` with
``ddof=1``); it is undefined (NaN) for a single seed, and so is the mean for none.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Iterable

import numpy as np
from scipy import stats


@dataclasses.dataclass(frozen=True)
class Estimate:
    """Mean and standard error of the mean over ``n`` seeds (``se`` is NaN for fewer than two)."""

    mean: float
    se: float
    n: int

    def __str__(self) -> str:
        if self.n == 0:
            return "–"
        return f"{self.mean:.2f} ± {self.se:.2f}" if self.n > 1 else f"{self.mean:.2f} ± –"


def mean_and_se(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean, standard error and count along the first axis (one row per seed), ignoring NaN.

    Only the columns with enough values are computed, so that a column of one value (or none) gets NaN
    without numpy's and scipy's warnings about empty or too small samples.
    """
    y = np.asarray(samples, dtype=float)
    n = np.isfinite(y).sum(axis=0)
    mean, se = np.full(n.shape, math.nan), np.full(n.shape, math.nan)
    mean[n > 0] = np.nanmean(y[:, n > 0], axis=0)
    se[n > 1] = stats.sem(y[:, n > 1], axis=0, ddof=1, nan_policy="omit")
    return mean, se, n


def estimate(values: Iterable[float]) -> Estimate:
    """Mean ± standard error of ``values``."""
    mean, se, n = mean_and_se(np.asarray(list(values), dtype=float).reshape(-1, 1))
    return Estimate(float(mean[0]), float(se[0]), int(n[0]))
