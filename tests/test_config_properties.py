"""Property-based tests of the whole config surface: a bad or odd value of any numeric key is refused before work,
naming the key, or it is harmless.

The keys are read off the composed configs (every entry point's default, and every option of every config group),
so that a key added to ``conf/`` later is covered without a change here. For a key drawn at random and a value
drawn from the ones that break code (negative, zero, huge, tiny, not finite, of another type, an empty list, a
list with a bad item), one of three things must happen:

- Hydra refuses the override while composing (a structured config's type error: one line, before any work)
  with a message that names the key;
- :func:`bridge.checks.check_before_work` raises a :class:`~bridge.checks.ConfigError` naming the key;
- the checks pass and every object the job builds from the config builds (and the environment resets and
  steps once).

Anything else (another exception from the checks, or one from building after they passed) is a value the
checks let through that breaks later: a rule of :data:`bridge.rules.RULES` is missing or too wide.

The end-to-end property starts the real ``launch/rlhf.py`` (``+debug=rlhf``) with one such value: it refuses it in one line
with status 2, or runs, and leaves no MLflow run RUNNING either way.
"""

from __future__ import annotations

import atexit
import functools
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

import pytest

from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from hypothesis.configuration import set_hypothesis_home_dir
from omegaconf import OmegaConf

from bridge.checks import ConfigError, check_before_work, flat_items
from composing import compose, job

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
# Hypothesis keeps a cache of the source's constants (with its paths) in .hypothesis/: outside the tree instead.
_HYPOTHESIS_HOME = tempfile.mkdtemp(prefix="hypothesis-")
set_hypothesis_home_dir(_HYPOTHESIS_HOME)
atexit.register(shutil.rmtree, _HYPOTHESIS_HOME, True)
ENTRY_POINTS = ["rlhf", "train", "simulate", "solve", "label", "towers_map", "evaluate"]
REQUIRED = {"label": ("run_dir=x",), "evaluate": ("run_dir=x",)}  # keys with no default (???)
BUILT = ("rlhf", "train")  # the entry points whose objects are built here once the checks pass
# A group's option selected in another package: conf/eval/ protocols are added under final_eval.<name>.
PACKAGED = {"eval": "+eval@final_eval.x={option}"}
# What launch/rlhf.py runs with in tests (conf/debug/rlhf.yaml): a run of seconds; a drawn key=value overrides it.
TINY = ["+debug=rlhf"]


# ---------------------------------------------------------------------------------------------- composing


class ComposeError(Exception):
    """Hydra refused the overrides while composing (before any work)."""


@functools.lru_cache(maxsize=None)
def composed(entry_point: str, overrides: tuple[str, ...] = ()):
    """The config of ``entry_point`` with ``overrides`` as Hydra composes it (its ``hydra`` node too), or the
    :class:`ComposeError` Hydra's refusal became (cached: Hydra composes in a tenth of a second or more)."""
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    try:
        return compose(entry_point, *REQUIRED.get(entry_point, ()), *overrides, hydra=True)
    except (HydraException, OmegaConfBaseException) as error:
        return ComposeError(str(error))


def job_config(entry_point: str, overrides: tuple[str, ...] = ()):
    """``composed`` without the ``hydra`` node, with Hydra's runtime set to this composition (a fresh copy)."""
    from hydra.core.hydra_config import HydraConfig

    cfg = composed(entry_point, tuple(overrides))
    if isinstance(cfg, ComposeError):
        raise cfg
    HydraConfig.instance().set_config(cfg)
    return job(cfg)


def group_options() -> list[tuple[str, str]]:
    """``(group, option)`` of every config group of ``conf/`` (the presets of ``conf/experiment`` and Hydra's own
    groups aside: a preset is a combination of these, checked by tests/test_checks.py)."""
    return [(group.name, option.stem) for group in sorted(CONF.iterdir())
            if group.is_dir() and group.name not in ("hydra", "experiment")
            for option in sorted(group.glob("*.yaml"))]


def groups_of(entry_point: str) -> set[str]:
    """The config groups ``conf/<entry_point>.yaml`` selects in its defaults list (``eval`` for
    ``eval@final_eval.report``; Hydra's own groups aside)."""
    groups = set()
    for item in OmegaConf.load(CONF / f"{entry_point}.yaml").get("defaults", []):
        if isinstance(item, str):
            continue  # _self_
        for name in item:
            if not name.startswith("override "):
                groups.add(name.split("@", 1)[0])
    return groups


