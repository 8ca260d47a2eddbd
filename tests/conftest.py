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
