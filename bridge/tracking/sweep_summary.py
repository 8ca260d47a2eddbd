"""A sweep's parent run, when its jobs have ended: each configuration's mean ± standard error over its seeds.

A configuration is a job's values of the swept keys other than ``seed``; its runs are its seeds. The parent gets
(:func:`summarise_sweep`):

- metrics: ``summary/<name>`` (the mean) and ``summary/<name>_se`` of every ``summary/*`` metric its finished
  children logged, for a sweep of one configuration; ``summary/<name>/<configuration>`` and
  ``summary/<name>_se/<configuration>`` for several (``=`` written ``:``, as MLflow allows in a metric name);
- the tables ``summary/per_seed.json`` (one row per child: configuration, seed, status, its summary metrics) and
  ``summary/by_configuration.json`` (one row per configuration: runs, each metric as mean ± SE);
- parameters: the swept keys and the sweep's command-line overrides;
- a description that leads with the result: each configuration's figures, how many seeds each rests on, and
  whether the configurations' intervals (mean ± 2 SE) overlap.
"""

from __future__ import annotations

import math
import re
from collections import defaultdict
from typing import TYPE_CHECKING, Mapping, Sequence

from bridge.tracking.mlflow_run import NOTE_TAG
from bridge.tracking.results import SUMMARY_PREFIX

if TYPE_CHECKING:
    from bridge.tracking.mlflow_run import MlflowRun


def configuration_of(run, swept: Sequence[str]) -> str:
    """A child's configuration: its ``key=value`` of every swept key but the seed (``"all"`` if only seeds vary)."""
    values = []
    for key in swept:
        if key == "seed":
            continue
        value = run.data.params.get(key, run.data.tags.get(key))
        values.append(f"{key.rsplit('.', 1)[-1]}={value}")
    return " ".join(values) or "all"


def mean_and_se(values: Sequence[float]) -> tuple[float, float]:
    """The mean and its standard error (sample standard deviation / √n; NaN for one value)."""
    n = len(values)
    mean = sum(values) / n
    if n < 2:
        return mean, float("nan")
    variance = sum((v - mean) ** 2 for v in values) / (n - 1)
    return mean, math.sqrt(variance / n)


def _metric_suffix(configuration: str) -> str:
    return re.sub(r"[^\w.\- /:]", "_", configuration.replace("=", ":"))


def _shown(mean: float, se: float) -> str:
    return f"{mean:.3g}" + ("" if math.isnan(se) else f" ± {se:.2g}")


def summarise_sweep(parent: "MlflowRun", swept: Sequence[str], overrides: Sequence[str], title: str) -> int:
    """Write the parent's summary (see the module) from its children as they stand; returns how many were read."""
    import pandas as pd

    client = parent.client
    children = client.search_runs([parent.experiment_id], max_results=5000,
                                  filter_string=f"tags.mlflow.parentRunId = '{parent.run_id}'")
    rows, values = [], defaultdict(lambda: defaultdict(list))
    for run in sorted(children, key=lambda r: (configuration_of(r, swept), r.data.tags.get("seed", ""))):
        configuration = configuration_of(run, swept)
        summary = {k[len(SUMMARY_PREFIX):]: v for k, v in run.data.metrics.items() if k.startswith(SUMMARY_PREFIX)}
        rows.append({"configuration": configuration, "seed": run.data.tags.get("seed"), "status": run.info.status,
                     "run": run.info.run_name, **{k: round(v, 4) for k, v in sorted(summary.items())}})
        if run.info.status == "FINISHED":
            for name, value in summary.items():
                values[configuration][name].append(value)
    parent.log_params({"sweep.swept": ", ".join(swept) or "(none)", "sweep.overrides": " ".join(overrides)[:6000]})
    if not rows:
        parent.set_tags({NOTE_TAG: f"**Result** — none: no job of this sweep started a run. {title}."})
        return 0
    parent.log_table(pd.DataFrame(rows), "summary/per_seed.json")
    single = len(values) == 1
    table, sentences, intervals = [], [], defaultdict(dict)
    for configuration, by_name in values.items():
        metrics, row = {}, {"configuration": configuration, "runs": max(len(v) for v in by_name.values())}
        for name, series in sorted(by_name.items()):
            mean, se = mean_and_se(series)
            suffix = "" if single else "/" + _metric_suffix(configuration)
            metrics[f"{SUMMARY_PREFIX}{name}{suffix}"] = mean
            if not math.isnan(se):
                metrics[f"{SUMMARY_PREFIX}{name}_se{suffix}"] = se
            row[name] = _shown(mean, se)
            intervals[name][configuration] = (mean - 2 * se, mean + 2 * se) if not math.isnan(se) else None
        parent.log_metrics(metrics, step=0)
        table.append(row)
        shown = ", ".join(f"{name} {row[name]}" for name in sorted(by_name))
        sentences.append(f"{configuration}: {shown} ({row['runs']} seed{'s' if row['runs'] != 1 else ''})")
    parent.flush()
    parent.log_table(pd.DataFrame(table), "summary/by_configuration.json")
    unfinished = sum(r["status"] != "FINISHED" for r in rows)
    text = ("**Result** — mean ± standard error over seeds, finished runs only; " + "; ".join(sentences) + "."
            + _comparison(intervals) + (f" {unfinished} of {len(rows)} runs did not finish." if unfinished else "")
            + f" Per-seed table: artifact `summary/per_seed.json`. {title}.")
    parent.set_tags({NOTE_TAG: text})
    return len(rows)


def _comparison(intervals: Mapping[str, Mapping[str, tuple[float, float] | None]]) -> str:
    """Whether the configurations' success intervals (mean ± 2 SE) are apart (one sentence; none for one
    configuration)."""
    by_configuration = intervals.get("success", {})
    if len(by_configuration) < 2:
        return ""
    if any(v is None for v in by_configuration.values()):
        return " Success: too few seeds for an interval; no difference shown."
    ranked = sorted(by_configuration.items(), key=lambda item: -(item[1][0] + item[1][1]))
    (best, (low, _)), (_, (_, high)) = ranked[0], ranked[1]
    if low > high:
        return f" Success: {best} is above every other configuration beyond the intervals (mean ± 2 SE)."
    return " Success: the intervals (mean ± 2 SE) overlap; no difference shown."
