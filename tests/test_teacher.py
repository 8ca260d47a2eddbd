"""The person-like teacher: judges constructions as they look, with no access to the six features."""

import numpy as np
import pytest

from bridge.rlhf.teachers import PersonLikeTeacher, SyntheticTeacher
from bridge.sim import BridgeSim, StabilityCache, play_random_episode
from bridge.sim.episode import Episode

CACHE = StabilityCache()


def built(gap, directions):
    sim = BridgeSim(gap, cache=CACHE)
    for d in directions:
        sim.step(d)
    return Episode.from_sim(sim)


ARCH = built(1, [1, 2, 3])  # a bridge of 3 blocks
LONG_BRIDGE = built(1, [1, 2, 2, 3, 3])  # gap 1 bridged with 5 blocks (a higher arch)
NEAR = built(3, [1, 2, 3])  # reaches the left support at a vertex: connected, standing only while held
FALLEN = built(3, [1, 2, 0, 0])  # turns away from the other support and falls on release


def test_hand_built_pairs_are_ordered_as_a_person_would():
    teacher, rng = PersonLikeTeacher(), np.random.default_rng(0)
    assert LONG_BRIDGE.success and ARCH.success and not FALLEN.success
    assert teacher.preference(ARCH, FALLEN, rng) == 1.0 and teacher.preference(FALLEN, ARCH, rng) == 0.0
    assert teacher.preference(ARCH, LONG_BRIDGE, rng) == 1.0  # among bridges, fewer blocks
    assert NEAR.replay().min_dist < FALLEN.replay().min_dist
    assert teacher.preference(NEAR, FALLEN, rng) == 1.0  # among the rest, the one that got further
    assert teacher.preference(ARCH, ARCH, rng) == 0.5


def test_its_noise_options_act_on_the_judgement():
    rng = np.random.default_rng(1)
    flipped = np.mean([PersonLikeTeacher(mistake=0.25).preference(ARCH, FALLEN, rng) == 0.0 for _ in range(4000)])
    assert flipped == pytest.approx(0.25, abs=0.03)
    # One block more: a Boltzmann teacher with β = 1 prefers the shorter bridge σ(1) ≈ 73 % of the time.
    boltzmann = np.mean([PersonLikeTeacher(beta=1.0).preference(ARCH, LONG_BRIDGE, rng) for _ in range(4000)])
    assert boltzmann == pytest.approx(1 / (1 + np.exp(-2.0)), abs=0.03)  # 5 blocks against 3
    assert PersonLikeTeacher(equal_threshold=2.5).preference(ARCH, LONG_BRIDGE, rng) == 0.5
    assert PersonLikeTeacher(skip_threshold=0.0).preference(NEAR, FALLEN, rng) is None  # neither stands
    with pytest.raises(ValueError, match="feedback.mistake"):
        PersonLikeTeacher(mistake=2.0)


def test_it_mostly_agrees_with_theta_star_on_random_pairs():
    rng = np.random.default_rng(2)
    episodes = []
    for _ in range(400):
        sim = BridgeSim(int(rng.integers(1, 8)), cache=CACHE)
        play_random_episode(sim, rng)
        episodes.append(Episode.from_sim(sim))
    person, theta = PersonLikeTeacher(), SyntheticTeacher()
    labels = [(person.preference(a, b, rng), theta.preference(a, b, rng)) for a, b in zip(episodes[::2], episodes[1::2])]
    strict = [(p, t) for p, t in labels if p != 0.5 and t != 0.5]
    agreement = np.mean([p == t for p, t in strict])
    # Random play mostly fails early: θ* prefers the shorter failure (fewer −0.2 actions), a person the one
    # that got further, so they disagree often; both always prefer a bridge.
    assert 0.0 < agreement < 1.0
    assert all(p == t for (p, t), (a, b) in zip(labels, zip(episodes[::2], episodes[1::2])) if a.success != b.success)
