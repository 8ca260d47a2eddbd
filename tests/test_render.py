"""Pictures of episodes: PNG snapshots and the animated GIF (bridge.sim.render)."""

import numpy as np
import pytest
from PIL import Image

from bridge.sim import BridgeSim
from bridge.sim.render import ROBOT_COLOURS, render_episode, render_structure

DPI = 50  # small pictures keep the tests fast; the layout does not depend on the resolution
SIZE = (round(6.4 * DPI), round(3.6 * DPI))  # (width, height)


@pytest.fixture(scope="module")
def arch():
    """The three-block arch over gap 1 (docs/task-and-physics.md#regression-values): a success in three actions."""
    sim = BridgeSim(gap=1)
    for d in (1, 2, 3):
        sim.step(d)
    assert sim.success
    return sim


@pytest.fixture(scope="module")
def failed():
    """A random episode over gap 5 that fails."""
    sim, rng = BridgeSim(gap=5), np.random.default_rng(0)
    while not sim.done:
        sim.step(int(rng.choice(np.flatnonzero(sim.valid_directions()))))
    assert sim.failure
    return sim


def _distinct_colours(image: np.ndarray) -> int:
    return len(np.unique(image.reshape(-1, 3), axis=0))


@pytest.mark.parametrize("episode", ["arch", "failed"])
def test_png_is_written_at_the_expected_size_and_matches_the_returned_array(episode, request, tmp_path):
    sim = request.getfixturevalue(episode)
    path = tmp_path / "structure.png"
    image = render_structure(sim, path, dpi=DPI)
    assert image.dtype == np.uint8 and image.shape == (SIZE[1], SIZE[0], 3)
    with Image.open(path) as png:
        png.verify()
    with Image.open(path) as png:
        assert png.size == SIZE
        np.testing.assert_array_equal(np.asarray(png.convert("RGB")), image)


def test_picture_is_not_blank(arch):
    image = render_structure(arch, dpi=DPI)
    assert _distinct_colours(image) > 20  # supports, gap, three block colours, robots, banner, text


def test_outcome_banner_shows_success_in_green_and_failure_in_red(arch, failed):
    top = slice(0, 3)  # the banner's first rows: no text there
    green = render_structure(arch, dpi=DPI)[top].reshape(-1, 3).mean(axis=0)
    red = render_structure(failed, dpi=DPI)[top].reshape(-1, 3).mean(axis=0)
    assert green[1] > green[0] and green[1] > green[2]
    assert red[0] > red[1] and red[0] > red[2]


def test_upto_reconstructs_the_episode_step_by_step(arch):
    frames = [render_structure(arch, upto=k, dpi=DPI) for k in range(len(arch.history) + 1)]
    assert all(f.shape == frames[0].shape for f in frames)  # one crop for the whole episode
    for before, after in zip(frames, frames[1:]):
        assert not np.array_equal(before, after)
    np.testing.assert_array_equal(frames[-1], render_structure(arch, dpi=DPI))


def _pixels_of(image: np.ndarray, hex_colour: str) -> np.ndarray:
    """``(row, col)`` of the pixels within a small distance of ``hex_colour``."""
    rgb = np.array([int(hex_colour[i : i + 2], 16) for i in (1, 3, 5)])
    return np.argwhere(np.abs(image.astype(int) - rgb).sum(axis=-1) < 40)


def test_held_blocks_are_marked_in_the_robots_colours(arch):
    # On success both robots let go: no robot colour in the last frame.
    last = render_structure(arch, dpi=DPI)
    assert all(len(_pixels_of(last, colour)) == 0 for colour in ROBOT_COLOURS)
    # At gap 3 the same arch only touches at a vertex and stays held: (0, None), (0, 1), (2, 1),
    # robot 0 moves from block 1 to block 3.
    held = BridgeSim(gap=3)
    for d in (1, 2, 3):
        held.step(d)
    frames = {k: render_structure(held, upto=k, dpi=DPI) for k in (1, 2, 3)}
    assert len(_pixels_of(frames[1], ROBOT_COLOURS[0])) > 20
    assert len(_pixels_of(frames[1], ROBOT_COLOURS[1])) == 0
    assert len(_pixels_of(frames[2], ROBOT_COLOURS[1])) > 20
    assert not np.array_equal(frames[2], frames[3])
    x_before = _pixels_of(frames[2], ROBOT_COLOURS[0])[:, 1].mean()
    x_after = _pixels_of(frames[3], ROBOT_COLOURS[0])[:, 1].mean()
    assert x_after < x_before - 0.1 * SIZE[0]  # block 3 lies well left of block 1


def test_failed_release_places_no_block_and_drops_the_releasing_robot(failed):
    assert failed.failure_reason == "unstable release" and failed.history[-1].centre is None
    last, before = (render_structure(failed, upto=k, dpi=DPI) for k in (len(failed.history), len(failed.history) - 1))
    assert not np.array_equal(last, before)


def test_forces_draw_extra_arrows(arch):
    forces = arch.check_stability((None, None))
    plain = render_structure(arch, dpi=DPI)
    with_forces = render_structure(arch, forces=forces, dpi=DPI)
    assert with_forces.shape == plain.shape
    assert not np.array_equal(plain, with_forces)


def test_forces_for_another_structure_are_refused(arch):
    with pytest.raises(ValueError, match="contact points"):
        render_structure(arch, upto=1, forces=arch.check_stability((None, None)), dpi=DPI)


@pytest.mark.parametrize("upto", [-1, 4, 1.5])
def test_upto_out_of_range_is_refused(arch, upto):
    with pytest.raises(ValueError, match="upto"):
        render_structure(arch, upto=upto, dpi=DPI)


@pytest.mark.parametrize("episode", ["arch", "failed"])
def test_gif_has_one_frame_per_action_plus_the_empty_start(episode, request, tmp_path):
    sim = request.getfixturevalue(episode)
    path = render_episode(sim, tmp_path / "episode.gif", fps=2, hold_last=2.5, dpi=DPI)
    with Image.open(path) as gif:
        assert gif.format == "GIF" and gif.size == SIZE
        assert gif.n_frames == len(sim.history) + 1
        durations = []
        for k in range(gif.n_frames):
            gif.seek(k)
            durations.append(gif.info["duration"])
    assert durations[0] == 500 and durations[-1] == 2500  # the last frame is held longer
