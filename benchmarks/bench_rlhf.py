"""Benchmark of whole RLHF runs: wall-clock of this tree beside a baseline commit, in one command.

    python benchmarks/bench_rlhf.py --baseline <commit>                 # the default run (linear reward), both trees
    python benchmarks/bench_rlhf.py --baseline <commit> --runs linear,cnn
    python benchmarks/bench_rlhf.py --baseline <commit> --scale 0.25   # a quarter of the policy budget, for a quick look

Each run is ``launch/rlhf.py`` as a user starts it (its own process, MLflow into a temporary sqlite store), once
with the baseline's code (checked out into a temporary git worktree) and once with this tree's, one after the
other; ``--order`` alternates them so that a change of load on a shared machine does not favour one side. It
prints per run the minutes, transitions, final success per gap and the reward's cosine with θ*, and the ratio
this tree / baseline; then where each run's minutes went, as the run logged them to MLflow: its rounds (the sum
of ``time/round_s``), its final training (``time/final_policy_s``) and the rest (start-up, the final
evaluation and its pictures), so that a phase slowed by other work on the machine shows as such; and whether the
two runs made the same computation (every metric they logged alike, timings aside) or where they part. Only the
ratios of one invocation compare: the machine may be shared.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bridge.benchmarks.rlhf_runs import COSINE, SUMMARY, phases, sameness

ROOT = Path(__file__).resolve().parents[1]
RUNS = {  # what each named run adds to the default loop of conf/rlhf.yaml
    "linear": [],
    "cnn": ["reward_model=cnn"],
}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", default="HEAD",
                        help="the commit to compare with (default HEAD: this tree's uncommitted changes)")
    parser.add_argument("--runs", default="linear", help=f"comma-separated, of {', '.join(RUNS)}")
    parser.add_argument("--scale", type=float, default=1.0,
                        help="multiply the policy budget (rlhf.policy_episodes, final_train.total_episodes) by this")
    parser.add_argument("--threads", type=int, default=2, help="torch threads of each run")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--order", choices=("baseline-first", "tree-first", "alternate"), default="alternate")
    parser.add_argument("--keep", type=Path, default=None, help="keep the runs' folders and logs here")
    args = parser.parse_args(argv)
    unknown = [r for r in args.runs.split(",") if r not in RUNS]
    if unknown:
        parser.error(f"--runs: unknown {', '.join(unknown)}; allowed: {', '.join(RUNS)}")
    if not 0 < args.scale <= 1:
        parser.error("--scale must be in (0, 1]")
    known = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--verify", "--quiet", f"{args.baseline}^{{commit}}"],
                           capture_output=True, text=True)
    if known.returncode != 0:
        parser.error(f"--baseline={args.baseline}: allowed: a commit of this repository (a hash, a branch, a tag)")
    if args.threads < 1:
        parser.error(f"--threads={args.threads}: allowed: an integer ≥ 1")
    return args


def overrides(run: str, args: argparse.Namespace, tree: Path = ROOT) -> list[str]:
    """The command line of one run in the checkout ``tree``: the default loop, the run's choices, the scaled budget
    (in the key a checkout from before ``final_train`` called ``rlhf.final_episodes``)."""
    out = [*RUNS[run], f"seed={args.seed}", f"threads={args.threads}", "progress=false"]
    if args.scale != 1:
        final = ("final_train.total_episodes" if "final_train:" in (tree / "conf" / "rlhf.yaml").read_text()
                 else "rlhf.final_episodes")
        out += [f"rlhf.policy_episodes={max(1, round(1000 * args.scale))}",
                f"{final}={max(1, round(20000 * args.scale))}"]
    return out


def checkout(ref: str, into: Path) -> Path:
    """A worktree of ``ref`` (its own code, this repository's history)."""
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(into), ref], check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    return into


def run_once(tree: Path, run: str, args: argparse.Namespace, work: Path, label: str) -> dict:
    """Start ``tree``'s ``launch/rlhf.py`` as a user would; its minutes and final figures."""
    # A store of its own per run: phases() reads the one run in it.
    folder, store = work / f"{label}-{run}", f"sqlite:///{work / f'{label}-{run}.db'}"
    command = [sys.executable, str(tree / "launch" / "rlhf.py"), *overrides(run, args, tree),
               f"hydra.run.dir={folder}", f"mlflow.tracking_uri={store}"]
    env = {**os.environ, "PYTHONPATH": str(tree)}  # this tree's bridge package, before the installed one
    print(f"  {label:<8} {run:<7} started {time.strftime('%H:%M:%S')} …", flush=True)
    start = time.perf_counter()
    with open(work / f"{label}-{run}.log", "w") as log:
        code = subprocess.run(command, cwd=tree, env=env, stdout=log, stderr=subprocess.STDOUT).returncode
    minutes = (time.perf_counter() - start) / 60
    text = (work / f"{label}-{run}.log").read_text()
    if code != 0:
        raise SystemExit(f"bench_rlhf.py: the {label} {run} run failed (exit {code}); last lines:\n"
                         + "\n".join(text.splitlines()[-15:]))
    found = SUMMARY.search(text)
    cosines = COSINE.findall(text)
    success = {} if not found else dict(tuple(map(float, p.split(":"))) for p in found["success"].split())
    rounds, final = phases(store)
    return {"store": store, "minutes": minutes, "rounds": rounds, "final": final,
            "frames": int(found["frames"]) if found else 0, "success": success, "return": float(found["ret"]) if found else float("nan"),
            "cosine": float(cosines[-1]) if cosines else float("nan")}


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="bench-rlhf-"))
    try:
        baseline = checkout(args.baseline, work / "baseline-tree")
        trees = [("baseline", baseline), ("tree", ROOT)]
        results = {}
        print(f"bench_rlhf.py: baseline {args.baseline}, runs {args.runs}, scale {args.scale}, "
              f"{args.threads} threads, seed {args.seed}", flush=True)
        for i, run in enumerate(args.runs.split(",")):
            order = trees if args.order == "baseline-first" or (args.order == "alternate" and i % 2 == 0) \
                else trees[::-1]
            for label, tree in order:
                results[label, run] = run_once(tree, run, args, work, label)
        print(f"\n{'run':<7} {'code':<9} {'minutes':>8} {'transitions':>11} {'return':>7} {'cosine':>7}  success per gap")
        for (label, run), r in results.items():
            gaps = " ".join(f"{s:.2f}" for _, s in sorted(r["success"].items()))
            print(f"{run:<7} {label:<9} {r['minutes']:>8.2f} {r['frames']:>11} {r['return']:>7.2f} "
                  f"{r['cosine']:>7.2f}  {gaps}")
        for run in args.runs.split(","):
            ratio = results["tree", run]["minutes"] / results["baseline", run]["minutes"]
            print(f"{run}: this tree / baseline = {ratio:.2f} of the wall-clock ({1 / ratio:.2f}x faster); "
                  f"{sameness(results['baseline', run]['store'], results['tree', run]['store'])}")
        print(f"\n{'run':<7} {'code':<9} {'rounds':>8} {'final':>8} {'rest':>8}   minutes, as the runs logged them")
        for (label, run), r in results.items():
            rest = r["minutes"] - r["rounds"] - r["final"]
            print(f"{run:<7} {label:<9} {r['rounds']:>8.2f} {r['final']:>8.2f} {rest:>8.2f}")
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(work / "baseline-tree")],
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        if args.keep:
            shutil.copytree(work, args.keep, dirs_exist_ok=True, ignore=shutil.ignore_patterns("baseline-tree"))
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
