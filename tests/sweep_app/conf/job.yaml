# A stand-in job for tests/test_sweep.py: the sweep machinery of the real entry points without training.
# The tests add the project's conf/ to the search path (hydra.searchpath=[file://.../conf]).
defaults:
  - override hydra/callbacks: mlflow_sweep
  - _self_

seed: 0
threads: 1
fail_on_seed: null          # raise in the job with this seed (a failed sweep)
name: job-seed${seed}
mlflow:
  experiment: sweep-test
  tracking_uri: null

hydra:
  sweep:
    dir: ???
    subdir: ${name}-${sweep_job_key:${hydra:overrides.task}}  # a folder per job, whatever the sweep varies
  job:
    chdir: false
