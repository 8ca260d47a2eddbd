"""The bridge task (docs/task-and-physics.md): lattice, hexagons, contact-force stability and features.

Pure numpy (plus cvxpy/Clarabel for the stability problem); importing it does not import torch.
"""

from bridge.sim.construction import NUM_DIRECTIONS
from bridge.sim.features import FEATURE_NAMES, NUM_FEATURES, THETA_STAR, Feature, feature_vector
from bridge.sim.physics import STABLE, TROUBLE, UNSTABLE, SolverTroubleError, StabilityResult, Structure
from bridge.sim.settings import ALL_GAPS, GAP_POSITIONS, TaskSettings
from bridge.sim.simulator import BridgeSim, StepResult, play_random_episode, replay
from bridge.sim.stability_cache import StabilityCache
from bridge.sim.stability_solvers import solve_clarabel, solve_cvxpy, solve_highs, solve_stability

__all__ = [
    "BridgeSim", "TaskSettings", "StabilityCache", "StepResult", "play_random_episode", "replay",
    "Feature", "FEATURE_NAMES", "NUM_FEATURES", "THETA_STAR", "feature_vector", "NUM_DIRECTIONS", "ALL_GAPS",
    "GAP_POSITIONS", "Structure", "StabilityResult", "SolverTroubleError", "solve_stability", "solve_clarabel",
    "solve_cvxpy", "solve_highs", "STABLE", "UNSTABLE", "TROUBLE",
]
