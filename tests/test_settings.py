"""TaskSettings: one validated object of the task, checked by Hydra at composition and reaching every entry point."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from bridge.configs import task_settings
from bridge.sim import BridgeSim, TaskSettings
from bridge.sim.episode import Episode



@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"gaps": ()}, "sim.gaps must be a non-empty list"),
        ({"gaps": (0, 2)}, r"bad entries: \[0\]"),
        ({"gaps": (14,)}, r"in 1\.\.13"),
        ({"gaps": (1.5,)}, "bad entries"),
        ({"gaps": 3}, "sim.gaps must be a non-empty list"),
        ({"grid_size": 2}, "sim.grid_size must be an integer ≥ 3"),
        ({"grid_size": 8.5}, "sim.grid_size must be an integer"),
        ({"friction": -1.0}, "sim.friction must be a finite number ≥ 0"),
        ({"friction": "high"}, "sim.friction must be a finite number"),
        ({"max_blocks": 1}, "sim.max_blocks must be an integer ≥ 2"),
        ({"gap_position": "left"}, "sim.gap_position must be one of right, random; got 'left'"),
        ({"backend": "gurobi"}, "sim.backend must be one of clarabel, cvxpy; got 'gurobi'"),
    ],
)
def test_bad_settings_name_the_key_and_what_it_allows(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TaskSettings(**kwargs)


def test_settings_are_frozen_hashable_and_round_trip():
    settings = TaskSettings(friction=0.4, gaps=[3, 4], gap_position="random")
    assert settings.gaps == (3, 4) and hash(settings) == hash(TaskSettings(friction=0.4, gaps=(3, 4),
                                                                        gap_position="random"))
    with pytest.raises(AttributeError):
        settings.friction = 0.7
    assert TaskSettings.from_dict(json.loads(json.dumps(settings.to_dict()))) == settings
    assert settings.replace(friction=0.5).friction == 0.5 and settings.friction == 0.4
    with pytest.raises(ValueError, match=r"unknown task settings \['mu'\]; known: backend, cache"):
        TaskSettings.from_dict({"mu": 0.4})


def test_an_episode_keeps_its_settings_and_reads_old_records():
    settings = TaskSettings(friction=0.5, max_blocks=6)
    sim = BridgeSim(1, settings)
    for d in (1, 2, 3):
        sim.step(d)
    episode = Episode.from_dict(json.loads(json.dumps(Episode.from_sim(sim).to_dict())))
    assert episode.settings == settings and episode.replay().offsets == sim.offsets
    # A preference log written before the settings had a type of their own still loads.
    old = {"gap": 1, "directions": [1, 2, 3], "features": episode.features.tolist(), "success": True,
           "sim_kwargs": {"grid_size": 15, "friction": 0.5, "max_blocks": 6, "right_support_x": 14}}
    again = Episode.from_dict(old)
    assert again.settings == settings and again.right_support_x == 14 and again.replay().success


def test_different_settings_never_share_a_cached_verdict():
    from bridge.sim import StabilityCache

    cache = StabilityCache()
    sticky, slippery = BridgeSim(1, TaskSettings(), cache=cache), BridgeSim(1, TaskSettings(friction=0.0), cache=cache)
    for sim in (sticky, slippery):
        for d in (1, 2, 3):
            sim.step(d)
    assert sticky.success and not slippery.success


@pytest.mark.parametrize("config_name", ["train", "rlhf", "simulate"])
def test_every_entry_point_composes_the_task_settings(config_name, compose):
    cfg = compose(config_name, "sim.friction=0.4", "sim.gaps=[2,3]", "sim.backend=cvxpy")
    assert task_settings(cfg.sim) == TaskSettings(friction=0.4, gaps=(2, 3), backend="cvxpy")


@pytest.mark.parametrize(
    "override, match",
    [
        ("sim.mu=0.4", r"Could not override 'sim.mu'"),
        ("sim.friction=high", r"Value 'high' of type 'str' could not be converted to Float.*full_key: sim.friction"),
        ("sim.cache=maybe", r"Value 'maybe' is not a valid bool.*full_key: sim.cache"),
        ("sim.gaps=3", r"int is not a ListConfig, list or tuple.*full_key: sim.gaps"),
    ],
)
def test_an_unknown_or_ill_typed_key_fails_when_hydra_composes(override, match, compose):
    with pytest.raises(Exception) as caught:
        compose("train", override)
    # Hydra wraps OmegaConf's error: the whole chain names the key and what is wrong with it.
    chain, error = [], caught.value
    while error is not None:
        chain.append(str(error))
        error = error.__cause__
    assert re.search(match, " ".join(chain), flags=re.S)


def test_a_key_appended_with_plus_is_refused_when_the_settings_are_built(compose):
    cfg = compose("train", "+sim.mu=0.4")
    with pytest.raises(ValueError, match=r"unknown task settings \['mu'\]"):
        task_settings(cfg.sim)


@pytest.mark.slow
def test_sim_backend_reaches_a_training_runs_environment(tmp_path):
    """``sim.backend=cvxpy`` on the command line is the backend every training episode solves with."""
    code = f"""
import sys
sys.argv = ["train.py", "sim.backend=cvxpy", "sim.gaps=[1]", "envs=2", "train.total_frames=8",
            "train.frames_per_batch=8", "train.eval_every=0", "train.eval_episodes=1", "progress=false",
            "hydra.run.dir={tmp_path / 'run'}"]
import runpy
import bridge.envs.bridge_env as env_module
import bridge.sim.simulator as sim_module
seen = set()
original = sim_module.solve_stability
def spy(structure, holding, backend, solver):
    seen.add(backend)
    return original(structure, holding, backend=backend, solver=solver)
sim_module.solve_stability = spy
built = []
original_init = env_module.BridgeEnv.__init__
def record(self, *args, **kwargs):
    original_init(self, *args, **kwargs)
    built.append(self.settings.backend)
env_module.BridgeEnv.__init__ = record
try:
    runpy.run_path("launch/train.py", run_name="__main__")
except SystemExit:
    pass
print("BACKENDS", sorted(seen), "ENVS", built)
"""
    env = {"MLFLOW_TRACKING_URI": f"sqlite:///{tmp_path / 'mlflow.db'}", "MLFLOW_DISABLE_TELEMETRY": "true",
           "PATH": "/usr/bin:/bin"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         cwd=Path(__file__).resolve().parents[1], timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    line = next(line for line in out.stdout.splitlines() if line.startswith("BACKENDS"))
    assert line == "BACKENDS ['cvxpy'] ENVS ['cvxpy']"


def test_the_towers_task_composes_and_is_checked_like_the_default(compose):
    cfg = compose("rlhf", "sim=towers", "feedback=person")
    assert task_settings(cfg.sim) == TaskSettings(friction=0.4, gaps=(3, 4, 5))
    with pytest.raises(Exception, match="Could not override 'sim.mu'"):
        compose("rlhf", "sim=towers", "sim.mu=0.3")
