"""Random play on the bridge task: success rate, mean actions and speed per gap, and pictures.

    python launch/simulate.py                       # 1000 episodes on each gap 1..7
    python launch/simulate.py episodes=200 sim.gaps=[1,5] sim.friction=0.5
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path

import hydra
import numpy as np
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from bridge.checks import check_before_work, refusing_bad_settings
import bridge.configs  # noqa: F401  (first: registers the sim schema that conf/sim checks against)
from bridge.sim import TaskSettings, play_random_episode
from bridge.sim.distribution import draw_episode
from bridge.sim.stability_cache import new_cache

log = logging.getLogger("simulate")


def play_gap(settings: TaskSettings, episodes: int, gap: int, rng: np.random.Generator) -> dict:
    """Play ``episodes`` random episodes on ``gap``; return statistics and the shortest success."""
    cache = new_cache(settings)
    successes, actions, placements, trouble, best = 0, 0, 0, 0, None
    start = time.perf_counter()
    for _ in range(episodes):
        sim = draw_episode(gap, settings, rng, cache)
        steps = play_random_episode(sim, rng)
        actions += len(steps)
        placements += sim.num_blocks
        trouble += sim.stats["trouble"]
        if sim.success:
            successes += 1
            if best is None or sim.num_actions < best.num_actions:
                best = sim
    seconds = time.perf_counter() - start
    rate = successes / episodes
    return {
        "gap": gap, "success": rate, "se": math.sqrt(rate * (1 - rate) / episodes),
        "mean_actions": actions / episodes, "fewest": best.num_actions if best else None,
        "placements_per_s": placements / seconds, "trouble": trouble, "best": best,
    }


def format_table(rows: list[dict]) -> str:
    """The per-gap statistics as a fixed-width table."""
    lines = [f"{'gap':>3}  {'success':>15}  {'mean actions':>12}  {'fewest':>6}  {'placements/s':>12}  {'trouble':>7}"]
    for r in rows:
        fewest = "-" if r["fewest"] is None else str(r["fewest"])
        lines.append(
            f"{r['gap']:>3}  {r['success']:>7.3f} ± {r['se']:.3f}  {r['mean_actions']:>12.2f}  {fewest:>6}"
            f"  {r['placements_per_s']:>12.0f}  {r['trouble']:>7}"
        )
    return "\n".join(lines)


@hydra.main(version_base="1.3", config_path="../conf", config_name="simulate")
@refusing_bad_settings
def main(cfg: DictConfig) -> None:
    """Play, print the table, write pictures of one successful construction per gap."""
    settings = check_before_work(cfg, "simulate")
    out = Path(HydraConfig.get().runtime.output_dir)
    rng = np.random.default_rng(cfg.seed)
    rows = []
    for gap in settings.gaps:
        row = play_gap(settings, cfg.episodes, gap, rng)
        rows.append(row)
        log.info("gap %d: success %.3f, %.0f placements/s", gap, row["success"], row["placements_per_s"])
        if cfg.pictures and row["best"] is not None:
            from bridge.sim.render import render_episode, render_structure

            render_structure(row["best"], out / f"success_gap{gap}.png", title=f"gap {gap}: random play")
            render_episode(row["best"], out / f"success_gap{gap}.gif")
    table = format_table(rows)
    print(f"\nRandom play, {cfg.episodes} episodes per gap, μ = {settings.friction}:\n{table}")
    (out / "random_play.txt").write_text(table + "\n")
    print(f"\nPictures and table in {out}")


if __name__ == "__main__":
    main()
