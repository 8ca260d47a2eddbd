"""Redraw the pictures of docs/task-and-physics.md with the project's own renderer.

    .venv/bin/python docs/img/make_pictures.py        # from the repository root

Each picture is one of the task's regression structures, drawn with the contact forces of its stability
problem (bridge.sim.render.render_structure(..., forces=...)). The script checks the regression values
before drawing, so a picture never shows numbers the simulator no longer produces.
"""

from __future__ import annotations

from pathlib import Path

from bridge.sim import BridgeSim
from bridge.sim.render import render_structure

HERE = Path(__file__).resolve().parent

DPI = 90  # 576 × 324 pixels: sharp enough in a browser, small in the repository
ARCH_OPTIMUM = 30.0194708774847


def built(gap: int, directions: list[int]) -> BridgeSim:
    """A simulator after playing ``directions`` at ``gap`` (right support in the last column)."""
    sim = BridgeSim(gap=gap)
    for d in directions:
        sim.step(d)
    return sim


def one_hexagon() -> None:
    """One hexagon on the right support: two contact points at x = 14.1 and 14.9, normal force 3 each."""
    sim = built(3, [1])
    forces = sim.check_stability((None, None))  # robot 0 holds it; the forces are those it needs without
    assert forces.stable and abs(forces.objective - 6.0) < 1e-6, forces
    assert [round(float(x), 6) for x in sim.structure().points[:, 0]] == [14.1, 14.9]
    assert all(abs(float(n) - 3.0) < 1e-5 for n in forces.normal_forces), forces.normal_forces
    render_structure(sim, HERE / "one_hexagon_forces.png", forces=forces, dpi=DPI,
                     title="one hexagon, no robot: n = 3 + 3")


def arch_gap1() -> None:
    """The three-block arch d = 1, 2, 3 at gap 1: a success, standing with no robot (optimum 30.0194…)."""
    sim = built(1, [1, 2, 3])
    forces = sim.check_stability((None, None))
    assert sim.success and forces.stable and abs(forces.objective - ARCH_OPTIMUM) < 1e-6, forces
    render_structure(sim, HERE / "arch_gap1_forces.png", forces=forces, dpi=DPI,
                     title="arch d = 1, 2, 3, no robot")


def vertex_touch_gap3() -> None:
    """The same three blocks at gap 3 reach the left support only at a vertex: connected, not stable alone."""
    sim = built(3, [1, 2, 3])
    alone = sim.check_stability((None, None))
    held = sim.check_stability()  # robot 0 holds block 3, robot 1 holds block 2
    assert sim.connected and not sim.done and alone.verdict == "unstable" and held.stable
    render_structure(sim, HERE / "vertex_touch_gap3.png", forces=held, dpi=DPI,
                     title="gap 3: vertex touch, held by R0 and R1")


if __name__ == "__main__":
    one_hexagon()
    arch_gap1()
    vertex_touch_gap3()
    for path in sorted(HERE.glob("*.png")):
        print(f"{path.relative_to(HERE.parents[1])}: {path.stat().st_size // 1024} KB")
