"""Episode dynamics, features, regions and error paths of BridgeSim (docs/task-and-physics.md)."""

import dataclasses
import sys

import numpy as np
import pytest

from bridge.sim import BridgeSim, StabilityCache, TaskSettings, play_random_episode
from bridge.sim.distribution import draw_episode
from bridge.sim.simulator import BLOCK_CAP, BOXED_IN, UNSTABLE_RELEASE

SETTINGS_KEYS = {f.name for f in dataclasses.fields(TaskSettings)}


def make_sim(gap, **kw):
    """A simulator from keyword arguments, the task settings among them gathered into TaskSettings."""
    settings = TaskSettings(**{k: v for k, v in kw.items() if k in SETTINGS_KEYS})
    return BridgeSim(gap, settings, **{k: v for k, v in kw.items() if k not in SETTINGS_KEYS})


def play(gap, directions, **kw):
    sim = make_sim(gap, **kw)
    return sim, [sim.step(d) for d in directions]


def test_importing_the_simulator_does_not_import_torch():
    import subprocess

    code = "import sys, bridge.sim, bridge.sim.simulator, bridge.sim.physics; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_arch_at_gap_one_succeeds_with_its_features():
    sim, steps = play(1, [1, 2, 3])
    # First block: distance to the left support stays 1 (= g): closer 0; one face on the support.
    np.testing.assert_array_equal(steps[0].features, [1, 0, 0, 0, 1, 1])
    # Upper-left of it: its lower-left corner (12.5, √3/2) is again at distance 1 from (13, 0): closer 0.
    np.testing.assert_array_equal(steps[1].features, [1, 0, 0, 0, 1, 1])
    np.testing.assert_array_equal(steps[2].features, [1, 1, 1, 0, 2, 1])
    assert [s.done for s in steps] == [False, False, True]
    assert sim.success and not sim.failure and steps[2].success
    assert sim.regions() == [1, 1, 0]
    assert not sim.valid_directions().any()


def test_closer_plus_one_when_nearer_minus_one_when_farther():
    sim, steps = play(3, [1, 1])
    assert steps[0].features[1] == 1  # corner (13.5, √3/2) to (11, 0) is nearer than 3
    assert sim.min_dist == pytest.approx(np.hypot(2.5, np.sqrt(3) / 2))
    assert steps[1].features[1] == -1  # straight up moves away


def test_robots_alternate_and_hold_the_blocks_they_placed():
    sim = BridgeSim(gap=5)
    assert sim.robot_to_act == 0 and sim.holding == [None, None]
    sim.step(1)
    assert sim.holding == [0, None] and sim.robot_to_act == 1
    sim.step(2)
    assert sim.holding == [0, 1]
    sim.step(2)
    assert sim.holding == [2, 1]


def test_opposing_is_zero_when_each_axis_has_exactly_one_contact_face():
    # The 4th block nests below the 3rd, against the 1st (lower right), 2nd (upper right), 3rd (above).
    sim, steps = play(6, [1, 1, 2, 4])
    np.testing.assert_array_equal(steps[-1].features, [1, 1, 0, 0, 3, 0])


def test_unstable_release_fails_without_placing():
    sim, steps = play(4, [1, 2, 0, 1])
    last = steps[-1]
    np.testing.assert_array_equal(last.features, [1, 0, 0, 1, 0, 0])
    assert last.failure and last.done and last.centre is None and last.reason == UNSTABLE_RELEASE
    assert sim.num_blocks == 3  # nothing was rolled back, nothing placed


def test_boxed_in_placement_fails_with_its_features():
    sim, steps = play(2, [1, 2, 2, 3, 5])
    last = steps[-1]
    np.testing.assert_array_equal(last.features, [1, 1, 0, 1, 4, 1])
    assert last.reason == BOXED_IN and last.centre is not None and sim.num_blocks == 5


def test_block_cap_fails_the_action_that_would_place_the_last_block():
    sim, steps = play(5, [1, 1], max_blocks=3)
    result = sim.step(1)
    np.testing.assert_array_equal(result.features, [1, 0, 0, 1, 0, 0])
    assert result.reason == BLOCK_CAP and sim.num_blocks == 2


