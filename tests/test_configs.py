"""The config surface: every group of ``conf/`` is a structured config (bridge/configs.py), so a misspelt key in a
preset fails when Hydra composes, naming the key; every option and preset composes; one key sets the number of
reward models; the final training's keys are forward RL's."""

import dataclasses
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from bridge.rlhf.reward_training import RewardTraining
from composing import job

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
ENTRY_POINTS = ("rlhf", "train", "reward_only")  # the primary configs whose groups are checked here

# Every group (and settings block) with a key misspelt in it: (entry point, the block's path, the misspelling).
MISSPELT = [
    ("rlhf", "sim", "fricton"),
    ("rlhf", "agent", "nmae"),
    ("rlhf", "agent.network", "chanels"),
    ("rlhf", "agent.sac", "gama"),
    ("rlhf", "reward_model", "ensemble_sise"),
    ("rlhf", "reward_model.model", "normalisaton"),
    ("rlhf", "reward_model.trainer", "epocs"),
    ("rlhf", "query", "oversamplng"),
    ("rlhf", "feedback", "mistak"),
    ("rlhf", "final_eval.report", "episodes_per_gapp"),  # conf/eval/, a protocol under final_eval.<name>
    ("rlhf", "final_eval.sampled", "episode_per_gap"),
    ("rlhf", "schedule", "total_querys"),
    ("rlhf", "rlhf", "policy_episodez"),
    ("rlhf", "final_train", "total_episode"),
    ("rlhf", "mlflow", "experimnt"),
    ("train", "train", "total_framez"),
    ("train", "sim", "gapz"),
    ("train", "agent.sac", "warmpu"),
    ("train", "final_eval.report", "episodes_per_gapp"),
    ("train", "mlflow", "tracking_url"),
    ("reward_only", "reward_only", "budget"),
    ("reward_only", "pool", "random_episode"),
    ("reward_only", "query", "oversamplng"),
]


def message_chain(error: BaseException) -> str:
    """The error's message and its causes' (Hydra wraps OmegaConf's error, which names the key)."""
    chain = []
    while error is not None:
        chain.append(str(error))
        error = error.__cause__ or error.__context__
    return "\n".join(chain)


@pytest.mark.parametrize("entry_point, block, typo", MISSPELT, ids=[f"{e}:{b}.{t}" for e, b, t in MISSPELT])
def test_a_misspelt_key_in_a_preset_fails_when_hydra_composes_naming_the_key(tmp_path, compose, entry_point, block,
                                                                              typo):
    from hydra.errors import ConfigCompositionException

    preset = OmegaConf.create({})
    OmegaConf.update(preset, f"{block}.{typo}", 1, force_add=True)
    (tmp_path / "experiment").mkdir()
    (tmp_path / "experiment" / "typo.yaml").write_text("# @package _global_\n" + OmegaConf.to_yaml(preset))
    with pytest.raises(ConfigCompositionException) as caught:
        compose(entry_point, f"hydra.searchpath=[file://{tmp_path}]", "+experiment=typo")
    chain = message_chain(caught.value)
    assert f"'{typo}'" in chain and f"{block}.{typo}" in chain, chain


def test_a_preset_with_right_keys_composes_from_the_same_search_path(tmp_path, compose):
    """The misspelt presets above fail for their key, not for where they are: spelt right, the same file composes."""
    (tmp_path / "experiment").mkdir()
    (tmp_path / "experiment" / "right.yaml").write_text(
        "# @package _global_\nsim:\n  friction: 0.5\nreward_model:\n  trainer:\n    epochs: 7\n"
        "final_train:\n  total_episodes: 9\n")
    cfg = compose("rlhf", f"hydra.searchpath=[file://{tmp_path}]", "+experiment=right")
    assert (cfg.sim.friction, cfg.reward_model.trainer.epochs, cfg.final_train.total_episodes) == (0.5, 7, 9)


def entry_points_of(group: str) -> list[str]:
    """The primary configs whose defaults list selects ``group`` (``eval`` for ``eval@final_eval.report``)."""
    found = []
    for entry_point in ENTRY_POINTS:
        for item in OmegaConf.load(CONF / f"{entry_point}.yaml").defaults:
            if not isinstance(item, str) and any(k.split("@", 1)[0] == group for k in item):
                found.append(entry_point)
                break
    return found


def group_choices() -> list[tuple[str, str, str]]:
    """``(entry point, group, option)`` of every option of every group of ``conf/``, in each entry point that
    selects the group; ``debug`` in the entry point it is named after; ``strategy`` (added, ``+strategy=``) in
    both that select a query strategy; ``suite`` (added, ``+suite=``) and Hydra's launchers in all."""
    found = []
    for folder in sorted(p for p in CONF.iterdir() if p.is_dir() and p.name not in ("hydra", "experiment")):
        for option in sorted(folder.glob("*.yaml")):
            users = {"debug": [option.stem], "strategy": entry_points_of("query"), "suite": list(ENTRY_POINTS)}.get(
                folder.name, entry_points_of(folder.name))
            assert users, f"conf/{folder.name}/ is selected by none of {', '.join(ENTRY_POINTS)}"
            found += [(entry_point, folder.name, option.stem) for entry_point in users]
    for option in sorted((CONF / "hydra" / "launcher").glob("*.yaml")):
        found += [(entry_point, "hydra/launcher", option.stem) for entry_point in ENTRY_POINTS]
    return found


def choice_override(group: str, option: str) -> str:
    return {"eval": f"+eval@final_eval.x={option}", "debug": f"+debug={option}",
            "strategy": f"+strategy={option}", "suite": f"+suite={option}"}.get(group, f"{group}={option}")


