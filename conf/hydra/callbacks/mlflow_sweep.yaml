# A parent MLflow run per sweep (-m), every job's run its child (bridge/tracking/sweep.py).
# The experiment presets select it; to have it on every sweep, add to the primary config's defaults:
#   - override hydra/callbacks: mlflow_sweep
mlflow_sweep:
  _target_: bridge.tracking.sweep.MlflowSweepCallback
