"""Experiment tracking: one MLflow run per job, resumable, with buffered metrics; sweeps and reports."""

from bridge.tracking.mlflow_run import MlflowRun, default_tracking_uri, flatten_config, resolve_tracking_uri

__all__ = ["MlflowRun", "default_tracking_uri", "flatten_config", "resolve_tracking_uri"]
