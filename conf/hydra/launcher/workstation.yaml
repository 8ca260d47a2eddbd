# Parallel jobs on this machine (joblib, one process per job): hydra/launcher=workstation
#
# Each job runs the simulator in its main thread and `threads` torch threads for the networks, so keep
#   n_jobs × threads ≤ CPU cores   (`nproc`), e.g. 2 cores: n_jobs=2 threads=1; 16 cores: n_jobs=8 threads=2.
# More jobs than that only time-share the cores (and the sqlite MLflow file), they do not finish sooner.
# Override on the command line: hydra/launcher=workstation hydra.launcher.n_jobs=8 threads=2
# joblib reuses its worker processes from job to job: the sweep callback resets seeds, torch threads and
# any fluent MLflow run at every job start (bridge/tracking/sweep.py).
defaults:
  - joblib

n_jobs: 2