def test_episode_has_at_most_fifteen_actions():
    rng = np.random.default_rng(0)
    cache = StabilityCache()
    longest = max(len(play_random_episode(BridgeSim(gap=7, cache=cache), rng)) for _ in range(300))
    assert longest <= 15


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"gap": 0}, r"gap must be an integer in 1\.\.13 for grid_size=15"),
        ({"gap": 14}, r"gap must be an integer in 1\.\.13"),
        ({"gap": 2.5}, r"gap must be an integer"),
        ({"gap": 3, "grid_size": 4, "gaps": [1]}, r"gap must be an integer in 1\.\.2 for grid_size=4"),
        ({"gap": 1, "grid_size": 4}, r"sim.gaps must be a non-empty list of integers in 1\.\.2 for grid_size=4"),
        ({"gap": 1, "gaps": []}, r"sim.gaps must be a non-empty list"),
        ({"gap": 1, "grid_size": 2, "gaps": [1]}, r"grid_size must be an integer ≥ 3"),
        ({"gap": 1, "friction": -0.1}, r"friction must be a finite number ≥ 0"),
        ({"gap": 1, "friction": float("nan")}, r"friction must be a finite number ≥ 0"),
        ({"gap": 1, "max_blocks": 1}, r"max_blocks must be an integer ≥ 2"),
        ({"gap": 1, "gap_position": "left"}, r"gap_position must be one of right, random; got 'left'"),
        ({"gap": 1, "gap_position": "random"}, r"leaves the task open"),
        ({"gap": 1, "backend": "scipy"}, r"sim.backend must be one of clarabel, cvxpy; got 'scipy'"),
    ],
)
def test_bad_construction_arguments_say_what_is_allowed(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_sim(**kwargs)


def test_bad_actions_say_what_is_allowed():
    sim = BridgeSim(gap=1)
    with pytest.raises(ValueError, match=r"direction must be an integer in 0\.\.5, got 6"):
        sim.step(6)
    with pytest.raises(ValueError, match=r"direction must be an integer in 0\.\.5, got -1"):
        sim.step(-1)
    with pytest.raises(ValueError, match=r"direction 0 \(upper-right\) is masked; valid directions: \[1\]"):
        sim.step(0)
    assert sim.num_actions == 0  # a refused action is not a transition
    for d in (1, 2, 3):
        sim.step(d)
    with pytest.raises(ValueError, match="the episode has ended"):
        sim.step(1)


def test_mask_forbids_overlap_and_leaving_the_grid():
    sim = BridgeSim(gap=3)
    sim.step(1)
    # From the first block: everything to its right or below leaves the grid.
    assert sim.valid_directions().tolist() == [False, True, True, False, False, False]
    sim.step(2)
    assert not sim.valid_directions()[5]  # back onto block 0: overlap


def test_random_gap_position_moves_both_supports_and_keeps_the_gap():
    rng = np.random.default_rng(3)
    positions = set()
    for _ in range(30):
        sim = draw_episode(4, TaskSettings(gap_position="random"), rng)
        positions.add(sim.right_support_x)
        assert sim.right_support_x - (sim.left_support_cells[-1][0] + 1) == 4
        sim.step(1)
        assert sim.centres()[0][0] == pytest.approx(sim.right_support_x + 0.5)
    assert len(positions) > 3


def random_play_statistics(gap, episodes, seed):
    rng = np.random.default_rng(seed)
    cache = StabilityCache()
    successes, actions, reasons = 0, 0, []
    for _ in range(episodes):
        sim = BridgeSim(gap=gap, cache=cache)
        actions += len(play_random_episode(sim, rng))
        successes += sim.success
        reasons.append(sim.failure_reason)
    return successes / episodes, actions / episodes, reasons


@pytest.mark.parametrize("gap", [1, 2])
def test_random_play_succeeds_about_a_quarter_of_the_time_on_small_gaps(gap):
    rate, mean_actions, reasons = random_play_statistics(gap, 1000, seed=gap)
    assert 0.19 <= rate <= 0.31
    assert 4.5 <= mean_actions <= 5.5
    failures = [r for r in reasons if r is not None]
    assert failures.count(UNSTABLE_RELEASE) / len(failures) > 0.95


@pytest.mark.parametrize("gap", [6, 7])
def test_random_play_almost_never_succeeds_on_wide_gaps(gap):
    rate, mean_actions, _ = random_play_statistics(gap, 1000, seed=gap)
    assert rate < 0.01
    assert 5.0 <= mean_actions <= 5.8


def test_replay_rebuilds_an_episode_from_its_gap_and_directions():
    from bridge.sim import replay

    rng = np.random.default_rng(5)
    sim = BridgeSim(gap=4)
    play_random_episode(sim, rng)
    again = replay(4, sim.directions)
    assert again.offsets == sim.offsets and again.success == sim.success and again.failure_reason == sim.failure_reason
    for a, b in zip(again.history, sim.history):
        np.testing.assert_array_equal(a.features, b.features)


def test_an_episode_at_a_random_gap_position_replays_at_the_same_position():
    from bridge.sim.episode import Episode

    rng = np.random.default_rng(11)
    sim = draw_episode(3, TaskSettings(gap_position="random"), rng)
    play_random_episode(sim, rng)
    again = Episode.from_dict(Episode.from_sim(sim).to_dict()).replay()
    assert again.right_support_x == sim.right_support_x and again.offsets == sim.offsets
    with pytest.raises(ValueError, match=r"right_support_x must be in 4\.\.14"):
        BridgeSim(gap=3, right_support_x=2)
