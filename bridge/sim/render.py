"""Pictures of a bridge episode: a PNG of one moment, an animated GIF of the whole episode.

Drawn with matplotlib's object API (:class:`~matplotlib.figure.Figure` on an Agg canvas), so it never
touches pyplot's global state or needs a display, and it imports no torch. Sized for a phone: a wide
6.4 × 3.6 inch figure whose fonts and lines stay legible when shown about 390 px wide.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure
from matplotlib.patches import Polygon, Rectangle
from PIL import Image

from bridge.sim import lattice as L
from bridge.sim.physics import StabilityResult
from bridge.sim.simulator import UNSTABLE_RELEASE, BridgeSim

FIG_SIZE = (6.4, 3.6)  # inches: wide enough for a long bridge, readable on a phone
DEFAULT_DPI = 150
BANNER_HEIGHT = 0.13  # fraction of the figure reserved for the outcome banner
AXES_RECT = (0.01, 0.01, 0.98, 0.99 - BANNER_HEIGHT - 0.01)

SUPPORT_COLOUR, SUPPORT_EDGE = "#9e9e9e", "#424242"
GAP_COLOUR, GAP_INK = "#ffe0d6", "#b03a2e"
BLOCK_CMAP = "YlGnBu"
BLOCK_CMAP_RANGE = (0.2, 0.9)  # avoid the near-white start so every block stands out from the paper
ROBOT_COLOURS = ("#e65100", "#c2185b")  # orange, magenta: unlike any blue-green block colour
FORCE_COLOUR = "#111111"
BANNER_COLOURS = {"success": "#2e7d32", "failure": "#c62828", "building": "#455a64"}

MARGIN = 0.45  # world units of empty space around the content
GAP_LABEL_SPACE = 0.9  # world units below the supports for the gap dimension line and its label
MAX_ARROW = 1.0  # world length of the largest force arrow (a hexagon's side is 1)


@dataclasses.dataclass(frozen=True)
class _Moment:
    """The episode's state after ``actions`` actions."""

    actions: int
    offsets: list[tuple[int, int]]
    holding: tuple[int | None, int | None]
    final: bool  # the episode's last action has been shown


def render_structure(
    sim: BridgeSim,
    path: str | Path | None = None,
    *,
    upto: int | None = None,
    forces: StabilityResult | None = None,
    title: str | None = None,
    show_numbers: bool = True,
    show_outcome: bool = True,
    show_gap: bool = True,
    dpi: int = DEFAULT_DPI,
) -> np.ndarray:
    """Draw the structure of an episode after some of its actions.

    The view is cropped to the supports near the gap plus every block the episode ever places, so that
    pictures of the same episode at different ``upto`` line up (this is what makes GIF frames steady).

    Args:
        sim: the episode (finished or not).
        path: where to write a PNG; ``None`` writes nothing.
        upto: number of actions to show, ``0 .. len(sim.history)``; default all of them.
        forces: a solution of ``sim.check_stability(...)`` for the structure shown; draws one arrow per
            contact point for its total force ``n·normal + f·tangent`` on the block that owns the point.
        title: text put before the outcome in the banner.
        show_numbers: write each block's placement number (1..B) in its centre.
        show_outcome: say success or failure (and its colour) in the last frame's banner; ``False`` keeps
            the neutral banner, e.g. for a person labelling preferences who should judge the picture alone.
        show_gap: write the gap's size under its dimension line.
        dpi: resolution; the image is ``round(6.4·dpi) × round(3.6·dpi)`` pixels.

    Returns:
        The picture as an ``(H, W, 3)`` uint8 RGB array.

    Raises:
        ValueError: if ``upto`` is out of range or ``forces`` does not match the structure shown.
    """
    moment = _moment(sim, upto)
    fig = Figure(figsize=FIG_SIZE, dpi=dpi, facecolor="white")
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes(AXES_RECT)
    view = _episode_view(sim)
    ax.set_xlim(view[0], view[1])
    ax.set_ylim(view[2], view[3])
    ax.set_aspect("equal")
    ax.set_axis_off()
    unit = _points_per_unit(fig, view)  # font sizes follow the block size, so long bridges stay tidy

    _draw_gap(ax, sim, unit, show_gap)
    _draw_supports(ax, sim)
    _draw_blocks(ax, moment.offsets, max(1, len(sim.offsets)), unit, show_numbers)
    _draw_held(ax, moment, unit)
    if forces is not None:
        _draw_forces(ax, sim, moment, forces, unit)
    _draw_banner(fig, sim, moment, title, show_outcome)

    canvas.draw()
    image = np.asarray(canvas.buffer_rgba())[..., :3].copy()
    if path is not None:
        Image.fromarray(image).save(path)
    return image


