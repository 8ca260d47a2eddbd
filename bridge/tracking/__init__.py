"""Experiment tracking: one MLflow run per job, resumable, with buffered metrics."""

from bridge.tracking.mlflow_run import MlflowRun, default_tracking_uri, flatten_config

__all__ = ["MlflowRun", "default_tracking_uri", "flatten_config"]
