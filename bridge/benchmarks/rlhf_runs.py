"""What ``benchmarks/bench_rlhf.py`` reads of a whole RLHF run: the summary line ``launch/rlhf.py`` prints, and the
MLflow store the run logged to (where its minutes went, and whether two runs made the same computation).
"""

from __future__ import annotations

import re

SUMMARY = re.compile(r"(?P<queries>\d+) comparisons, (?P<frames>\d+) transitions;.*?report: success per gap "
                     r"(?P<success>[0-9: .]+), mean return under θ\* (?P<ret>[-0-9.]+)")
COSINE = re.compile(r"cosine (?P<cos>[-0-9.]+), sampled")


def the_run(tracking_uri: str):
    """``(client, run)`` of the one run in the store at ``tracking_uri``, or ``(client, None)``."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=tracking_uri)
    experiment = client.get_experiment_by_name("bridge-rlhf")
    runs = [] if experiment is None else client.search_runs([experiment.experiment_id])
    return client, (runs[0] if len(runs) == 1 else None)


def sameness(store_a: str, store_b: str) -> str:
    """Whether the runs in two stores made the same computation (``bridge.tracking.runs.compare_runs``)."""
    from bridge.tracking.runs import compare_runs

    (client_a, run_a), (client_b, run_b) = the_run(store_a), the_run(store_b)
    if run_a is None or run_b is None:
        return "not compared (a store without exactly one run)"
    return compare_runs(client_a, run_a.info.run_id, client_b, run_b.info.run_id).sentence()


def phases(tracking_uri: str) -> tuple[float, float]:
    """``(rounds, final training)`` in minutes, from the one run in the store at ``tracking_uri``: the sum of its
    ``time/round_s`` and its ``time/final_policy_s`` (NaN where the run logged none)."""
    client, run = the_run(tracking_uri)
    if run is None:
        return float("nan"), float("nan")
    rounds = client.get_metric_history(run.info.run_id, "time/round_s")
    final = run.data.metrics.get("time/final_policy_s")
    return (sum(m.value for m in rounds) / 60 if rounds else float("nan"),
            float("nan") if final is None else final / 60)