def render_episode(
    sim: BridgeSim,
    path: str | Path,
    *,
    fps: float = 1.5,
    hold_last: float = 3.0,
    dpi: int = 100,
    show_outcome: bool = True,
    show_gap: bool = True,
) -> Path:
    """Write an animated GIF of an episode: the empty supports, then one frame per action.

    Args:
        sim: the episode (usually finished).
        path: the GIF to write.
        fps: frames per second of the action frames.
        hold_last: seconds the last frame stays before the animation loops.
        dpi: resolution of each frame (see :func:`render_structure`).
        show_outcome, show_gap: as in :func:`render_structure`.

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        ValueError: if ``fps`` or ``hold_last`` is not positive.
    """
    if fps <= 0 or hold_last <= 0:
        raise ValueError(f"fps and hold_last must be > 0, got fps={fps!r}, hold_last={hold_last!r}")
    path = Path(path)
    images = [render_structure(sim, upto=k, dpi=dpi, show_outcome=show_outcome, show_gap=show_gap)
              for k in range(len(sim.history) + 1)]
    # One palette drawn from all frames keeps colours from flickering between frames.
    palette = Image.fromarray(np.concatenate(images)).quantize(colors=255, method=Image.Quantize.MEDIANCUT)
    frames = [Image.fromarray(im).quantize(palette=palette, dither=Image.Dither.NONE) for im in images]
    durations = [round(1000 / fps)] * (len(frames) - 1) + [round(1000 * hold_last)]
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=durations, loop=0, disposal=1)
    return path


# ---------------------------------------------------------------------------------------------- state
def _moment(sim: BridgeSim, upto: int | None) -> _Moment:
    """Blocks and holders after ``upto`` actions, rebuilt from the episode's history."""
    n = len(sim.history)
    upto = n if upto is None else upto
    if not isinstance(upto, (int, np.integer)) or not 0 <= upto <= n:
        raise ValueError(f"upto must be an integer in 0..{n} (the episode's actions), got {upto!r}")
    # An action that fails before placing (unstable release, block cap) adds no block.
    placed = sum(step.centre is not None for step in sim.history[:upto])
    holding = sim.holding_history[upto - 1] if upto else (None, None)
    return _Moment(int(upto), list(sim.offsets[:placed]), tuple(holding), upto == n and sim.done)


def _episode_view(sim: BridgeSim) -> tuple[float, float, float, float]:
    """``(x0, x1, y0, y1)``: the gap, the support triangles beside it and all blocks, at the axes' aspect."""
    right = sim.right_support_x
    left_edge = right - sim.gap  # world x where the left support's top face ends
    points = [np.array([[left_edge - 1.0, 0.0], [right + 1.0, 0.0]])]
    points += [L.hexagon_vertices(a, b) for a, b in sim.offsets]
    points = np.concatenate(points)
    x0, y0 = points.min(axis=0) - MARGIN
    x1, y1 = points.max(axis=0) + MARGIN
    y0 = min(y0, -L.SQRT3 / 2 - GAP_LABEL_SPACE)
    y1 = max(y1, 2 * L.SQRT3 + MARGIN)  # room for a first block and its badge even before it exists
    # Grow the short side so that the crop fills the axes at equal aspect (never squash the geometry).
    aspect = (FIG_SIZE[0] * AXES_RECT[2]) / (FIG_SIZE[1] * AXES_RECT[3])
    width, height = x1 - x0, y1 - y0
    if width < aspect * height:
        x0 -= (aspect * height - width) / 2
        x1 += (aspect * height - width) / 2
    else:
        y1 += width / aspect - height  # extra room goes above: below the supports there is nothing
    return float(x0), float(x1), float(y0), float(y1)


