"""The six features of a transition, the linear rewards' basis, and the handcrafted reward θ*.

``φ = (action, closer, success, failure, sides, opposing)`` (docs/task-and-physics.md#features). Index a feature
vector by name, ``phi[Feature.SUCCESS]``, never by a bare number.
"""

from __future__ import annotations

import enum

import numpy as np


class Feature(enum.IntEnum):
    """Position of each feature in ``φ``."""

    ACTION = 0  # 1 for every action
    CLOSER = 1  # +1 / 0 / −1: the new block brought the two regions closer / as close / further apart
    SUCCESS = 2  # the supports are connected by a structure that stands without robots
    FAILURE = 3  # the action ended the episode without success
    SIDES = 4  # contact faces the new block made
    OPPOSING = 5  # 1 − Π_o XOR(faces of orientation o, faces of o + 3): 1 on nearly every placement


FEATURE_NAMES = tuple(f.name.lower() for f in Feature)
NUM_FEATURES = len(Feature)
# Vallat et al.'s handcrafted reward r = θ*·φ: the synthetic teacher's truth (the report's Table 1).
THETA_STAR = (-0.2, 0.4, 5.0, -2.0, 0.05, 0.0)
_ACTION, _CLOSER, _SIDES, _OPPOSING = (int(f) for f in (Feature.ACTION, Feature.CLOSER, Feature.SIDES, Feature.OPPOSING))


def feature_vector(**values: float) -> np.ndarray:
    """``φ`` with the named features set and the others 0, e.g. ``feature_vector(action=1, failure=1)``.

    Raises:
        ValueError: for a name that is not a feature.
    """
    phi = np.zeros(NUM_FEATURES)
    for name, value in values.items():
        if name not in FEATURE_NAMES:
            raise ValueError(f"unknown feature {name!r}; features: {', '.join(FEATURE_NAMES)}")
        phi[Feature[name.upper()]] = value
    return phi


def placement_features(closer: float, faces_per_orientation: np.ndarray) -> np.ndarray:
    """``φ`` of an action that placed a block (success and failure are set by the caller, if they happen).

    Args:
        closer: +1, 0 or −1 (the placement's change of the regions' distance).
        faces_per_orientation: the new block's contact faces per side orientation ``o = 0..5``.
    """
    touching = np.asarray(faces_per_orientation) > 0
    # Orientations o and o + 3 face each other; "opposing" as the original code computed it, kept so that
    # learned coefficients compare with the report's Table 3.
    opposing = 1.0 - float(np.prod(touching[:3] ^ touching[3:]))
    phi = np.zeros(NUM_FEATURES)  # filled by plain int indices: this runs at every placement
    phi[_ACTION], phi[_CLOSER], phi[_SIDES], phi[_OPPOSING] = 1.0, closer, float(np.sum(faces_per_orientation)), opposing
    return phi


def failed_action_features() -> np.ndarray:
    """``φ`` of an action that ended the episode before placing its block."""
    return feature_vector(action=1.0, failure=1.0)
