"""An RLHF run round by round from MLflow: labels, comparisons, the reward's cosine and held-out accuracy, the
sampled return, and per gap the greedy and sampled success and the labelled bridges, a row per round; below it,
per gap, the first round whose sampled episodes held a bridge and the first whose greedy success reached 1.00.

    python launch/rounds.py person_cnn_towers-seed0                 # a run's name (its latest run) or id
    python launch/rounds.py <run id> --metric reward/loss --metric time/round_s
    python launch/rounds.py <name> --tracking-uri http://mlflow-host:5000

Works on a run that is still running (the rounds logged so far). Prints Markdown (``bridge.study.rounds``).
"""

from __future__ import annotations

import argparse
import sys


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", help="an MLflow run's id, or its name (the latest run of that name)")
    parser.add_argument("--metric", action="append", default=[], metavar="KEY",
                        help="another metric logged per round, as a column of its own (repeatable)")
    parser.add_argument("--tracking-uri", default=None,
                        help="MLflow store (default: $MLFLOW_TRACKING_URI, else sqlite:///outputs/mlflow.db)")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """Print the table; a :class:`ReportError` is printed as one line and exits with status 2."""
    args = parse_args(argv)
    from bridge.study.rounds import find_run, first_rounds, round_table
    from bridge.tracking import resolve_tracking_uri
    from bridge.tracking.runs import ReportError, open_client

    try:
        client = open_client(resolve_tracking_uri(args.tracking_uri))
        run_id = find_run(client, args.run)
        table = round_table(client, run_id, args.metric)
    except ReportError as error:
        print(f"rounds.py: error: {error}", file=sys.stderr)
        return 2
    print(f"# {client.get_run(run_id).info.run_name} ({run_id})\n\n{table}")
    for title, prefix, reached in (("a bridge in the sampled episodes", "policy/sampled_success_gap", None),
                                   ("greedy success 1.00", "policy/greedy_success_gap", 1.0)):
        try:
            first = first_rounds(client, run_id, prefix, reached)
        except ReportError:  # a run that logged no such metric: no line
            continue
        print(f"\nfirst round with {title}, gaps {min(first)}–{max(first)}: "
              + " ".join("–" if r is None else str(r) for r in first.values()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