@pytest.mark.parametrize("entry_point, group, option", group_choices())
def test_every_option_of_every_group_composes(compose, entry_point, group, option):
    cfg = compose(entry_point, choice_override(group, option), hydra=True)
    choices = cfg.hydra.runtime.choices
    assert choices.get("eval@final_eval.x" if group == "eval" else group) == option
    OmegaConf.to_container(job(cfg), resolve=True)  # every interpolation of the job's config resolves


def presets() -> list[tuple[str, str]]:
    """``(preset, entry point)``: its ``entry_point`` key's, or rlhf for a preset that names none."""
    return [(path.stem, OmegaConf.load(path).get("entry_point") or "rlhf")
            for path in sorted((CONF / "experiment").glob("*.yaml"))]


@pytest.mark.parametrize("preset, entry_point", presets())
def test_every_preset_composes_for_its_entry_point(compose, preset, entry_point):
    cfg = compose(entry_point, f"+experiment={preset}", hydra=True)
    assert cfg.hydra.runtime.choices.experiment == preset
    OmegaConf.to_container(job(cfg), resolve=True)
    shrunk = compose(entry_point, f"+experiment={preset}", debug=True)  # +debug after the preset: it shrinks it
    assert shrunk.envs == 4 and shrunk.progress is False and list(shrunk.sim.gaps) == [1, 2]


def test_the_report_rows_of_the_annex_are_the_report_preset_with_a_group_choice(compose):
    assert not (CONF / "experiment" / "report_cnn.yaml").exists()
    assert not (CONF / "experiment" / "report_disagreement.yaml").exists()
    assert not (CONF / "experiment" / "report_table2.yaml").exists()
    cnn = compose("rlhf", "+experiment=report", "reward_model=cnn_report", hydra=True)
    assert cnn.reward_model.model._target_.endswith("CNNRewardModel") and cnn.reward_model.model.network.channels == 64
    disagreement = compose("rlhf", "+experiment=report", "query=disagreement", hydra=True)
    assert disagreement.query._target_.endswith("DisagreementQuery") and disagreement.agent.name == "paper"
    linear = compose("rlhf", "reward_model=linear_report")
    assert (linear.reward_model.trainer.optimizer, linear.reward_model.trainer.lr) == ("nadam", 1e-4)
    assert linear.reward_model.trainer.batch_size == 1  # a step per pair, as the report's code


def test_a_composed_config_shows_every_key_of_its_schemas(compose):
    cfg = compose("rlhf")
    assert "view_radius" in cfg.agent.network and cfg.agent.network.view_radius is None
    assert "norm" in cfg.reward_model.model and "theta" in cfg.feedback
    assert set(cfg.reward_model.trainer) == {f.name for f in dataclasses.fields(RewardTraining)}


def test_the_debug_presets_are_a_run_of_seconds(compose):
    rlhf = compose("rlhf", debug=True)
    assert (rlhf.schedule.total_queries, rlhf.schedule.rounds, rlhf.rlhf.policy_episodes) == (12, 3, 12)
    assert (rlhf.reward_model.trainer.epochs, rlhf.reward_model.trainer.batch_size) == (10, 4)
    assert (rlhf.final_train.total_episodes, rlhf.final_train.stop_at_success) == (12, None)
    train = compose("train", debug=True)
    assert (train.envs, train.train.frames_per_batch, train.agent.sac.warmup) == (4, 32, 64)
    assert compose("rlhf", "final_train.total_episodes=5", debug=True).final_train.total_episodes == 5  # a key wins


# ---------------------------------------------------------------------------------------------- ensemble size

@pytest.mark.parametrize("query, members", [("disagreement", 3), ("entropy", 3), ("info_gain", 3), ("random", 1),
                                            ("outcomes", 1)])
def test_a_null_ensemble_size_is_the_query_strategy_s_own(compose, query, members):
    from hydra.utils import instantiate

    from bridge.experiment import ensemble_size, make_ensemble

    cfg = compose("rlhf", f"query={query}")
    assert cfg.reward_model.ensemble_size is None
    assert len(make_ensemble(cfg, ensemble_size(cfg, instantiate(cfg.query))).members) == members
    two = compose("rlhf", f"query={query}", "reward_model.ensemble_size=2")
    assert ensemble_size(two, instantiate(two.query)) == 2


def test_one_reward_model_for_disagreement_is_refused_before_work_naming_reward_model_ensemble_size(compose):
    from bridge.checks import ConfigError, check_before_work

    cfg = job(compose("rlhf", "query=disagreement", "reward_model.ensemble_size=1", hydra=True))
    with pytest.raises(ConfigError) as caught:
        check_before_work(cfg, "rlhf")
    assert caught.value.key == "reward_model.ensemble_size"
    assert str(caught.value).startswith("reward_model.ensemble_size=1: allowed: ≥ 2") and "\n" not in str(caught.value)
    check_before_work(job(compose("rlhf", "query=random", "reward_model.ensemble_size=1", hydra=True)), "rlhf")


def test_query_ensemble_size_is_no_key_any_more(compose):
    from hydra.errors import HydraException

    with pytest.raises(HydraException, match="ensemble_size"):
        compose("rlhf", "query=disagreement", "query.ensemble_size=3")
    assert "ensemble_size" not in compose("rlhf", "query=disagreement").query


# ---------------------------------------------------------------------------------------------- final training

def test_the_final_trainings_keys_are_forward_rls(compose):
    from bridge.agents.training import TrainConfig
    from bridge.experiment import make_loop_config

    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    rlhf = compose("rlhf")
    assert fields == set(rlhf.final_train) == set(compose("train").train)
    assert make_loop_config(rlhf).final == TrainConfig(**rlhf.final_train)
    assert rlhf.final_train.total_frames is None and TrainConfig(**rlhf.final_train).frame_budget == 10**9
