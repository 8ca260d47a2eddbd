"""Certify a tier of the benchmark suite with the exact search, once per machine (or once for everyone: ship=true).

    python launch/certify.py +suite=wide              # every layout, every held-out and training task of the tier
    python launch/certify.py +suite=friction ship=true

For each gap: the layouts that some construction bridges at the tier's lowest μ (episodes are drawn only on
those), how many of them training draws and how many are held out; then for every task the tier's held-out and
training protocols play (``final_eval.heldout``, ``final_eval.layouts``), the fewest blocks and the best
undiscounted return under θ*. Prints a table per gap and per gap group (what each group's held-out success
rests on) and writes it, with every task's answer, into the Hydra run folder (``certify.txt``,
``tasks.json``). Answers are kept in this machine's cache (:mod:`bridge.sim.certificates`), so training and
evaluation read them instead of searching; ``ship=true`` copies them into the package's files.
"""

from __future__ import annotations

import concurrent.futures
import json
import multiprocessing
import os
import time
from pathlib import Path

import hydra
import numpy as np
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from bridge.checks import (SUITE_FOLDER, ConfigError, building, check_before_work, check_values,
                           refusing_bad_settings)
from bridge.configs import task_settings  # first: registers the schemas that conf/ checks against
from bridge.sim.certificates import (LAYOUTS, SOLUTIONS, layouts_key, search_layouts, search_task, solution_key,
                                     task_solution)
from bridge.sim.distribution import HELDOUT, TRAIN, task_distribution

CERTIFIED_PROTOCOLS = ("heldout", "layouts")  # the protocols whose tasks are the same in every run (and the report
# protocol's, on a task that has one layout a gap and one μ: the report's tier)


@hydra.main(version_base="1.3", config_path="../conf", config_name="certify")
@refusing_bad_settings
def main(cfg: DictConfig) -> None:
    """Certify the tier's layouts and tasks; print, write and (with ship) ship the answers."""
    if OmegaConf.select(cfg, "suite.name") is None:
        tiers = "|".join(sorted(p.stem for p in SUITE_FOLDER.glob("*.yaml")))
        raise ConfigError("+suite", None, "", message=f"+suite is missing: name the tier to certify, +suite={tiers}")
    check_values(cfg)  # the cheap checks first; the protocols' check below draws on the layouts certified here
    with building("sim", None):
        settings = task_settings(cfg.sim)
    start = time.perf_counter()
    workers = cfg.workers or os.cpu_count() or 1
    layout_jobs = {layouts_key(settings.grid_size, settings.lowest_friction, settings.max_blocks, g):
                   (settings.grid_size, settings.lowest_friction, settings.max_blocks, g)
                   for g in settings.gaps if settings.gap_position == "random"}
    search_all(search_layouts, layout_jobs, LAYOUTS, workers, "layouts", "gap", cfg.progress)
    distribution = task_distribution(settings)
    check_before_work(cfg, "certify")
    protocols = _protocols(cfg)
    out = Path(HydraConfig.get().runtime.output_dir)
    played = {name: set(protocol.tasks(distribution, np.random.default_rng(0))[""])
              for name, protocol in protocols.items()}
    tasks = sorted(set().union(*played.values()), key=lambda t: (t.gap, t.right_support_x, t.friction))
    heldout = played.get("heldout", set())
    search_all(search_task, {solution_key(settings, t.gap, t.right_support_x, t.friction):
                             (settings, t.gap, t.right_support_x, t.friction) for t in tasks},
               SOLUTIONS, workers, "tasks", "task", cfg.progress)
    answers = {t: task_solution(settings, t.gap, t.right_support_x, t.friction) for t in tasks}
    seconds = time.perf_counter() - start
    text = format_certificate(cfg, settings, distribution, answers, heldout, seconds)
    print(f"\n{text}")
    (out / "certify.txt").write_text(text + "\n")
    (out / "tasks.json").write_text(json.dumps(
        [{"gap": t.gap, "right_support_x": t.right_support_x, "friction": t.friction,
          "part": HELDOUT if t in heldout else TRAIN, **a} for t, a in answers.items()], indent=1) + "\n")
    if cfg.ship:
        shipped = LAYOUTS.ship(layouts_key(settings.grid_size, settings.lowest_friction, settings.max_blocks, g)
                               for g in settings.gaps)
        shipped_tasks = SOLUTIONS.ship(solution_key(settings, t.gap, t.right_support_x, t.friction) for t in answers)
        print(f"shipped: {shipped} gaps' layouts into {LAYOUTS.shipped}, {shipped_tasks} tasks into {SOLUTIONS.shipped}")
    print(f"Table and every task's answer in {out}")