def _points_per_unit(fig: Figure, view: tuple[float, float, float, float]) -> float:
    """Typographic points per world unit on this figure."""
    return fig.get_figwidth() * AXES_RECT[2] * 72.0 / (view[1] - view[0])


# ---------------------------------------------------------------------------------------------- drawing
def _draw_supports(ax, sim: BridgeSim) -> None:
    for cell in sim.left_support_cells + sim.right_support_cells:
        ax.add_patch(Polygon(L.triangle_vertices(*cell), closed=True, facecolor=SUPPORT_COLOUR,
                             edgecolor=SUPPORT_EDGE, linewidth=1.5, joinstyle="round", zorder=2))
    # A bold line on the top faces: the only surfaces a block can rest on.
    for cells in (sim.left_support_cells, sim.right_support_cells):
        xs = [x for x, _, _ in cells]
        ax.plot([min(xs), max(xs) + 1], [0, 0], color=SUPPORT_EDGE, linewidth=3.5, solid_capstyle="butt", zorder=3)


def _draw_gap(ax, sim: BridgeSim, unit: float, show_gap: bool) -> None:
    x1 = sim.right_support_x
    x0 = x1 - sim.gap
    depth = L.SQRT3 / 2
    ax.add_patch(Rectangle((x0, -depth), sim.gap, depth, facecolor=GAP_COLOUR, edgecolor="none", zorder=1))
    y = -depth - 0.2
    for x in (x0, x1):  # extension lines from the faces' ends down to the dimension line
        ax.plot([x, x], [0, y - 0.1], color=GAP_INK, linewidth=1.5, linestyle=(0, (2, 1.5)), zorder=1)
    ax.annotate("", xy=(x1, y), xytext=(x0, y), zorder=4,
                arrowprops=dict(arrowstyle="<|-|>,head_length=0.5,head_width=0.25", color=GAP_INK, lw=2.5,
                                shrinkA=0, shrinkB=0))
    if not show_gap:
        return
    ax.text((x0 + x1) / 2, y - 0.1, f"gap {sim.gap}", ha="center", va="top", color=GAP_INK,
            fontsize=min(15.0, 0.5 * unit), fontweight="bold", zorder=4)


def _draw_blocks(ax, offsets: list[tuple[int, int]], total: int, unit: float, show_numbers: bool) -> None:
    cmap = colormaps[BLOCK_CMAP]
    lo, hi = BLOCK_CMAP_RANGE
    for i, (a, b) in enumerate(offsets):
        # Colours are spread over the whole episode's blocks, so a block keeps its colour in every frame.
        colour = cmap(lo + (hi - lo) * (i / (total - 1) if total > 1 else 0.0))
        ax.add_patch(Polygon(L.hexagon_vertices(a, b), closed=True, facecolor=colour, edgecolor="white",
                             linewidth=2.0, joinstyle="round", zorder=5))
        if show_numbers:
            cx, cy = L.hexagon_centre(a, b)
            ax.text(cx, cy - 0.12, str(i + 1), ha="center", va="center", color=_ink_on(colour),
                    fontsize=min(22.0, 0.55 * unit), fontweight="bold", zorder=6)


def _draw_held(ax, moment: _Moment, unit: float) -> None:
    for robot, block in enumerate(moment.holding):
        if block is None:
            continue
        colour = ROBOT_COLOURS[robot]
        cx, cy = L.hexagon_centre(*moment.offsets[block])
        # The outline is inset so that it never covers a neighbour's edge: it clearly belongs to one block.
        inset = np.array([cx, cy]) + 0.86 * (L.hexagon_vertices(*moment.offsets[block]) - [cx, cy])
        ax.add_patch(Polygon(inset, closed=True, facecolor="none", edgecolor=colour,
                             linewidth=max(2.5, 0.09 * unit), joinstyle="round", zorder=7))
        ax.text(cx, cy + 0.5, f"R{robot}", ha="center", va="center", color="white", zorder=8,
                fontsize=min(14.0, 0.38 * unit), fontweight="bold",
                bbox=dict(boxstyle="round,pad=0.2", facecolor=colour, edgecolor="white", linewidth=1.0))


