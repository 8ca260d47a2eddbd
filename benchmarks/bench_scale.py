"""Benchmark of how cost grows with the task: stability checks against blocks, SAC updates against grid size,
forward RL's transitions to solve against gap.

    python benchmarks/bench_scale.py                          # all three parts, default settings (tens of minutes)
    python benchmarks/bench_scale.py --parts stability sac    # the two quick parts only (about a minute)
    python benchmarks/bench_scale.py --forward 15:1-7 25:4,8,12 --budget 30000 --threads 1   # docs/results/scaling.md

Prints a table per part and draws each as a PNG in ``--out`` (``docs/results/scaling/`` by default). A grid of size N
gets ``max_blocks = N`` (15 is the task's default), so that a larger grid also allows larger structures.
``docs/results/scaling.md`` explains the figures. What it measures is :mod:`bridge.benchmarks.scaling`, and how it
shows it :mod:`bridge.benchmarks.scaling_report`.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Sequence

import torch

from bridge.benchmarks.scaling import (PARTS, parse_forward, scaled_task, time_sac, time_stability,
                                       transitions_to_solve)
from bridge.benchmarks.scaling_report import (forward_table, plot_forward, plot_sac, plot_stability, sac_table,
                                              stability_table)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0].replace("\n", " "))
    parser.add_argument("--parts", nargs="+", choices=PARTS, default=list(PARTS), help="which parts to run")
    parser.add_argument("--grids", nargs="+", type=int, default=[15, 25, 35], help="grids of parts 1 and 2")
    parser.add_argument("--walks", type=int, default=30, help="random walks per grid (part 1)")
    parser.add_argument("--nodes", type=int, default=300, help="simulator steps per walk (part 1)")
    parser.add_argument("--updates", type=int, default=30, help="timed SAC updates per grid (part 2)")
    parser.add_argument("--forward", nargs="+", default=["15:1-7", "25:2,4,6,8,10,12"], metavar="GRID:GAPS[@BUDGET]",
                        help="trainings of part 3, one per gap, e.g. 15:1-7 25:4,8,12@10000")
    parser.add_argument("--budget", type=int, default=50_000,
                        help="transition budget of each training whose spec names none (part 3)")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0], help="seeds of each training (part 3)")
    parser.add_argument("--eval-every", type=int, default=1000, help="transitions between greedy probes (part 3)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads")
    parser.add_argument("--seed", type=int, default=0, help="seed of parts 1 and 2")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs" / "results" / "scaling",
                        help="folder of the PNGs")
    args = parser.parse_args(argv)
    tasks = parse_forward(args.forward, args.budget) if "forward" in args.parts else []
    for grid in args.grids:
        scaled_task(grid)  # a bad grid fails before anything runs
    torch.set_num_threads(args.threads)
    if "stability" in args.parts:
        rows = time_stability(args.grids, args.walks, args.nodes, args.seed)
        print(stability_table(rows) + "\n", flush=True)
        plot_stability(rows, args.out / "stability.png")
    if "sac" in args.parts:
        rows = time_sac(args.grids, args.updates, seed=args.seed)
        print(sac_table(rows) + "\n", flush=True)
        plot_sac(rows, args.out / "sac.png")
    if tasks:
        rows = transitions_to_solve(tasks, args.seeds, args.eval_every, args.threads)
        print(forward_table(rows), flush=True)
        plot_forward(rows, args.out / "forward.png")


if __name__ == "__main__":
    main()
