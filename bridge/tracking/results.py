"""A run's results at a glance in MLflow: tables the UI shows as tables, and the pictures beside them.

- :func:`evaluation_table` and :func:`success_chart`: one protocol's final evaluation per gap (success with its
  95 % interval, distinct constructions, return and the optimum under θ*), logged as ``results/<protocol>.json``
  and ``results/<protocol>_success.png`` by :func:`log_evaluation`;
- :func:`preference_table`: the preference log without its feature arrays, with each pair's picture where
  one was drawn (``preferences/table.json``);
- :func:`coefficients_chart`: the six learned coefficients over the rounds beside θ* (``charts/coefficients.png``),
  one picture instead of six charts whose x axis MLflow calls "Step".

Numbers are rounded to what they mean (a rate to 3 decimals, a return to 2); a missing figure is empty.
"""

from __future__ import annotations

import math
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Mapping, Sequence

if TYPE_CHECKING:
    import pandas

    from bridge.rlhf.preferences import Comparison
    from bridge.tracking.mlflow_run import MlflowRun

COEFFICIENTS_PICTURE = "charts/coefficients.png"
PREFERENCE_TABLE = "preferences/table.json"


def _pyplot():
    """matplotlib's pyplot drawing to files only (no display on a cluster node)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(figure, path: Path) -> Path:
    """Write ``figure`` as a PNG at ``path`` (its folder made if missing) and free it."""
    figure.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path)
    _pyplot().close(figure)
    return path


def _rounded(value: float, digits: int) -> float | None:
    return None if value is None or not math.isfinite(value) else round(float(value), digits)


def evaluation_table(results: Mapping) -> "pandas.DataFrame":
    """One row per condition and gap of a protocol's results (condition → gap → GapEvaluation).

    The condition column is there only when the protocol has named conditions (the friction sweep's ``mu0.4``…).
    """
    import pandas as pd

    rows = []
    for condition, per_gap in results.items():
        for gap, r in per_gap.items():
            # The columns a reader looks at first come first: the UI's table is wider than its pane.
            rows.append({
                "condition": condition, "gap": gap, "success": _rounded(r.success_rate, 3),
                "95 % interval": f"{r.interval[0]:.2f} – {r.interval[1]:.2f}", "distinct": r.distinct,
                "return": _rounded(r.mean_return, 2), "optimum": _rounded(r.optimum, 2),
                "blocks": _rounded(r.mean_blocks, 1), "fewest blocks": _rounded(r.fewest_blocks, 1),
                "tower first": _rounded(r.tower_first, 3), "independent": r.independent, "episodes": r.episodes,
                "layouts left out": r.excluded_layouts,
            })
    frame = pd.DataFrame(rows)
    if not any(results):
        frame = frame.drop(columns="condition", errors="ignore")
    return frame


def success_chart(name: str, results: Mapping, path: Path, greedy: bool = True) -> Path:
    """A bar chart of success per gap with its 95 % interval (one bar per condition and gap), as a PNG."""
    import numpy as np

    plt = _pyplot()

    conditions = list(results)
    gaps = sorted({g for per_gap in results.values() for g in per_gap})
    width = 0.8 / max(len(conditions), 1)
    figure, axes = plt.subplots(figsize=(max(4.0, 0.9 * len(gaps) + 2), 3.2), dpi=100)
    for i, condition in enumerate(conditions):
        per_gap = results[condition]
        x = np.array([gaps.index(g) for g in per_gap]) + (i - (len(conditions) - 1) / 2) * width
        rates = np.array([r.success_rate for r in per_gap.values()])
        low = np.array([r.interval[0] for r in per_gap.values()])
        high = np.array([r.interval[1] for r in per_gap.values()])
        axes.bar(x, rates, width * 0.9, label=condition or None,
                 yerr=np.clip([rates - low, high - rates], 0, None), capsize=3)
    axes.set_xticks(range(len(gaps)), [str(g) for g in gaps])
    axes.set(xlabel="gap", ylabel="success", ylim=(0, 1.05),
             title=f"{name}: {'greedy' if greedy else 'sampled'} success per gap (95 % interval)")
    if any(conditions):
        axes.legend(fontsize="small", ncols=min(len(conditions), 4))
    axes.grid(axis="y", alpha=0.3)
    return _save(figure, path)


def log_evaluation(tracker: "MlflowRun", name: str, results: Mapping, folder: Path, greedy: bool = True) -> None:
    """Log a protocol's table (``results/<name>.json``) and success chart (``results/<name>_success.png``)."""
    if not any(results.values()):
        return
    tracker.log_table(evaluation_table(results), f"results/{name}.json")
    tracker.log_artifact(success_chart(name, results, Path(folder) / f"{name}_success.png", greedy), "results")


def pair_picture_name(round: int, index: int) -> str:
    """The file name of the picture of pair ``index`` of round ``round`` (under the artifact folder ``pairs``)."""
    return f"round{round:02d}_pair{index}.png"


def verdict(label: float) -> str:
    """A preference label in words: which of the two episodes was preferred."""
    return {1.0: "first preferred", 0.0: "second preferred", 0.5: "equally good"}.get(float(label),
                                                                                     f"first preferred with p={label:g}")


def preference_table(comparisons: Sequence["Comparison"], gamma: float,
                     pictures: Mapping[tuple[int, int], str] | None = None) -> "pandas.DataFrame":
    """The preference log as a table: round, index, label (and in words), source, time, each episode's gap
    and discounted return under θ* (what a synthetic teacher compares), and the pair's picture if drawn.

    Args:
        comparisons: the log's comparisons, in order.
        gamma: the discount of the returns.
        pictures: ``(round, index)`` → the artifact path of that pair's picture.
    """
    import pandas as pd

    from bridge.sim import THETA_STAR

    pictures = pictures or {}
    rows = []
    for c in comparisons:
        picture = pictures.get((c.round, c.index))
        rows.append({
            "round": c.round, "index": c.index, "label": float(c.label), "preferred": verdict(c.label),
            "source": c.source, "time": datetime.fromtimestamp(c.time, timezone.utc).strftime("%Y-%m-%d %H:%M:%S"),
            "gap first": c.first.gap, "gap second": c.second.gap,
            "return first": round(c.first.discounted_return(THETA_STAR, gamma), 2),
            "return second": round(c.second.discounted_return(THETA_STAR, gamma), 2),
            # A cell of this form shows the picture in the UI's table view.
            "picture": None if picture is None else {"type": "image", "filepath": picture,
                                                     "compressed_filepath": picture},
        })
    columns = ["round", "index", "label", "preferred", "source", "time", "gap first", "gap second",
               "return first", "return second", "picture"]
    return pd.DataFrame(rows, columns=columns)


def log_preferences(tracker: "MlflowRun", comparisons: Sequence["Comparison"], gamma: float,
                    pictures_folder: Path) -> None:
    """Log :func:`preference_table` as ``preferences/table.json``, linking the pictures in ``pictures_folder``
    (logged under the artifact folder ``pairs``)."""
    drawn = {p.name for p in Path(pictures_folder).glob("*.png")}
    pictures = {(c.round, c.index): f"pairs/{pair_picture_name(c.round, c.index)}" for c in comparisons
                if pair_picture_name(c.round, c.index) in drawn}
    tracker.log_table(preference_table(comparisons, gamma, pictures), PREFERENCE_TABLE)


def coefficient_history(tracker: "MlflowRun", names: Sequence[str]) -> dict[str, list[tuple[int, float]]]:
    """``reward/w_<name>`` per round so far, from the run (so that a resumed run draws its earlier rounds too)."""
    tracker.flush()
    return {name: sorted((m.step, m.value) for m in tracker.client.get_metric_history(tracker.run_id, f"reward/w_{name}"))
            for name in names}


def coefficients_chart(history: Mapping[str, Sequence[tuple[int, float]]], theta: Sequence[float], path: Path,
                       cosine: float | None = None) -> Path:
    """The learned coefficients over the rounds (a line per feature) beside θ* (dashed, same colour), as a PNG."""
    plt = _pyplot()

    figure, axes = plt.subplots(figsize=(7.5, 3.6), dpi=100)
    for i, ((name, points), target) in enumerate(zip(history.items(), theta)):
        colour = f"C{i}"
        if points:
            rounds, values = zip(*points)
            axes.plot(rounds, values, marker="o", markersize=3, color=colour, label=name)
        axes.axhline(target, color=colour, linestyle="--", linewidth=1, alpha=0.7)
    axes.set(xlabel="round", ylabel="coefficient w",
             title="learned reward per round (dashed: θ*)" + (f", cosine with θ* {cosine:.3f}" if cosine is not None
                                                               else ""))
    axes.xaxis.get_major_locator().set_params(integer=True)
    axes.grid(alpha=0.3)
    axes.legend(loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize="small")
    return _save(figure, path)


def log_coefficients(tracker: "MlflowRun", folder: Path, step: int | None = None) -> None:
    """Draw and log ``charts/coefficients.png`` from the run's ``reward/w_*`` so far (nothing for a reward
    model without coefficients); with ``step`` (the round) also as the image ``coefficients`` at that step, which
    the run's Charts and the compare view show beside the other runs', round by round."""
    from bridge.sim import FEATURE_NAMES, THETA_STAR

    history = coefficient_history(tracker, FEATURE_NAMES)
    if not any(history.values()):
        return
    path = coefficients_chart(history, THETA_STAR, Path(folder) / Path(COEFFICIENTS_PICTURE).name,
                              tracker.latest.get("reward/cosine_theta"))
    tracker.log_artifact(path, str(Path(COEFFICIENTS_PICTURE).parent))
    if step is not None:
        from PIL import Image

        with Image.open(path) as picture:
            tracker.client.log_image(tracker.run_id, picture.convert("RGB"), key="coefficients", step=int(step),
                                     synchronous=True)


def log_preference_dataset(tracker: "MlflowRun", comparisons: Sequence["Comparison"], gamma: float) -> None:
    """Record the comparisons among the run's input datasets (``preferences``, context ``training``, label as
    target), its rows being the artifact ``preferences/preferences.jsonl``."""
    frame = preference_table(comparisons, gamma).drop(columns="picture")
    source = f"{tracker.client.get_run(tracker.run_id).info.artifact_uri}/preferences/preferences.jsonl"
    if source.startswith("mlflow-artifacts:"):  # a server's proxied artifacts: MLflow resolves no dataset source there
        path = source.split(":", 1)[1].lstrip("/")
        source = f"{tracker.tracking_uri.rstrip('/')}/api/2.0/mlflow-artifacts/artifacts/{path}"
    tracker.log_dataset(frame, "preferences", source, targets="label")


SUMMARY_PREFIX = "summary/"


def _first_protocol(results: Mapping) -> str | None:
    return "report" if "report" in results else next(iter(results), None)


def _mean_success(by_condition: Mapping) -> float | None:
    rates = [r.success_rate for per_gap in by_condition.values() for r in per_gap.values()]
    return sum(rates) / len(rates) if rates else None


def summary_metrics(results: Mapping, latest: Mapping[str, float]) -> dict[str, float]:
    """The handful of ``summary/*`` metrics a runs table compares runs by (and a sweep's parent averages):

    - ``summary/success``: the first protocol's (``report``'s) success, the mean over gaps;
    - ``summary/return_share``: its return under θ* as a share of the best return the same tasks allow (the
      exact search's optimum, where the protocol computed it);
    - ``summary/<protocol>_success``: every other protocol's mean success;
    - ``summary/cosine``: the learned reward's cosine with θ* (a reward with coefficients),
      ``summary/preference_accuracy``: how often it sides with θ* on the held-out pairs, ``summary/labels``: the
      comparisons it was fitted on (RLHF runs only).
    """
    metrics: dict[str, float] = {}
    first = _first_protocol(results)
    for name, by_condition in results.items():
        mean = _mean_success(by_condition)
        if mean is not None:
            metrics[f"{SUMMARY_PREFIX}success" if name == first else f"{SUMMARY_PREFIX}{name}_success"] = mean
    if first is not None:
        per_gap = [r for by_gap in results[first].values() for r in by_gap.values()]
        optimum = sum(r.optimum for r in per_gap)
        if per_gap and math.isfinite(optimum) and optimum > 0:
            metrics[f"{SUMMARY_PREFIX}return_share"] = sum(r.mean_return for r in per_gap) / optimum
    if "final/cosine_theta" in latest:
        metrics[f"{SUMMARY_PREFIX}cosine"] = latest["final/cosine_theta"]
    if "final/heldout_accuracy" in latest:
        metrics[f"{SUMMARY_PREFIX}preference_accuracy"] = latest["final/heldout_accuracy"]
    labels = latest.get("labels/used", latest.get("final/queries"))
    if labels is not None:
        metrics[f"{SUMMARY_PREFIX}labels"] = labels
    return metrics


def log_success_by_gap(tracker: "MlflowRun", name: str, results: Mapping) -> None:
    """Success per gap as one metric stepped over the gap (``final/[<protocol>/][<condition>/]success_by_gap``,
    step = gap): one chart of the run page, in which compared runs overlay."""
    for condition, per_gap in results.items():
        key = "/".join(filter(None, ("final", None if name == "report" else name, condition, "success_by_gap")))
        for gap, r in per_gap.items():
            tracker.log_metrics({key: r.success_rate}, step=int(gap))
