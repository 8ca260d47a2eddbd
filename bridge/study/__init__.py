"""The study this project replicates: the report's Table 2, Table 3, Figure 8 and Figure 9, regenerated from
MLflow runs as mean ± standard error over seeds, beside the report's own single-run numbers; and the
label-efficiency and reward studies beyond it.

- ``bridge.study.rows``: the report's rows, their published numbers, and whether a configuration had the
  report's settings (†);
- ``bridge.study.report_settings``: the report's settings of each row (its annex A.2), and what a run's resolved
  configuration set otherwise;
- ``bridge.study.estimates``: means and standard errors over seeds;
- ``bridge.study.tables``: Tables 2 and 3, and their Markdown;
- ``bridge.study.curves`` and ``bridge.study.figures``: Figures 8 and 9, their data and their drawing;
- ``bridge.study.label_efficiency``: the final figures against the number of labels, per query strategy (its
  drawing is in ``figures``), for runs of ``+experiment=label_efficiency``;
- ``bridge.study.reward_study``: the query strategies' rewards judged exactly against the number of labels, and
  their paired tests, for runs of ``launch/reward_only.py`` (``+experiment=reward_study``);
- ``bridge.study.report``: all of it as ``report.md`` and PNGs (``launch/report.py``).

It reads runs with ``bridge.tracking.runs``; nothing in ``bridge.tracking`` imports it.
"""
