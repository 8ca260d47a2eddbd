"""A sweep parent's summary: configurations from the swept keys, mean ± standard error over their seeds."""

import math
from types import SimpleNamespace

import pytest

from bridge.tracking.sweep_summary import _comparison, configuration_of, mean_and_se


def run(params=None, tags=None):
    return SimpleNamespace(data=SimpleNamespace(params=params or {}, tags=tags or {}))


def test_mean_and_standard_error():
    mean, se = mean_and_se([0.5, 0.7, 0.9])
    assert mean == pytest.approx(0.7) and se == pytest.approx(0.2 / math.sqrt(3))
    assert math.isnan(mean_and_se([0.4])[1])


def test_a_configuration_is_the_swept_values_but_the_seed():
    child = run(params={"feedback.mistake": "0.1", "query": "disagreement"}, tags={"seed": "2"})
    assert configuration_of(child, ["seed", "feedback.mistake", "query"]) == "mistake=0.1 query=disagreement"
    assert configuration_of(child, ["seed"]) == "all"


def test_a_difference_is_claimed_only_beyond_the_intervals():
    apart = {"success": {"a": (0.8, 0.9), "b": (0.1, 0.3)}}
    overlapping = {"success": {"a": (0.5, 0.9), "b": (0.4, 0.6)}}
    assert "a is above every other configuration" in _comparison(apart)
    assert "no difference shown" in _comparison(overlapping)
    assert "no difference shown" in _comparison({"success": {"a": None, "b": (0.1, 0.2)}})
    assert _comparison({"success": {"a": (0.1, 0.2)}}) == ""
