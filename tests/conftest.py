"""Shared fixtures: small, seeded, fast."""

import os
import tempfile

import numpy as np
import pytest

import composing

os.environ.setdefault("MLFLOW_LOGGING_LEVEL", "WARNING")
os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
# Layouts certified by the search during the tests stay in the session (subprocesses share them), not in ~/.cache.
os.environ.setdefault("BRIDGE_CACHE_DIR", tempfile.mkdtemp(prefix="bridge-layouts-"))


@pytest.fixture
def compose():
    """``compose(config_name="rlhf", *overrides, debug=False, hydra=False)``: a config of ``conf/`` as its entry
    point composes it (:func:`composing.compose`); a current Hydra job it set is forgotten after the test."""
    yield composing.compose
    composing.forget_hydra_config()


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


# The fast tier (``make test-fast``, before every commit) leaves out what starts whole jobs, servers or clusters
# and the long learning checks: these files are end-to-end throughout, and a test elsewhere that takes more than
# a few seconds on 2 cores is marked ``@pytest.mark.slow`` where it is defined.
END_TO_END_FILES = {"test_slurm.py", "test_cluster_store.py", "test_mlflow_ui.py", "test_feedback_e2e.py",
                    "test_sweep_jobs.py", "test_train_launch.py", "test_rlhf_launch.py", "test_sweep.py",
                    "test_judge_reward.py", "test_reward_only_launch.py"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.path.name in END_TO_END_FILES:
            item.add_marker(pytest.mark.slow)
