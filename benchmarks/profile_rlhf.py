"""Where an RLHF run's time goes: one run of ``launch/rlhf.py`` under cProfile, summarised by stage.

    python benchmarks/profile_rlhf.py                                   # the default run at a quarter of its policy budget
    python benchmarks/profile_rlhf.py --scale 1 -- reward_model=cnn    # anything after -- goes to launch/rlhf.py

Prints one row per stage of the loop (SAC updates, collection, reward fitting, relabelling, per-round
evaluation, pictures and MLflow, checkpoints, the final evaluation, start-up) with its seconds and share of
the run, measured as the cumulative time of the functions that do it. cProfile adds its own overhead to every
Python call, more to the Python-heavy stages than to the convolutions, so the shares are indicative and the
wall-clock of an unprofiled run is ``benchmarks/bench_rlhf.py``'s.
"""

from __future__ import annotations

import argparse
import pstats
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# stage → the functions (file suffix, function name) whose cumulative time is that stage; nested stages are
# subtracted from the one that contains them (the updates and collection from the policy improvement, …).
STAGES = {
    "SAC updates": [("bridge/agents/sac.py", "update")],
    "collection (env steps, acting)": [("torchrl/collectors/_single.py", "iterator")],
    "storing transitions": [("bridge/agents/sac.py", "store")],
    "reward fitting": [("bridge/rlhf/reward_training.py", "fit")],
    "relabelling the replay buffer": [("bridge/agents/sac.py", "relabel")],
    "episodes to query, labels": [("bridge/rlhf/loop.py", "generate"), ("bridge/rlhf/teachers.py", "label")],
    "per-round evaluation": [("bridge/rlhf/loop.py", "round_metrics")],
    "probes of the final training": [("bridge/agents/training.py", "evaluate_now")],
    "checkpoints": [("bridge/rlhf/loop.py", "save_checkpoint")],
    "per-round pictures and MLflow artifacts": [("launch/rlhf.py", "on_round")],
    "final evaluation (protocols, pictures)": [("bridge/experiment.py", "final_evaluation")],
    "models logged to MLflow": [("bridge/tracking/models.py", "log_policy"),
                                ("bridge/tracking/models.py", "log_reward_model")],
}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scale", type=float, default=0.25,
                        help="multiply the policy budget (rlhf.policy_episodes, final_train.total_episodes) by this")
    parser.add_argument("--out", type=Path, default=None, help="keep the profile (a pstats file) here")
    parser.add_argument("overrides", nargs="*", help="Hydra overrides for launch/rlhf.py (after --)")
    return parser.parse_args(argv)


def cumulative(stats: pstats.Stats, file_suffix: str, name: str) -> float:
    """Cumulative seconds of every function ``name`` defined in a file ending with ``file_suffix``."""
    return sum(entry[3] for (file, _, function), entry in stats.stats.items()
               if function == name and file.endswith(file_suffix))


def stage_table(stats: pstats.Stats) -> tuple[list[tuple[str, float]], float]:
    """Seconds per stage, and the rest of the run (start-up, MLflow metrics, progress, …)."""
    total = max(entry[3] for entry in stats.stats.values())
    rows = [(stage, sum(cumulative(stats, f, n) for f, n in functions)) for stage, functions in STAGES.items()]
    # The probes run inside the final training, the updates and collection inside every training: the others
    # are disjoint calls of the loop.
    rows.append(("everything else", total - sum(seconds for _, seconds in rows)))
    return rows, total


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="profile-rlhf-"))
    profile = args.out or work / "rlhf.prof"
    budget = [] if args.scale == 1 else [f"rlhf.policy_episodes={max(1, round(1000 * args.scale))}",
                                         f"final_train.total_episodes={max(1, round(20000 * args.scale))}"]
    command = [sys.executable, "-m", "cProfile", "-o", str(profile), str(ROOT / "launch" / "rlhf.py"), *budget,
               *args.overrides, "progress=false", f"hydra.run.dir={work / 'run'}",
               f"mlflow.tracking_uri=sqlite:///{work / 'mlflow.db'}"]
    print("profiling: launch/rlhf.py", " ".join(command[6:]), flush=True)
    with open(work / "run.log", "w") as log:
        if subprocess.run(command, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT).returncode:
            sys.exit(f"profile_rlhf.py: the run failed; its log: {work / 'run.log'}")
    rows, total = stage_table(pstats.Stats(str(profile)))
    print(f"\n{'stage':<42} {'seconds':>8} {'share':>6}")
    for stage, seconds in rows:
        print(f"{stage:<42} {seconds:>8.1f} {seconds / total:>6.1%}")
    print(f"{'the whole run (profiled)':<42} {total:>8.1f}")


if __name__ == "__main__":
    main()
