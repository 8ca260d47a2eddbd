"""The exact judge of a run's learned reward: what a perfect optimiser of it would build, with no policy in it.

    python launch/judge_reward.py outputs/rlhf/<name>                    # every task of the run, both parts
    python launch/judge_reward.py outputs/rlhf/<name> --part heldout --pictures 4
    python launch/judge_reward.py outputs/rlhf/<name> --no-mlflow

For every task of the run's family (each gap's layouts of the part, at the task's μ or at the centre of each μ
band), every episode is scored under the run's learned reward (its ``reward_model.pt``; for a run not finished,
the reward of its last checkpoint) and under θ* with the agent's γ (bridge.rlhf.judge). Prints a line per gap and
part: how many tasks' learned optimum is a bridge (with its 95 % Wilson interval), the mean regret against θ*'s
optimum (95 % interval over the tasks), Kendall's τ and the preference accuracy over the tasks' episodes. Logs the
figures into the run's MLflow run (``final/reward_exact/...``) and saves, for up to ``--pictures`` tasks where the
learned optimum is not θ*'s, the two constructions side by side (``reward_exact/`` in the run folder and its
artifacts). θ* only measures here: nothing of it reaches the run.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
from hydra.utils import instantiate


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path, help="a launch/rlhf.py run folder (outputs/rlhf/<name>)")
    parser.add_argument("--part", choices=["train", "heldout", "all"], default="all",
                        help="the tasks training saw, those it never saw, or both (default: all the run has)")
    parser.add_argument("--pictures", type=int, default=4, metavar="N",
                        help="pictures of up to N tasks where the learned optimum differs from θ*'s (default 4)")
    parser.add_argument("--no-mlflow", action="store_true", help="print only; log nothing into the run")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    if args.pictures < 0:
        parser.error(f"--pictures={args.pictures}: allowed: an integer ≥ 0")
    if args.threads < 1:
        parser.error(f"--threads={args.threads}: allowed: an integer ≥ 1")
    return args


def fail(message: str) -> None:
    """A refused input: one line, status 2."""
    print(f"judge_reward.py: error: {message}", file=sys.stderr)
    sys.exit(2)


def load_reward(cfg, run_dir: Path):
    """The run's learned reward: ``reward_model.pt`` if it finished, else its last checkpoint's."""
    from bridge.experiment import ensemble_size, make_ensemble

    ensemble = make_ensemble(cfg, ensemble_size(cfg, instantiate(cfg.query)))
    if (run_dir / "reward_model.pt").is_file():
        ensemble.load_state_dict(torch.load(run_dir / "reward_model.pt", map_location="cpu"))
        return ensemble, "its learned reward"
    checkpoint = run_dir / "checkpoint" / "checkpoint.pt"
    if not checkpoint.is_file():
        fail(f"{run_dir} has no reward yet (no reward_model.pt, no checkpoint/checkpoint.pt)")
    ensemble.load_state_dict(torch.load(checkpoint, map_location="cpu", weights_only=False)["ensemble"])
    return ensemble, "the reward of its last checkpoint (not finished)"


def picture(judged, settings, folder: Path) -> Path:
    """The learned optimum above θ*'s optimum of one task, as a PNG."""
    from PIL import Image

    from bridge.sim import BridgeSim
    from bridge.sim.render import render_structure

    images = []
    task = settings.replace(gap_position="right", friction_range=None, friction=judged.friction)
    for title, directions in ((f"learned optimum ({'bridge' if judged.bridged else 'no bridge'}, "
                               f"{judged.blocks} blocks, θ* return {judged.optimum_return:.2f})", judged.directions),
                              (f"θ*'s optimum (θ* return {judged.best_return:.2f})", judged.best_directions)):
        sim = BridgeSim(judged.gap, task, right_support_x=judged.right_support_x)
        for d in directions:
            sim.step(d)
        images.append(render_structure(sim, title=title, dpi=80))
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"gap{judged.gap}_x{judged.right_support_x}_mu{judged.friction:g}.png"
    Image.fromarray(np.concatenate(images, axis=0)).save(path)
    return path


def format_summaries(summaries) -> str:
    lines = [f"{'part':<8} {'gap':>3} {'tasks':>5} {'bridged':>7} {'success [95 % CI]':>22} "
             f"{'regret [95 % CI]':>24} {'tau':>6} {'accuracy':>8}"]
    for s in summaries:
        low, high = s.success_interval
        rlow, rhigh = s.regret_interval
        lines.append(f"{s.part:<8} {s.gap:>3} {s.cells:>5} {s.bridged:>7} {s.success:>8.2f} [{low:.2f}, {high:.2f}] "
                     f"{s.regret:>10.3f} [{rlow:.3f}, {rhigh:.3f}] {s.tau:>6.3f} {s.accuracy:>8.3f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    from bridge.experiment import task_settings
    from bridge.rlhf.judge import ExactJudge, judge_metrics, summarise
    from bridge.sim.distribution import HELDOUT, PARTS, TRAIN, task_distribution
    from bridge.tracking.run_folders import run_config

    torch.set_num_threads(args.threads)
    run_dir = args.run_dir.resolve()
    try:
        cfg = run_config(run_dir)
    except FileNotFoundError as err:
        fail(str(err))
    if "reward_model" not in cfg:
        fail(f"{run_dir} is not a launch/rlhf.py run: it has no learned reward")
    settings = task_settings(cfg.sim)
    holds_out = task_distribution(settings).holds_out_anything()
    if args.part == HELDOUT and not holds_out:
        fail(f"--part heldout: the run's task holds nothing out (sim.heldout_fraction={settings.heldout_fraction})")
    parts = PARTS if args.part == "all" and holds_out else (TRAIN,) if args.part == "all" else (args.part,)
    ensemble, which = load_reward(cfg, run_dir)
    ensemble.eval()
    gamma = float(cfg.rlhf.gamma)
    judge, judged = ExactJudge(settings, gamma, parts=parts), []
    for part, gap, x, mu in judge.tasks:
        judged.append(judge.judge_task(ensemble, part, gap, x, mu))
        print(f"  gap {gap}, layout {x}, μ {mu:g} ({part}): {judged[-1].episodes} episodes, learned optimum "
              f"{'a bridge' if judged[-1].bridged else 'no bridge'}, regret {judged[-1].regret:.3f}", flush=True)
    summaries = summarise(judged)
    print(f"{run_dir.name}, {which}, judged on every episode of {len(judged)} tasks (γ {gamma:g}):\n"
          f"{format_summaries(summaries)}")
    differing = [j for j in judged if j.directions != j.best_directions][: args.pictures]
    paths = [picture(j, settings, run_dir / "reward_exact") for j in differing]
    if args.no_mlflow:
        return
    from bridge.tracking import MlflowRun, resolve_tracking_uri

    tracker = MlflowRun(cfg.mlflow.experiment, run_dir, resolve_tracking_uri(cfg.mlflow.tracking_uri))
    status = tracker.previous_status
    tracker.log_metrics(judge_metrics(judged, prefix="final/reward_exact"), step=int(cfg.schedule.rounds))
    for path in paths:
        tracker.log_artifact(path, "reward_exact")
    tracker.finish(status) if status in ("FINISHED", "FAILED", "KILLED") else tracker.flush()
    print(f"MLflow: {tracker.url_hint}, metrics final/reward_exact/...")


if __name__ == "__main__":
    main()
