"""The bridge task (``shared/spec/task.md``): lattice, hexagons, contact-force stability and features.

Pure numpy (plus cvxpy/Clarabel for the stability problem); importing it does not import torch.
"""

from bridge.sim.physics import (
    STABLE,
    TROUBLE,
    UNSTABLE,
    SolverTroubleError,
    StabilityResult,
    Structure,
    solve_clarabel,
    solve_cvxpy,
    solve_highs,
    solve_stability,
)
from bridge.sim.simulator import (
    FEATURE_NAMES,
    NUM_DIRECTIONS,
    NUM_FEATURES,
    THETA_STAR,
    BridgeSim,
    StabilityCache,
    StepResult,
    play_random_episode,
    replay,
)

__all__ = [
    "BridgeSim", "StabilityCache", "StepResult", "play_random_episode", "replay", "FEATURE_NAMES", "NUM_FEATURES", "THETA_STAR", "NUM_DIRECTIONS",
    "Structure", "StabilityResult", "SolverTroubleError", "solve_stability", "solve_clarabel", "solve_cvxpy",
    "solve_highs", "STABLE", "UNSTABLE", "TROUBLE",
]
