"""What the benchmarks of ``benchmarks/`` measure, as library code they and the tests share.

- ``bridge.benchmarks.presets``: the agent presets of ``conf/agent/`` as the benchmarks time them;
- ``bridge.benchmarks.scaling`` and ``bridge.benchmarks.scaling_report``: how cost grows with the task (stability
  checks against blocks, SAC updates against grid size, forward RL's transitions to solve against gap), and its
  tables and figures (``benchmarks/bench_scale.py``);
- ``bridge.benchmarks.rlhf_runs``: what ``benchmarks/bench_rlhf.py`` reads of a whole RLHF run, from its printed
  summary and its MLflow store.

The top layer: it builds jobs as ``bridge.experiment`` composes them, and nothing in the package imports it.
"""
