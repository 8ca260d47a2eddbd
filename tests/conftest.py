"""Shared fixtures: small, seeded, fast."""

import os
import tempfile

import numpy as np
import pytest

os.environ.setdefault("MLFLOW_LOGGING_LEVEL", "WARNING")
os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
# Layouts certified by the search during the tests stay in the session (subprocesses share them), not in ~/.cache.
os.environ.setdefault("BRIDGE_CACHE_DIR", tempfile.mkdtemp(prefix="bridge-layouts-"))


@pytest.fixture
def rng():
    """A fresh seeded generator per test."""
    return np.random.default_rng(12345)


class RecordingTracker:
    """A tracker that keeps every ``log_metrics`` call, as ``(step, metrics)``."""

    def __init__(self):
        self.logged = []

    def log_metrics(self, metrics, step):
        self.logged.append((step, dict(metrics)))

    def flush(self):
        pass


@pytest.fixture
def recorder():
    """A fresh :class:`RecordingTracker`."""
    return RecordingTracker()