def _draw_forces(ax, sim: BridgeSim, moment: _Moment, forces: StabilityResult, unit: float) -> None:
    if forces.normal_forces is None or forces.friction_forces is None:
        _corner_note(ax, f"no forces: {forces.verdict}", BANNER_COLOURS["failure"], unit)
        return
    structure = sim.structure()
    shown = structure.owner < len(moment.offsets)  # contact points are stored in placement order
    if len(forces.normal_forces) != int(shown.sum()):
        raise ValueError(
            f"forces has {len(forces.normal_forces)} contact points but the structure shown has "
            f"{int(shown.sum())}; solve the stability of the same structure (same upto)"
        )
    total = (forces.normal_forces[:, None] * structure.normals[shown]
             + forces.friction_forces[:, None] * structure.tangents[shown])
    size = np.linalg.norm(total, axis=1)
    biggest = float(size.max(initial=0.0))
    if biggest <= 0:
        return
    keep = size > 0.05 * biggest  # an arrow this short would be a lone dot: clutter, not information
    points = structure.points[shown][keep]
    # Linear lengths (the honest picture), the largest force as long as MAX_ARROW.
    ax.quiver(points[:, 0], points[:, 1], total[keep, 0], total[keep, 1], angles="xy", scale_units="xy",
              scale=biggest / MAX_ARROW, color=FORCE_COLOUR, width=0.006, headwidth=3.5, headlength=4,
              headaxislength=3.5, minlength=0, zorder=9)
    _corner_note(ax, f"→ force, max {biggest:.1f}", FORCE_COLOUR, unit)


def _corner_note(ax, text: str, colour: str, unit: float) -> None:
    # Bottom left lies under the left support, where nothing else is drawn.
    ax.text(0.01, 0.02, text, transform=ax.transAxes, ha="left", va="bottom", color=colour,
            fontsize=min(13.0, 0.4 * unit), fontweight="bold", zorder=9)


def _draw_banner(fig: Figure, sim: BridgeSim, moment: _Moment, title: str | None, show_outcome: bool) -> None:
    blocks = len(moment.offsets)
    counts = f"{moment.actions} action{'s' * (moment.actions != 1)}, {blocks} block{'s' * (blocks != 1)}"
    if moment.final and not show_outcome:
        kind, text = "building", f"end · {counts}"
    elif moment.final and sim.success:
        kind, text = "success", f"SUCCESS · {counts}"
    elif moment.final and sim.failure:
        who = f" (R{(moment.actions - 1) % 2})" if sim.failure_reason == UNSTABLE_RELEASE else ""
        kind, text = "failure", f"FAILED: {sim.failure_reason}{who} · {counts}"
    elif moment.actions == 0:
        kind, text = "building", "start: no blocks yet"
    else:
        kind, text = "building", f"building… {counts}"
    if title:
        text = f"{title} · {text}"
    fig.patches.append(Rectangle((0, 1 - BANNER_HEIGHT), 1, BANNER_HEIGHT, transform=fig.transFigure,
                                 facecolor=BANNER_COLOURS[kind], edgecolor="none", zorder=0))
    # Shrink long banners to fit the width (bold sans glyphs are about 0.62 em wide on average).
    size = min(17.0, 0.95 * fig.get_figwidth() * 72.0 / (0.62 * max(len(text), 1)))
    fig.text(0.5, 1 - BANNER_HEIGHT / 2, text, ha="center", va="center", color="white", fontsize=size,
             fontweight="bold")


def _ink_on(colour) -> str:
    """Black or white, whichever reads better on ``colour`` (by relative luminance)."""
    r, g, b = to_rgb(colour)
    return "black" if 0.2126 * r + 0.7152 * g + 0.0722 * b > 0.45 else "white"
