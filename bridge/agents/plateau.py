"""When a training stops on its plateau (``train.patience``, ``final_train.patience``), and what that rule would
have done to finished runs.

The rule (:func:`plateau`): after each probe, the best mean greedy success over gaps so far and the transition
count it came at; the training stops once no probe has beaten it for ``patience`` transitions. A run logs every
probe as ``probe/success_mean`` at its transition count, so :func:`replay` can run the same rule over a finished
run's history: where a patience would have stopped it, how many transitions that saves, and whether a later
probe beat the one it would have stopped at (what the stop would have cost). ``launch/plateaus.py`` prints it for
the runs of an MLflow store.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence


def check_patience(key: str, patience) -> None:
    """Refuse a patience that is not a positive whole number of transitions or ``None``, naming ``key``.

    Raises:
        ValueError: naming the key and what is allowed.
    """
    if patience is not None and (isinstance(patience, bool) or not isinstance(patience, int) or patience <= 0):
        raise ValueError(f"{key}={patience!r}: allowed are a positive whole number of transitions, or null (never)")


def plateau(best: float, best_frames: int, frames: int, mean: float,
            patience: int | None) -> tuple[float, int, bool]:
    """The plateau rule of :attr:`bridge.agents.training.TrainConfig.patience`, after a probe of mean success ``mean`` at ``frames``.

    Returns:
        the best mean so far and the transition count it came at (a probe above ``best`` replaces it), and
        whether no probe has beaten it for ``patience`` transitions (never with ``None``).
    """
    if mean > best:
        best, best_frames = mean, frames
    return best, best_frames, patience is not None and frames - best_frames >= patience


@dataclasses.dataclass(frozen=True)
class PlateauReplay:
    """One run's probes replayed under one patience.

    Attributes:
        probes: how many probes the run made. trained: transitions from the training's start to its last probe.
        stopped_at: transitions from the start to the probe the patience would have stopped at (``None``: none).
        probe_at_stop: that probe's mean success. last_probe: the run's last probe's.
        best_after_stop: the best probe after the stop (``None`` without a stop or a probe after it): above
            ``probe_at_stop``, the stop would have cut an improvement.
    """

    probes: int
    trained: int
    stopped_at: int | None
    probe_at_stop: float | None
    last_probe: float
    best_after_stop: float | None

    @property
    def saved(self) -> int:
        """Transitions the stop would have saved (up to the last probe)."""
        return 0 if self.stopped_at is None else self.trained - self.stopped_at

    @property
    def cut_an_improvement(self) -> bool:
        return self.best_after_stop is not None and self.best_after_stop > self.probe_at_stop


def replay(probes: Sequence[tuple[int, float]], start: int, patience: int, solved_at: float | None = 0.95,
           per_gap_min: Sequence[float] | None = None) -> PlateauReplay:
    """Replay ``probes`` (``(transitions, mean success)``, in order; transitions counted as the run logged them)
    of a training that began at ``start`` transitions under ``patience``.

    A probe whose lowest per-gap success (``per_gap_min``, one a probe) reached ``solved_at`` stops the training
    as solved, which the patience never overrides.

    Raises:
        ValueError: without probes, or with a ``per_gap_min`` of another length.
    """
    if not probes:
        raise ValueError("no probes to replay")
    if per_gap_min is not None and len(per_gap_min) != len(probes):
        raise ValueError(f"{len(per_gap_min)} per-gap minima for {len(probes)} probes")
    best, best_frames, stop = -1.0, 0, None
    for i, (step, mean) in enumerate(probes):
        best, best_frames, stuck = plateau(best, best_frames, step - start, mean, patience)
        solved = per_gap_min is not None and solved_at is not None and per_gap_min[i] >= solved_at
        if stuck and not solved:
            stop = i
            break
        if solved:
            break
    after = [mean for _, mean in probes[stop + 1:]] if stop is not None else []
    return PlateauReplay(
        probes=len(probes), trained=probes[-1][0] - start,
        stopped_at=None if stop is None else probes[stop][0] - start,
        probe_at_stop=None if stop is None else probes[stop][1], last_probe=probes[-1][1],
        best_after_stop=max(after) if after else None)
