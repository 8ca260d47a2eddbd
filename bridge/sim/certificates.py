"""What the exact search has proved about tasks, kept between processes: shipped with the package, then this machine's.

Two kinds of answer are kept, each as one JSON object keyed by the settings the answer depends on:

- the layouts of a gap that some construction bridges (``solvable_layouts.json``,
  :func:`bridge.sim.distribution.candidate_layouts`);
- the fewest blocks and the best return under θ* of one task (gap, layout, μ) (``task_solutions.json``,
  :func:`task_solution`): the planner baseline beside a protocol's figures, and what ``launch/certify.py``
  proves of every held-out task of a suite tier.

A key is looked up in the file shipped beside this module first, then in this machine's cache
(``$BRIDGE_CACHE_DIR`` or the user's cache folder); an answer computed here is added to the machine's file
(whole or not at all, with several processes writing). ``launch/certify.py ship=true`` copies a tier's answers
into the shipped files.
"""

from __future__ import annotations

import functools
import json
import os
from pathlib import Path
from typing import Any, Callable, Mapping

HERE = Path(__file__).parent
LAYOUTS_FILE, SOLUTIONS_FILE = "solvable_layouts.json", "task_solutions.json"


def cache_folder() -> Path:
    """This machine's folder of certified answers: ``$BRIDGE_CACHE_DIR``, or ``bridge-rlhf`` in the user's cache."""
    if os.environ.get("BRIDGE_CACHE_DIR"):
        return Path(os.environ["BRIDGE_CACHE_DIR"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "bridge-rlhf"


class Certificates:
    """One kind of answer: ``name`` (a JSON file) shipped in ``shipped_folder`` and cached in :func:`cache_folder`."""

    def __init__(self, name: str, shipped_folder: Path = HERE):
        self.name = name
        self.shipped = shipped_folder / name

    @property
    def machine(self) -> Path:
        return cache_folder() / self.name

    def get(self, key: str) -> Any | None:
        """The answer for ``key``, shipped or cached; ``None`` if neither holds it."""
        for source in (self.shipped, self.machine):
            known = _read(source)
            if key in known:
                return known[key]
        return None

    def answer(self, key: str, compute: Callable[[], Any]) -> Any:
        """The answer for ``key``, computed (and kept on this machine) when no file holds it."""
        known = self.get(key)
        if known is not None:
            return known
        value = compute()
        self.put(key, value)
        return value

    def put(self, key: str, value: Any) -> None:
        """Keep ``value`` in this machine's file (best effort: a read-only home only costs the search again)."""
        self.put_many({key: value})

    def put_many(self, entries: Mapping[str, Any]) -> None:
        """Keep every answer of ``entries`` in this machine's file, in one write."""
        try:
            _merge(self.machine, entries)
        except OSError:
            pass

    def ship(self, keys) -> int:
        """Copy the machine's answers for ``keys`` into the shipped file; how many were copied."""
        machine = _read(self.machine)
        found = {k: machine[k] for k in keys if k in machine}
        if found:
            _merge(self.shipped, found)
        return len(found)


LAYOUTS = Certificates(LAYOUTS_FILE)
SOLUTIONS = Certificates(SOLUTIONS_FILE)


def layouts_key(grid_size: int, friction: float, max_blocks: int, gap: int) -> str:
    """The key of a gap's bridgeable layouts (the verdict depends on these settings only)."""
    return f"grid {grid_size}, friction {friction!r}, max_blocks {max_blocks}, gap {gap}"


def solution_key(settings, gap: int, right_support_x: int, friction: float) -> str:
    """The key of one task's fewest blocks and θ* optimum (undiscounted)."""
    return (f"grid {settings.grid_size}, max_blocks {settings.max_blocks}, gap {gap}, layout {right_support_x}, "
            f"friction {float(friction)!r}")


def task_solution(settings, gap: int, right_support_x: int, friction: float) -> Mapping[str, Any]:
    """The exact search's answer for one task (:func:`search_task`), shipped, cached, or searched now and kept.

    Raises:
        RuntimeError: if the search cannot decide the task within its node budget (nothing is kept).
    """
    return SOLUTIONS.answer(solution_key(settings, gap, right_support_x, friction),
                            lambda: search_task(settings, gap, right_support_x, friction))


def search_task(settings, gap: int, right_support_x: int, friction: float) -> dict[str, Any]:
    """The search's answer for one task, searched now: ``{"status", "fewest_blocks", "optimum", "construction"}``
    (``fewest_blocks`` ``None`` where no construction bridges; ``optimum`` the best undiscounted return under θ*).

    Raises:
        RuntimeError: if the search cannot decide the task within its node budget.
    """
    from bridge.sim.layout_solution import UNDECIDED
    from bridge.sim.search import solve_layout  # the search imports the simulator: only when needed

    solution = solve_layout(gap, settings, right_support_x, friction=friction)
    if solution.status == UNDECIDED:
        raise RuntimeError(f"gap {gap} at x = {right_support_x}, μ = {friction} is undecided within the "
                           f"search's node budget: it cannot be certified")
    return {"status": solution.status, "fewest_blocks": solution.fewest_blocks,
            "optimum": None if solution.optimum is None else float(solution.optimum),
            "construction": list(solution.construction)}


def search_layouts(grid_size: int, friction: float, max_blocks: int, gap: int) -> list[int]:
    """The layouts of ``gap`` that some construction bridges, searched now (:mod:`bridge.sim.solvable_layouts`)."""
    from bridge.sim.settings import TaskSettings
    from bridge.sim.solvable_layouts import solvable_layouts  # the search imports the simulator: only when needed

    task = TaskSettings(grid_size=grid_size, friction=friction, max_blocks=max_blocks, gaps=(gap,))
    return list(solvable_layouts(task)[gap])


def _read(path: Path) -> dict:
    """The file's answers (``{}`` if it is missing or unreadable), parsed once per version of the file."""
    try:
        stamp = path.stat()
    except OSError:
        return {}
    return _parsed(str(path), stamp.st_mtime_ns, stamp.st_size)


@functools.lru_cache(maxsize=16)
def _parsed(path: str, mtime_ns: int, size: int) -> dict:
    try:
        known = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {}
    return known if isinstance(known, dict) else {}


def _merge(path: Path, entries: Mapping[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    known = {**_read(path), **entries}  # a copy: the parsed answers are shared
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(known, indent=1, sort_keys=True) + "\n")
    tmp.replace(path)