@functools.lru_cache(maxsize=None)
def sources() -> tuple[tuple[str, tuple[str, ...]], ...]:
    """Every entry point's default config, and each group option selected in each entry point that builds objects
    and has the group: ``(entry point, overrides)``."""
    found = [(entry_point, ()) for entry_point in ENTRY_POINTS]
    for group, option in group_options():
        override = PACKAGED.get(group, "{group}={option}").format(group=group, option=option)
        found += [(entry_point, (override,)) for entry_point in BUILT if group in groups_of(entry_point)]
    return tuple(source for source in found if _passes(*source))


def _passes(entry_point: str, overrides: tuple[str, ...]) -> bool:
    """Whether the source passes the checks as it is: one that does not (+eval@final_eval.x=heldout on a task that
    holds nothing out) is refused whatever the drawn value, so it tells nothing of the drawn key."""
    try:
        check_before_work(job_config(entry_point, overrides), entry_point)
    except ConfigError:
        return False
    return True


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


@functools.lru_cache(maxsize=None)
def leaves(entry_point: str, overrides: tuple[str, ...]) -> dict[str, object]:
    """Dotted key → resolved value of every leaf of the job config (``hydra.*`` left out)."""
    values = OmegaConf.to_container(job_config(entry_point, overrides), resolve=True)
    return {k: v for k, v in flat_items(values) if not k.startswith("hydra.")}


@functools.lru_cache(maxsize=None)
def numeric_keys() -> tuple[tuple[str, tuple[str, ...], str, str], ...]:
    """``(entry point, overrides, key, kind)`` of every numeric key of every source, ``kind`` one of ``int``,
    ``float``, ``list`` (a list of numbers) and ``null`` (``null`` here: numeric where any source gives it a
    number, or ``null`` in every source, so of no type the configs tell)."""
    everywhere: dict[str, set[str]] = {}
    for source in sources():
        for key, value in leaves(*source).items():
            everywhere.setdefault(key, set()).add(_kind(value))
    found = []
    for entry_point, overrides in sources():
        for key, value in leaves(entry_point, overrides).items():
            kind = _kind(value)
            if kind == "null" and not everywhere[key] - {"null"} <= {"int", "float", "list"}:
                continue  # a string or a flag in another source: not a number
            if kind in ("int", "float", "list", "null"):
                found.append((entry_point, overrides, key, kind))
    return tuple(found)


def _kind(value) -> str:
    if value is None:
        return "null"
    if _is_number(value):
        return type(value).__name__
    if isinstance(value, list) and value and all(_is_number(v) for v in value):
        return "list"
    return "other"


# ---------------------------------------------------------------------------------------------- bad values

HUGE_INTS = [10**6, 10**9, 2**31, 2**63, 10**30]
SCALARS = (
    [("-1", -1), ("0", 0), ("-1000000", -10**6)] + [(str(v), v) for v in HUGE_INTS]
    + [("-0.5", -0.5), ("0.0", 0.0), ("-0.0", -0.0), ("1e-300", 1e-300), ("5e-324", 5e-324), ("1e300", 1e300),
       ("1.5", 1.5), ("0.5", 0.5), ("2.0", 2.0), ("-1e-9", -1e-9)]
    + [("nan", math.nan), ("inf", math.inf), ("-inf", -math.inf)]
    + [("abc", "abc"), ("true", True), ("false", False), ("null", None)]
)
LISTS = [("[]", []), ("[0]", [0]), ("[-1]", [-1]), ("[1,-1]", [1, -1]), ("[1,nan]", [1, math.nan]),
         ("[1,abc]", [1, "abc"]), ("[1.5]", [1.5]), ("[1,true]", [1, True]), ("[1,1000000000]", [1, 10**9]),
         ("[inf]", [math.inf]), ("[[1]]", [[1]])]


# Any of them for a key of any kind: a list where a number is, a bare number where a list is, are bad too.
BAD_VALUES = st.sampled_from([text for text, _ in SCALARS + LISTS])


