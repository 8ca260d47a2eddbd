"""One episode of the bridge task: robots release, place and hold; the rules that end it (docs/task-and-physics.md).

:class:`BridgeSim` plays the episode on a :class:`~bridge.sim.construction.Construction` (the supports, the
hexagons, their contacts, regions and distance): the robots' turns and holding, the stability checks of a
release and of the finished bridge, the action mask, success and the three failures.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from typing import Sequence

import numpy as np

from bridge.sim import lattice as L
from bridge.sim.construction import NUM_DIRECTIONS, Construction
from bridge.sim.features import Feature, failed_action_features, placement_features
from bridge.sim.physics import SolverTroubleError, StabilityResult, TROUBLE
from bridge.sim.settings import TaskSettings
from bridge.sim.stability_cache import StabilityCache
from bridge.sim.stability_solvers import solve_highs, solve_stability

log = logging.getLogger(__name__)

# Failure reasons, for statistics ("99 % of failures are unstable releases").
UNSTABLE_RELEASE, BOXED_IN, BLOCK_CAP = "unstable release", "boxed in", "block cap"


@dataclasses.dataclass(frozen=True)
class StepResult:
    """What one action did.

    Attributes:
        features: ``φ = (action, closer, success, failure, sides, opposing)`` of the transition.
        success: the supports are connected by a structure that stands without robots.
        failure: the action ended the episode without success.
        done: ``success or failure``.
        centre: world ``(x, y)`` of the placed hexagon, ``None`` if none was placed.
        reason: why the episode failed (``"unstable release"``, ``"boxed in"``, ``"block cap"``) or ``None``.
    """

    features: np.ndarray
    success: bool
    failure: bool
    done: bool
    centre: tuple[float, float] | None
    reason: str | None = None


class BridgeSim(Construction):
    """One episode of two robots building a bridge of hexagons across a gap.

    Robots alternate, robot 0 first. Each action releases the acting robot's block, places a new hexagon
    against the last placed one in direction ``d`` (centre at √3, angle 30° + 60°·d) and holds it.

    Args:
        gap: horizontal distance between the supports' top faces, in edges (1..grid_size−2).
        settings: the task (grid, μ, block cap, gap position, solver path); the report's by default.
        cache: a :class:`StabilityCache` shared by many episodes, or ``None`` to solve every check.
        right_support_x: put the right support at ▼(right_support_x, 0) (gap+1..grid_size−1) instead of
            choosing by ``settings.gap_position``; replays of random-position episodes use it.
        friction: μ of this episode's blocks instead of ``settings.friction`` (drawn tasks, replays).

    Raises:
        ValueError: for a gap or support position that does not fit, or a task the settings leave open (a random
            position, a friction range) without its layout and μ: an episode is given its task
            (:func:`bridge.sim.distribution.draw_episode` draws one).
    """

    def __init__(
        self,
        gap: int,
        settings: TaskSettings | None = None,
        cache: StabilityCache | None = None,
        right_support_x: int | None = None,
        friction: float | None = None,
    ):
        settings = TaskSettings() if settings is None else settings
        if not isinstance(settings, TaskSettings):
            raise ValueError(f"settings must be a TaskSettings, got {type(settings).__name__}")
        self.gap = settings.check_gap(gap)
        if right_support_x is not None and not self.gap + 1 <= right_support_x <= settings.grid_size - 1:
            raise ValueError(
                f"right_support_x must be in {self.gap + 1}..{settings.grid_size - 1} for gap={gap}, got {right_support_x}")
        open_layout = right_support_x is None and settings.gap_position == "random"
        if open_layout or (friction is None and settings.friction_range is not None):
            raise ValueError(f"gap_position={settings.gap_position!r} with friction_range={settings.friction_range} "
                             f"leaves the task open: give right_support_x and friction, or draw the episode with "
                             f"bridge.sim.distribution.draw_episode(gap, settings, rng)")
        friction = settings.friction if friction is None else friction
        if isinstance(friction, bool) or not isinstance(friction, (int, float)) or not math.isfinite(friction) \
                or friction < 0:
            raise ValueError(f"friction must be a finite number ≥ 0, got {friction!r}")
        self.settings, self.cache = settings, cache
        # The right support is ▼(p, 0): p as asked, or the last column.
        super().__init__(settings.grid_size, self.gap, settings.grid_size - 1 if right_support_x is None
                         else int(right_support_x), settings.max_blocks, float(friction))
        self.holding: list[int | None] = [None, None]
        self.num_actions = 0
        self.done = self.success = self.failure = False
        self.failure_reason: str | None = None
        self.directions: list[int] = []  # the action of every step, so that an episode can be replayed
        self.history: list[StepResult] = []
        self.holding_history: list[tuple[int | None, int | None]] = []  # holding after each action
        self.stats = {"solves": 0, "solve_seconds": 0.0, "trouble": 0}
        # Everything but the blocks and the holding that a stability problem is built from.
        self._verdict_prefix = (*settings.stability_key(), self.friction, self.right_support_x, self.gap)
        self._mask = self._compute_mask()

    # ------------------------------------------------------------------ queries
    @property
    def robot_to_act(self) -> int:
        """The robot whose move the next action is (they alternate, robot 0 first)."""
        return self.num_actions % 2

    def valid_directions(self) -> np.ndarray:
        """Six bools: direction ``d`` places a hexagon inside the grid, overlapping nothing."""
        return self._mask.copy()

    def check_stability(self, holding: Sequence[int | None] | None = None) -> StabilityResult:
        """Solve the stability problem for any holding configuration (default: the current one).

        Solver trouble is counted in ``stats["trouble"]``, logged, and decided again by HiGHS.

        Raises:
            SolverTroubleError: if HiGHS cannot decide either.
        """
        holding = tuple(self.holding if holding is None else holding)
        key = None
        if self.cache is not None:
            key = self.verdict_key(holding)
            cached = self.cache.get(key)
            if cached is not None:
                return cached
        start = time.perf_counter()
        structure = self.structure()
        result = solve_stability(structure, holding, backend=self.settings.backend, solver=self.settings.solver)
        if result.verdict == TROUBLE:
            self.stats["trouble"] += 1
            log.warning(
                "stability solver trouble (%s, status %s) on %d blocks, holding %s; asking HiGHS",
                result.solver, result.solver_status, structure.num_blocks, holding,
            )
            result = solve_highs(structure, holding)
            if result.verdict == TROUBLE:
                raise SolverTroubleError(
                    f"no solver could decide stability of blocks {self.offsets} held by {holding}: "
                    f"{result.solver_status}"
                )
        self.stats["solves"] += 1
        self.stats["solve_seconds"] += time.perf_counter() - start
        if key is not None:
            self.cache.put(key, result)
        return result

    def verdict_key(self, holding: Sequence[int | None]) -> tuple:
        """What the stability problem of the current blocks held by ``holding`` is built from (a cache key)."""
        return (*self._verdict_prefix, tuple(self.offsets), tuple(holding))

    # ------------------------------------------------------------------ dynamics
    def step(self, d: int) -> StepResult:
        """The acting robot releases its block, places a hexagon in direction ``d`` and holds it.

        Raises:
            ValueError: if the episode has ended, ``d`` is not in 0..5, or ``d`` is masked.
        """
        if self.done:
            raise ValueError("the episode has ended (success or failure); start a new BridgeSim")
        if not isinstance(d, (int, np.integer)) or not 0 <= d < NUM_DIRECTIONS:
            raise ValueError(f"direction must be an integer in 0..5, got {d!r}")
        if not self._mask[d]:
            valid = [int(i) for i in np.flatnonzero(self._mask)]
            raise ValueError(f"direction {d} ({L.DIRECTION_NAMES[d]}) is masked; valid directions: {valid}")
        robot = self.robot_to_act
        self.num_actions += 1
        self.directions.append(int(d))
        if self.num_blocks + 1 >= self.max_blocks:
            return self._fail(BLOCK_CAP)
        # 1. Release: the other robot still holds its block.
        released, self.holding[robot] = self.holding[robot], None
        if released is not None and not self.check_stability().stable:
            return self._fail(UNSTABLE_RELEASE)
        # 2. Place and hold (a block pinned at its centroid is in equilibrium if step 1 was).
        features = placement_features(*self._place(d))
        self.holding[robot] = self.num_blocks - 1
        # 3. Connected: does it stand with no robot at all?
        if self.connected and self.check_stability((None, None)).stable:
            features[Feature.SUCCESS] = 1.0
            self.holding = [None, None]  # it stands on its own: both robots let go
            return self._end(features, success=True)
        self._mask = self._compute_mask()
        if not self._mask.any():
            features[Feature.FAILURE] = 1.0
            return self._end(features, success=False, reason=BOXED_IN)
        return self._record(StepResult(features, False, False, False, tuple(self._centres[self.num_blocks - 1])))

    def _compute_mask(self) -> np.ndarray:
        if self.done:
            return np.zeros(NUM_DIRECTIONS, dtype=bool)
        return self._free_directions()

    def _fail(self, reason: str) -> StepResult:
        return self._end(failed_action_features(), success=False, reason=reason, placed=False)

    def _end(self, features: np.ndarray, success: bool, reason: str | None = None, placed: bool = True) -> StepResult:
        self.done, self.success, self.failure, self.failure_reason = True, success, not success, reason
        self._mask = np.zeros(NUM_DIRECTIONS, dtype=bool)
        centre = tuple(self._centres[self.num_blocks - 1]) if placed else None
        return self._record(StepResult(features, success, not success, True, centre, reason))

    def _record(self, result: StepResult) -> StepResult:
        self.history.append(result)
        self.holding_history.append(tuple(self.holding))
        return result

    # ------------------------------------------------------------------ copies
    def copy(self) -> "BridgeSim":
        """An independent copy of the episode so far, for searches that branch at every state.

        Arrays, lists and dicts are copied one level deep, which is enough: the simulator replaces the
        elements it keeps in them (offsets, history records, region corners) and never changes one in
        place. The settings and the verdict cache are shared on purpose, so that every branch reuses the
        same verdicts; ``copy.deepcopy`` would copy the cache too and cost several times more.
        """
        state = dict(self.__dict__)
        for name, value in state.items():
            if isinstance(value, (np.ndarray, list, dict)):
                state[name] = value.copy()
        new = object.__new__(type(self))
        new.__dict__.update(state)
        return new


def replay(gap: int, directions: Sequence[int], settings: TaskSettings | None = None,
           right_support_x: int | None = None, friction: float | None = None) -> BridgeSim:
    """Rebuild an episode from its task (gap, layout, μ) and actions (the simulator is deterministic).

    Raises:
        ValueError: if a direction is masked or the episode ends before the last direction.
    """
    settings = TaskSettings() if settings is None else settings
    right_support_x = settings.grid_size - 1 if right_support_x is None else right_support_x
    sim = BridgeSim(gap, settings, right_support_x=right_support_x,
                    friction=settings.friction if friction is None else friction)
    for d in directions:
        sim.step(d)
    return sim


def play_random_episode(sim: BridgeSim, rng: np.random.Generator) -> list[StepResult]:
    """Play ``sim`` to its end, choosing uniformly among the valid directions; return the steps."""
    steps = []
    while not sim.done:
        steps.append(sim.step(int(rng.choice(np.flatnonzero(sim.valid_directions())))))
    return steps
