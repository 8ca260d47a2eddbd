"""The report's Table 2, Table 3, Figures 8 and 9 from MLflow runs, mean ± standard error over seeds, and the
label-efficiency figure where the runs hold such a study.

    python launch/report.py                                         # every finished run of the three experiments
    python launch/report.py --parent outputs/rlhf-sweeps/2026-01-31_10-00-00 --parent <run id>
    python launch/report.py --experiment bridge-rlhf --out docs/replication
    python launch/report.py --parent <sweep of 50 labels> --points <an earlier report>/label_efficiency.csv
    python launch/report.py --leaderboard --parent <forward RL sweep> --parent <RLHF sweep> --out docs/leaderboard

Writes ``report.md``, ``figure8.png`` and ``figure9.png`` into ``--out`` and, for each ``--parent`` (a sweep
folder or a parent run id), as artifacts of that parent run (``report/``). Runs that differ only in their
seed are one configuration (``bridge.tracking.runs``), named after the report's row it reproduces
(``bridge.study.rows``). Runs that differ only in their query strategy, number of labels and seed, with one
strategy at several numbers of labels (``+experiment=label_efficiency``), are a label-efficiency study instead:
``label_efficiency.png``, its table and ``label_efficiency.csv`` (``bridge.study.label_efficiency``,
docs/results/label-efficiency.md); ``--points`` draws an earlier study's CSV beside them. Runs of
launch/reward_only.py are the reward study: ``reward_study.png``, its table and its paired tests per budget
(``bridge.study.reward_study``). ``--leaderboard`` writes the benchmark suite's leaderboard instead
(``leaderboard.md``, ``leaderboard.png``: methods × tiers of runs made with ``+suite=…``, ``bridge.study.leaderboard``,
docs/suite.md).
Argparse, not Hydra: the report reads runs and has no configuration of its own to compose or sweep.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from bridge.tracking.runs import add_selection_arguments

DEFAULT_EXPERIMENTS = ("bridge-forward-rl", "bridge-rlhf", "bridge-reward-only")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_selection_arguments(parser, DEFAULT_EXPERIMENTS)
    parser.add_argument("--out", type=Path, default=Path("outputs/report"), help="output folder")
    parser.add_argument("--include-unfinished", action="store_true",
                        help="also use runs that are still running or failed (their logged metrics so far)")
    parser.add_argument("--points", action="append", default=[], type=Path, metavar="CSV",
                        help="an earlier label-efficiency study's points (the label_efficiency.csv a report wrote), "
                             "drawn beside the runs' own; the runs' point wins where both have one (repeatable)")
    parser.add_argument("--leaderboard", action="store_true",
                        help="the benchmark suite's leaderboard (methods × tiers of runs made with +suite=...) instead")
    parser.add_argument("--round-metric", default="policy/sampled_return",
                        help="Figure 8's metric per round (e.g. policy/sampled_discounted_return)")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """Write the report; a :class:`ReportError` is printed as one line and exits with status 2."""
    args = parse_args(argv)
    from bridge.tracking import resolve_tracking_uri
    from bridge.study.report import write_report
    from bridge.tracking.runs import ReportError, open_client, select_runs

    default = not args.experiment and not args.parent
    try:
        client = open_client(resolve_tracking_uri(args.tracking_uri))
        selection = select_runs(client, experiments=list(DEFAULT_EXPERIMENTS) if default else args.experiment,
                                parents=args.parent, strict=not default, include_unfinished=args.include_unfinished)
        if args.leaderboard:
            from bridge.study.report import write_leaderboard

            report = write_leaderboard(client, selection, args.out)
        else:
            report = write_report(client, selection, args.out, round_metric=args.round_metric, points=args.points)
    except ReportError as error:
        print(f"report.py: error: {error}", file=sys.stderr)
        return 2
    for note in report.notes:
        print(f"note: {note}", file=sys.stderr)
    print(report.files[0].read_text())
    print(f"wrote {', '.join(str(p) for p in report.files)}"
          + (f"; logged to parent run(s) {', '.join(selection.parents)}" if selection.parents else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