# ---------------------------------------------------------------------------------------------- building


def build(cfg, entry_point: str) -> None:
    """Every object ``launch/<entry_point>.py`` builds from ``cfg`` before its first episode, the environment
    reset and stepped once."""
    from hydra.utils import instantiate

    from bridge.experiment import (ensemble_size, make_agent, make_ensemble, make_env_factory, make_loop_config,
                                   make_protocols, make_reward_trainer)

    agent = make_agent(cfg, device="cpu")
    if entry_point == "rlhf":
        instantiate(cfg.schedule)
        query = instantiate(cfg.query)
        reward = make_reward_trainer(cfg, make_ensemble(cfg, ensemble_size(cfg, query))).ensemble
        if not cfg.feedback._target_.endswith("HumanFeedback"):  # a person's page opens a port and a store
            instantiate(cfg.feedback)
        make_loop_config(cfg)
    else:
        from bridge.agents.training import TrainConfig
        from bridge.envs import make_reward

        reward = make_reward(cfg.reward)
        TrainConfig(**cfg.train)
    make_protocols(cfg)
    env = make_env_factory(cfg)(cfg.seed, reward)
    td = env.reset()
    env.step(env.rand_action(td))
    assert agent.actor is not None


def named(error: ConfigError, key: str, aliases: frozenset[str]) -> bool:
    """The refusal is of ``key``: its key is ``key`` (or a key whose value is ``${key}``), or its message names
    ``key`` (a contradiction between two keys is refused as one of them)."""
    return error.key == key or error.key in aliases or re.search(rf"(?<![\w.]){re.escape(key)}(?!\w)", str(error))


@functools.lru_cache(maxsize=None)
def aliases(entry_point: str, overrides: tuple[str, ...], key: str) -> frozenset[str]:
    """The keys whose value is ``${key}``, or ``${oc.select:key,…}`` (directly or through another such key): they
    take the drawn value."""
    values = OmegaConf.to_container(job_config(entry_point, overrides), resolve=False)
    raw = {k: v for k, v in flat_items(values) if not k.startswith("hydra.")}
    found, grew = {key}, True
    while grew:
        grew = False
        for k, v in raw.items():
            if k not in found and isinstance(v, str) and any(
                    v == "${" + f + "}" or v.startswith("${oc.select:" + f + ",") for f in found):
                found.add(k)
                grew = True
    return frozenset(found - {key})


def outcome(entry_point: str, overrides: tuple[str, ...], key: str, text: str) -> str:
    """What the override ``key=text`` on the source does: ``composition``, ``refused`` or ``built``; raises an
    ``AssertionError`` for a refusal that does not name the key, and lets any other exception through."""
    override = f"{key}={text}"
    cfg = composed(entry_point, overrides + (override,))
    if isinstance(cfg, ComposeError):
        assert key in str(cfg), f"{override}: Hydra's refusal does not name the key: {cfg}"
        return "composition"
    cfg = job_config(entry_point, overrides + (override,))
    try:
        check_before_work(cfg, entry_point)
    except ConfigError as error:
        assert named(error, key, aliases(entry_point, overrides, key)), \
            f"{override}: refused as another key's: {error.key}: {error}"
        assert "\n" not in str(error), f"{override}: a refusal of more than one line: {error}"
        return "refused"
    if entry_point in BUILT:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            build(cfg, entry_point)
    return "built"


# ---------------------------------------------------------------------------------------------- properties


def test_the_surface_is_read_off_the_configs():
    """The keys come from the composed configs: every kind, from defaults and from group options."""
    keys = {(key, kind) for _, _, key, kind in numeric_keys()}
    names = {key for key, _ in keys}
    # One of each kind, from the defaults and from group options only (agent.network.view_radius is null in the
    # default agent and a number in agent=egocentric; final_eval.x.frictions comes from +eval@final_eval.x=friction;
    # reward_model.ensemble_size is null in every option: the query strategy's own number).
    assert {("sim.grid_size", "int"), ("agent.sac.lr", "float"), ("sim.gaps", "list"), ("block_caps", "list"),
            ("frictions", "list"), ("agent.network.view_radius", "null"), ("agent.network.view_radius", "int"),
            ("reward_model.ensemble_size", "null"), ("final_eval.x.frictions", "list"), ("train.total_frames", "int"),
            ("final_train.total_episodes", "int"), ("reward_model.trainer.epochs", "int")} <= keys
    assert "query.ensemble_size" not in names
    assert not any(n.startswith("hydra.") for n in names)
    # Not numbers: a string, a flag, a string somewhere (target_lower_bound is a number in every source here).
    assert not names & {"device", "sim.cache", "agent.sac.loss_function", "name", "reward_model.model.normalisation"}
    assert ("agent.sac.target_lower_bound", "float") in keys and ("reward_model.trainer.outcome_lr", "null") in keys