def search_all(function, jobs: dict, store, workers: int, desc: str, unit: str, progress: bool) -> None:
    """``function(*args)`` for every ``key → args`` of ``jobs`` that ``store`` does not hold yet, in ``workers``
    processes, each answer kept in ``store`` (every 50, and at the end: an interrupted run loses little)."""
    todo = {key: args for key, args in jobs.items() if store.get(key) is None}
    if not todo:
        return
    found = {}
    with tqdm(total=len(todo), desc=desc, unit=unit, disable=not progress) as bar:
        if workers == 1 or len(todo) == 1:
            for key, args in todo.items():
                found[key] = function(*args)
                bar.update()
        else:
            context = multiprocessing.get_context("spawn")  # the children import the search only, not torch
            with concurrent.futures.ProcessPoolExecutor(min(workers, len(todo)), mp_context=context) as pool:
                futures = {pool.submit(function, *args): key for key, args in todo.items()}
                for future in concurrent.futures.as_completed(futures):
                    found[futures[future]] = future.result()
                    bar.update()
                    if len(found) % 50 == 0:
                        store.put_many(found)
        store.put_many(found)


def _protocols(cfg: DictConfig) -> dict:
    """The tier's protocols whose tasks do not depend on the run (held-out μ at band centres)."""
    from hydra.utils import instantiate

    fixed = cfg.sim.gap_position == "right" and cfg.sim.get("friction_range") is None
    chosen = {name: instantiate(spec) for name, spec in (cfg.get("final_eval") or {}).items()
              if spec is not None and (name in CERTIFIED_PROTOCOLS or (name == "report" and fixed))}
    heldout = chosen.get("heldout")
    if heldout is not None and heldout.heldout_mu != "centres" and OmegaConf.select(cfg, "sim.friction_range"):
        raise ConfigError("final_eval.heldout.heldout_mu", heldout.heldout_mu,
                          "allowed: centres (drawn μ differ from run to run, so they cannot be certified once)")
    return chosen


def format_certificate(cfg, settings, distribution, answers, heldout, seconds) -> str:
    """Per gap: layouts drawn (those the search bridges; the report's one) of all, training / held-out layouts,
    held-out tasks, fewest blocks; per gap group: the held-out tasks its success rests on."""
    mu = f"μ {settings.friction}" if settings.friction_range is None else \
        f"μ drawn from [{settings.friction_range[0]}, {settings.friction_range[1]}]"
    lines = [f"Tier {cfg.suite.name}: grid {settings.grid_size}, {mu}, at most {settings.max_blocks - 1} blocks",
             f"{'gap':>3}  {'layouts':>10}  {'training':>8}  {'held out':>8}  {'held-out tasks':>14}"
             f"  {'fewest blocks (held out)':>24}"]
    for gap in settings.gaps:
        every = len(range(gap + 1, settings.grid_size))
        bridgeable = len(distribution.all_layouts(gap))
        held = [a for t, a in answers.items() if t.gap == gap and t in heldout]
        fewest = [a["fewest_blocks"] for a in held if a["fewest_blocks"] is not None]
        span = "-" if not fewest else f"{min(fewest)}–{max(fewest)}" if min(fewest) != max(fewest) else f"{fewest[0]}"
        unbridged = sum(a["fewest_blocks"] is None for a in held)
        lines.append(f"{gap:>3}  {bridgeable:>4} of {every:>3}  {len(distribution.layouts(gap, TRAIN)):>8}"
                     f"  {len(distribution.layouts(gap, HELDOUT)):>8}  {len(held):>14}  {span:>24}"
                     + (f"  ({unbridged} held-out tasks without a bridge)" if unbridged else ""))
    lines.append("Held-out tasks a gap group's success rests on (goal: ≥ 30 where the family has that many):")
    for group in cfg.suite.gap_groups:
        played = [g for g in group if g in settings.gaps]
        if played:
            count = sum(1 for t in heldout if t.gap in played)
            name = f"gaps {group[0]}–{group[-1]}" if len(group) > 1 else f"gap {group[0]}"
            only = f" (only gap{'s' if len(played) > 1 else ''} {', '.join(map(str, played))} asked for)"
            lines.append(f"  {name}: {count}" + ("" if played == list(group) else only))
    lines.append(f"{len(answers)} tasks certified ({len(heldout)} held out) in {seconds:.1f} s")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
