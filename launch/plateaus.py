"""What a plateau stop would have done to finished runs: their final trainings' probes replayed under a patience.

    python launch/plateaus.py                                  # the RLHF runs of sqlite:///outputs/mlflow.db, 30 000
    python launch/plateaus.py --patience 10000 --patience 50000 --experiment bridge-rlhf --experiment bridge-forward-rl
    python launch/plateaus.py --parent outputs/rlhf-sweeps/2026-01-31_10-00-00 --tracking-uri sqlite:///other.db

For every run with at least two probes (``probe/success_mean``, logged by the training that a probe stops), one
line per patience: the transitions it trained, where the patience (``final_train.patience``, ``train.patience``)
would have stopped it, the probe there, and the best probe after that point: a best above the probe at the stop
is an improvement the stop would have cut. The rule replayed is the trainer's own
(``bridge.agents.plateau.plateau``); a probe that passed ``--solved-at`` on every gap ends the replay as
solved. Runs trained with a patience already stopped where it told them to: their replay shows it.
Argparse, not Hydra: it reads runs and has no configuration of its own.
"""

from __future__ import annotations

import argparse
import sys

from bridge.tracking.runs import add_selection_arguments, metric_history

DEFAULT_EXPERIMENTS = ("bridge-rlhf",)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--patience", action="append", type=int, default=[], metavar="TRANSITIONS",
                        help="a patience to replay (repeatable; default 30000, final_train.patience's default)")
    add_selection_arguments(parser, DEFAULT_EXPERIMENTS)
    parser.add_argument("--solved-at", type=float, default=0.95,
                        help="the runs' stop_at_success: a probe at or above it on every gap ends the replay (0.95)")
    args = parser.parse_args(argv)
    if any(p <= 0 for p in args.patience):
        parser.error(f"--patience must be a positive number of transitions, got {min(args.patience)}")
    return args


def probe_history(client, run) -> tuple[int, list[tuple[int, float]], list[float]]:
    """``(start, [(transitions, mean success)], [lowest per-gap success])`` of a run's probes.

    ``start`` is where the probed training began in the run's transition count: for an RLHF run the transitions
    of its rounds (its last ``policy/frames``), for forward RL 0.
    """
    means = metric_history(client, run.run_id, "probe/success_mean")
    rounds = metric_history(client, run.run_id, "policy/frames")
    start = int(rounds[-1][1]) if rounds else 0
    per_gap = [dict(metric_history(client, run.run_id, k)) for k in run.metrics if k.startswith("probe/success_gap")]
    lowest = [min((h[step] for h in per_gap if step in h), default=mean) for step, mean in means]
    return start, means, lowest


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    from bridge.agents.plateau import replay
    from bridge.tracking import resolve_tracking_uri
    from bridge.tracking.runs import ReportError, open_client, select_runs

    patiences = args.patience or [30_000]
    try:
        client = open_client(resolve_tracking_uri(args.tracking_uri))
        selection = select_runs(client, experiments=args.experiment or ([] if args.parent else list(DEFAULT_EXPERIMENTS)),
                                parents=args.parent)
    except ReportError as error:
        print(f"plateaus.py: error: {error}", file=sys.stderr)
        return 2
    print(f"{'run':44s} {'patience':>8s} {'probes':>6s} {'trained':>8s} {'stopped at':>10s} {'probe there':>11s} "
          f"{'last probe':>10s} {'best after':>10s}")
    replayed = stopped = cut = 0
    for run in sorted(selection.runs, key=lambda r: r.name):
        if "probe/success_mean" not in run.metrics:
            continue
        start, probes, lowest = probe_history(client, run)
        if len(probes) < 2:
            continue
        replayed += 1
        for patience in patiences:
            r = replay(probes, start, patience, args.solved_at, lowest)
            show = lambda v, f="{:.2f}": "-" if v is None else f.format(v)
            print(f"{run.name[:44]:44s} {patience:8d} {r.probes:6d} {r.trained:8d} {show(r.stopped_at, '{:d}'):>10s} "
                  f"{show(r.probe_at_stop):>11s} {r.last_probe:10.2f} {show(r.best_after_stop):>10s}"
                  + ("  cut an improvement" if r.cut_an_improvement else ""))
            stopped += r.stopped_at is not None
            cut += r.cut_an_improvement
    print(f"{replayed} runs with two probes or more; over the patiences replayed, {stopped} stops, "
          f"{cut} of which cut an improvement")
    for note in selection.notes:
        print(f"note: {note}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
