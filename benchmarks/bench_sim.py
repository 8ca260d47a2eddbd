"""Benchmark of the simulator under random valid play over gaps 1–7, on one core.

Prints, in one run, placements per second and mean stability-check time for the fast path (Clarabel
called directly), the same with the verdict cache, and the plain cvxpy path, with ratios.

    python benchmarks/bench_sim.py [--episodes 2100] [--cvxpy-episodes 280] [--seed 0]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from bridge.sim import BridgeSim, StabilityCache, TaskSettings, play_random_episode

GOAL_PLACEMENTS_PER_S = 1500


def run_path(episodes: int, seed: int, backend: str, cache: bool) -> dict:
    """Play ``episodes`` random episodes cycling over gaps 1–7; time placements and solves."""
    rng = np.random.default_rng(seed)
    shared = StabilityCache() if cache else None
    settings = TaskSettings(backend=backend)
    placements = solves = 0
    solve_seconds = 0.0
    start = time.perf_counter()
    for i in range(episodes):
        sim = BridgeSim(1 + i % 7, settings, cache=shared)
        play_random_episode(sim, rng)
        placements += sim.num_blocks
        solves += sim.stats["solves"]
        solve_seconds += sim.stats["solve_seconds"]
    seconds = time.perf_counter() - start
    return {
        "placements": placements, "seconds": seconds, "rate": placements / seconds,
        "solves": solves, "solve_ms": 1e3 * solve_seconds / max(solves, 1),
        "hit_rate": shared.hits / max(shared.hits + shared.misses, 1) if shared else None,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=2100, help="episodes for the fast paths")
    parser.add_argument("--cvxpy-episodes", type=int, default=280, help="episodes for the cvxpy path")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core, as the goal says
    paths = [
        ("fast (clarabel direct)", run_path(args.episodes, args.seed, "clarabel", cache=False)),
        ("fast + verdict cache", run_path(args.episodes, args.seed, "clarabel", cache=True)),
        ("cvxpy (CLARABEL)", run_path(args.cvxpy_episodes, args.seed, "cvxpy", cache=False)),
    ]
    cvxpy = paths[-1][1]
    print(f"Random valid play over gaps 1-7, one core, seed {args.seed}")
    print(f"{'path':<24} {'placements':>10} {'placements/s':>12} {'solves':>7} {'ms/solve':>9} "
          f"{'vs cvxpy':>9} {'cache hits':>10}")
    for name, r in paths:
        hits = "-" if r["hit_rate"] is None else f"{100 * r['hit_rate']:.0f} %"
        print(f"{name:<24} {r['placements']:>10} {r['rate']:>12.0f} {r['solves']:>7} {r['solve_ms']:>9.3f} "
              f"{r['rate'] / cvxpy['rate']:>8.1f}x {hits:>10}")
    fast = paths[0][1]
    print(f"\nfast path without cache: {fast['rate']:.0f} placements/s "
          f"(goal >= {GOAL_PLACEMENTS_PER_S}: {'met' if fast['rate'] >= GOAL_PLACEMENTS_PER_S else 'NOT met'}); "
          f"stability check {cvxpy['solve_ms'] / fast['solve_ms']:.1f}x faster than cvxpy")


if __name__ == "__main__":
    main()