@pytest.mark.timeout(600)
@settings(max_examples=200, deadline=None, suppress_health_check=list(HealthCheck), database=None)
@given(data=st.data())
def test_a_bad_value_of_any_numeric_key_is_refused_naming_it_or_is_harmless(data):
    entry_point, overrides, key, _ = data.draw(st.sampled_from(numeric_keys()), label="key")
    event(outcome(entry_point, overrides, key, data.draw(BAD_VALUES, label="value")))


# ---------------------------------------------------------------------------------------------- end to end

LIMIT = 150  # seconds a run with an accepted value may take (TINY: under a minute) before it is stopped by SIGTERM


def _running_runs(uri: str) -> list[str]:
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    experiments = [e.experiment_id for e in client.search_experiments()]
    runs = client.search_runs(experiments) if experiments else []
    return [r.info.run_id for r in runs if r.info.status == "RUNNING"]


@pytest.mark.slow
@pytest.mark.timeout(8 * (LIMIT + 200))
@settings(max_examples=8, deadline=None, suppress_health_check=list(HealthCheck), database=None)
@given(data=st.data())
def test_launch_rlhf_refuses_a_bad_value_in_one_line_or_runs_and_leaves_no_run_running(data):
    """The real entry point, TINY, with one bad value of a key of its default config: it exits with status 2 and
    a last line ``error: <key>=…`` (no traceback), or Hydra refuses the override while composing (status 1, its
    message naming the key, as in-process), or the job runs (status 0; a value that makes it long is stopped by
    SIGTERM after :data:`LIMIT` seconds). Whichever, no MLflow run is left RUNNING."""
    keys = [key for entry_point, overrides, key, _ in numeric_keys() if (entry_point, overrides) == ("rlhf", ())]
    key = data.draw(st.sampled_from(keys), label="key")
    text = data.draw(BAD_VALUES, label="value")
    overrides = [*TINY, f"{key}={text}"]  # the drawn value replaces debug's, where it sets the key
    names = {key} | aliases("rlhf", (), key)
    with tempfile.TemporaryDirectory(prefix="rlhf-bad-value-") as folder:
        uri = f"sqlite:///{Path(folder) / 'mlflow.db'}"
        env = dict(os.environ, MLFLOW_TRACKING_URI=uri, MLFLOW_DISABLE_TELEMETRY="true", MLFLOW_LOGGING_LEVEL="WARNING")
        job = subprocess.Popen([sys.executable, str(ROOT / "launch" / "rlhf.py"), *overrides], cwd=folder, env=env,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            _, err = job.communicate(timeout=LIMIT)
            stopped = False
        except subprocess.TimeoutExpired:  # an accepted value that makes a long run (rlhf.policy_episodes=1000000)
            job.terminate()
            _, err = job.communicate(timeout=120)
            stopped = True
        last = (err.strip().splitlines() or [""])[-1]
        said = f"{key}={text}: exit status {job.returncode}: {err[-3000:]}"
        event(f"stopped after {LIMIT} s" if stopped else f"exit status {job.returncode}")
        if not stopped:
            assert "Traceback" not in err, said
            if job.returncode == 2:
                assert last.startswith("error: ") and any(n in last for n in names), said
            elif job.returncode == 1:  # Hydra's refusal of a structured config's type, as in property A
                assert isinstance(composed("rlhf", tuple(overrides)), ComposeError) and key in err, said
                assert not (Path(folder) / "mlflow.db").exists(), said
            else:
                assert job.returncode == 0, said
        if (Path(folder) / "mlflow.db").exists():
            assert not _running_runs(uri), f"{key}={text}: a run was left RUNNING"
