"""RUNE's exploration bonus (bridge.rlhf.exploration): the policy is paid the ensemble's mean reward plus a decaying
β times the members' standard deviation; off (``rlhf.exploration_bonus=0``), the loop is unchanged bit for bit."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from bridge.agents.replay import make_replay_buffer, relabel_rewards, stored_rewards
from bridge.agents.training import TrainingStopped
from bridge.checks import ConfigError, check_before_work
from bridge.rlhf.exploration import ExplorationReward, check_ensemble, exploration_beta
from bridge.rlhf.loop_config import RLHFConfig
from bridge.rlhf.reward_models import CNNRewardModel, LinearRewardModel, RewardEnsemble
from bridge.sim import NUM_FEATURES
import composing
from composing import job

ROOT = Path(__file__).resolve().parents[1]
# A loop of about a second: +debug=rlhf (3 rounds of 12 episodes), three members, no exact judge.
TINY = ["+debug=rlhf", "rlhf.judge=false", "reward_model.ensemble_size=3"]
BONUS = ["rlhf.exploration_bonus=0.5", "rlhf.exploration_decay=1e-3"]  # β falls by a tenth every 105 transitions


def linear_ensemble(size: int = 3) -> RewardEnsemble:
    return RewardEnsemble([LinearRewardModel(seed=i, normalisation="none") for i in range(size)])


def member_rewards(ensemble: RewardEnsemble, features: torch.Tensor) -> np.ndarray:
    """Each member's w·φ, in numpy: ``(L, ...)``."""
    return np.stack([features.double().numpy() @ m.w.detach().double().numpy() for m in ensemble.members])


# ---------------------------------------------------------------------------------------------- the reward


def test_the_bonus_reward_is_the_members_mean_plus_beta_times_their_spread_and_the_mean_at_beta_0():
    ensemble = linear_ensemble(3)
    features = torch.randn(4, 5, NUM_FEATURES, generator=torch.Generator().manual_seed(1))
    members = member_rewards(ensemble, features)
    expected = members.mean(0) + 0.3 * members.std(0)  # numpy's std: ddof 0
    bonus = ExplorationReward(ensemble, 0.3)
    assert bonus(features).shape == (4, 5)
    np.testing.assert_allclose(bonus(features).detach().numpy(), expected, rtol=1e-5, atol=1e-5)
    assert (members.std(0) > 0.1).all()  # the members disagree: the bonus is not the mean
    assert torch.equal(ExplorationReward(ensemble, 0.0)(features), ensemble(features))

    beta = [0.3]  # a function of no argument is read at every call
    decaying = ExplorationReward(ensemble, lambda: beta[0])
    beta[0] = 0.0
    assert torch.equal(decaying(features), ensemble(features)) and decaying.beta == 0.0

    assert not bonus.needs_observations and bonus.device == torch.device("cpu")
    cnn = RewardEnsemble([CNNRewardModel(seed=i, network={"conv_layers": 1, "channels": 2, "fc_layers": 1,
                                                         "fc_width": 4}) for i in range(2)])
    assert ExplorationReward(cnn, 0.1).needs_observations


def test_beta_decays_as_beta_0_times_one_less_rho_to_the_transitions():
    for t in (0, 1, 10, 1000, 123_456):
        assert exploration_beta(0.5, 1e-4, t) == pytest.approx(0.5 * (1 - 1e-4) ** t, rel=1e-12)
    assert exploration_beta(0.5, 1e-4, 0) == 0.5 and exploration_beta(0.5, 0.0, 10**6) == 0.5
    assert exploration_beta(0.05, 1e-4, 6931) == pytest.approx(0.025, rel=1e-4)  # halved after ln 2 / ρ
    betas = [exploration_beta(0.1, 1e-3, t) for t in range(0, 5000, 500)]
    assert all(a > b for a, b in zip(betas, betas[1:]))
    assert exploration_beta(0.0, 1e-4, 10) == 0.0


# ---------------------------------------------------------------------------------------------- the loop


class Recorder:
    """A tracker that keeps every metric (name → [(step, value)])."""

    def __init__(self):
        self.metrics = {}

    def log_metrics(self, metrics, step):
        for name, value in metrics.items():
            self.metrics.setdefault(name, []).append((step, value))

    def flush(self):
        pass


def tiny_loop(run_dir, *overrides, without_keys=False, should_stop=None, on_round=None):
    """The loop launch/rlhf.py builds from ``conf/rlhf.yaml`` with :data:`TINY` and ``overrides``;
    ``without_keys``: its RLHFConfig built from an ``rlhf`` block without the exploration keys. The environments
    it makes record the reward they are paid by (``loop.paid_by``), the agent the reward it relabels its buffer
    with (``loop.relabelled_by``), the query strategy the ensemble it scores (``loop.scored``) and the policy's
    reward the β of each call (``loop.betas``)."""
    from hydra.utils import instantiate

    from bridge.agents.training import TrainConfig
    from bridge.experiment import (ensemble_size, make_agent, make_ensemble, make_env_factory, make_loop_config,
                                   make_reward_trainer, task_settings)
    from bridge.rlhf.loop import RLHFLoop

    cfg = composing.compose("rlhf", *TINY, *overrides)
    torch.manual_seed(cfg.seed)  # as launch/rlhf.py, before the networks are drawn
    query = instantiate(cfg.query)
    reward = make_reward_trainer(cfg, make_ensemble(cfg, ensemble_size(cfg, query)))
    if without_keys:
        block = {k: v for k, v in cfg.rlhf.items() if not k.startswith("exploration_")}
        assert len(block) == len(cfg.rlhf) - 2
        loop_cfg = RLHFConfig(**block, final=TrainConfig(**cfg.final_train))
    else:
        loop_cfg = make_loop_config(cfg)
    paid_by, scored, make_env, select = [], [], make_env_factory(cfg), query.select

    def recording_env(seed, reward):
        paid_by.append(reward)
        return make_env(seed, reward)

    def recording_select(episodes, n, ensemble, *args):
        scored.append(ensemble)
        return select(episodes, n, ensemble, *args)

    query.select = recording_select
    loop = RLHFLoop(make_agent(cfg), reward, query, instantiate(cfg.feedback), instantiate(cfg.schedule),
                    recording_env, loop_cfg, task_settings(cfg.sim), run_dir, tracker=Recorder(), seed=0,
                    on_round=on_round, should_stop=should_stop)
    loop.paid_by, loop.scored, loop.betas, loop.relabelled_by = paid_by, scored, [], []
    relabel = loop.agent.relabel

    def recording_relabel(reward, *args):
        loop.relabelled_by.append(reward)
        return relabel(reward, *args)

    loop.agent.relabel = recording_relabel
    if loop.exploration is not None:  # the β of every call of the policy's reward (steps and relabellings)
        forward = loop.exploration.forward

        def recording_forward(*args):
            loop.betas.append(loop.exploration.beta)
            return forward(*args)

        loop.exploration.forward = recording_forward
    return loop


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """Tiny networks: a second thread only contends (a tiny loop takes a second on one, ten or more on two of a
    busy machine's cores)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Finished tiny runs, built once: ``default`` (no exploration key at all), ``off`` (bonus 0, another decay)
    and ``on`` (:data:`BONUS`)."""
    made = {}
    for name, overrides, without_keys in (("default", [], True),
                                          ("off", ["rlhf.exploration_bonus=0", "rlhf.exploration_decay=0.5"], False),
                                          ("on", BONUS, False)):
        loop = tiny_loop(tmp_path_factory.mktemp(name), *overrides, without_keys=without_keys)
        loop.run()
        made[name] = loop
    return made


def state(loop) -> dict[str, torch.Tensor]:
    """Everything the loop trained: the actor, the critic, the reward models and the replay buffer's rewards."""
    tensors = {f"actor.{k}": v for k, v in loop.agent.actor.state_dict().items()}
    tensors.update({f"critic.{k}": v for k, v in loop.agent.loss.state_dict().items()})
    tensors.update({f"ensemble.{k}": v for k, v in loop.ensemble.state_dict().items()})
    tensors["buffer.rewards"] = stored_rewards(loop.agent.buffer).clone()
    return tensors


def test_with_the_bonus_the_policy_is_paid_mean_plus_decaying_spread_and_trains_something_else(runs):
    on, off = runs["on"], runs["off"]
    metrics = on.tracker.metrics
    betas = metrics["policy/exploration_beta"]
    frames = dict(metrics["policy/frames"])
    assert [step for step, _ in betas] == [0, 1, 2]
    assert all(a > b for (_, a), (_, b) in zip(betas, betas[1:]))  # decreasing across rounds
    for step, beta in betas:
        assert beta == pytest.approx(0.5 * (1 - 1e-3) ** frames[step], rel=1e-12)
    (_, final), = metrics["final/exploration_beta"]
    assert final == pytest.approx(0.5 * (1 - 1e-3) ** on.state.frames, rel=1e-12) and final < betas[-1][1]

    # The environments pay RUNE's reward, at the β of the transitions so far (decaying batch by batch, within
    # a round too); the queries score the mean.
    assert on.paid_by and all(isinstance(r, ExplorationReward) and r.ensemble is on.ensemble for r in on.paid_by)
    assert on.paid_by[0].beta == on.exploration_beta == final
    assert on.betas[0] == 0.5 and all(a >= b for a, b in zip(on.betas, on.betas[1:]))
    assert len(set(on.betas)) > len(betas) + 1  # more values than the rounds' and the final training's starts
    assert on.betas[-1] == exploration_beta(0.5, 1e-3, on.state.frames - 64)  # the last batch of 64 transitions
    assert len(on.relabelled_by) == 3 and all(r is on.exploration for r in on.relabelled_by + on.paid_by)
    assert all(r is on.ensemble for r in on.scored)
    assert len(off.relabelled_by) == 3 and all(r is off.ensemble for r in off.paid_by + off.scored + off.relabelled_by)
    assert "policy/exploration_beta" not in off.tracker.metrics and "final/exploration_beta" not in off.tracker.metrics

    # A relabelling pays every stored transition mean + β·std of the members, read off its features (on a copy of
    # the buffer: the run's is compared below and by the resumption's test).
    buffer = make_replay_buffer(5000, 16)
    buffer.extend(on.agent.buffer.storage._storage[: len(on.agent.buffer)].clone())
    with torch.no_grad():  # as SACAgent.relabel
        relabel_rewards(buffer, ExplorationReward(on.ensemble, final))
    members = member_rewards(on.ensemble, buffer.storage._storage.get(("next", "features"))[: len(buffer)])
    np.testing.assert_allclose(stored_rewards(buffer).reshape(-1).numpy(), members.mean(0) + final * members.std(0),
                               rtol=1e-5, atol=1e-5)
    assert (members.std(0) > 1e-3).any()

    trained_on, trained_off = state(on), state(off)
    assert any(not torch.equal(trained_on[k], trained_off[k]) for k in trained_on if k.startswith("actor."))


def test_with_bonus_0_the_run_is_bit_for_bit_the_run_without_the_keys(runs):
    default, off = runs["default"], runs["off"]
    assert default.cfg.exploration_bonus == 0.0 and default.cfg.exploration_decay == 1e-4  # the defaults
    assert off.exploration is None and off.policy_reward is off.ensemble
    a, b = state(default), state(off)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert default.state == off.state
    timings = ("time/", "train/frames_per_second")
    measured = [{k: v for k, v in loop.tracker.metrics.items() if not k.startswith(timings)} for loop in (default, off)]
    assert measured[0] == measured[1]
    assert [(c.first.directions, c.second.directions, c.label) for c in default.preferences.comparisons] == \
        [(c.first.directions, c.second.directions, c.label) for c in off.preferences.comparisons]


def test_a_run_resumed_with_the_bonus_goes_on_with_the_same_beta(runs, tmp_path):
    """β depends on checkpointed counts only: a run killed after round 0 resumes into the uninterrupted run, and
    a run stopped inside a round's SAC training resumes it at the β it stopped at."""
    killed = tiny_loop(tmp_path / "killed", *BONUS)
    killed.run_round(0)
    resumed = tiny_loop(tmp_path / "killed", *BONUS)
    assert resumed.load_checkpoint() and resumed.state.next_round == 1
    resumed.run()
    uninterrupted = runs["on"]
    logged = uninterrupted.tracker.metrics
    assert resumed.tracker.metrics["policy/exploration_beta"] == logged["policy/exploration_beta"][1:]
    assert resumed.tracker.metrics["final/exploration_beta"] == logged["final/exploration_beta"]
    assert resumed.betas == uninterrupted.betas[len(killed.betas):]  # every reward call of rounds 1, 2 and the final
    a, b = state(resumed), state(uninterrupted)
    assert all(torch.equal(a[k], b[k]) for k in a)

    class StopInRound1:  # armed once round 0 is over: stops after the first batch of round 1's SAC training
        armed, calls = False, 0

        def __call__(self):
            self.calls += self.armed
            return self.calls >= 2

    stop = StopInRound1()
    stopped = tiny_loop(tmp_path / "stopped", *BONUS, should_stop=stop,
                        on_round=lambda k, m, a: setattr(stop, "armed", True))
    with pytest.raises(TrainingStopped) as caught:
        stopped.run()
    at_stop = stopped.state.frames + caught.value.progress.frames  # its next batch's transitions
    assert stopped.state.frames > 0 and caught.value.progress.frames > 0
    again = tiny_loop(tmp_path / "stopped", *BONUS)
    assert again.load_checkpoint() and again.state.stopped["stage"] == 1
    again.run()
    assert again.betas[0] == exploration_beta(0.5, 1e-3, at_stop) < stopped.betas[-1]
    assert all(a >= b for a, b in zip(again.betas, again.betas[1:])) and again.betas[-1] < again.betas[0]


# ---------------------------------------------------------------------------------------------- refusals


@pytest.mark.parametrize("overrides, shown", [
    (["reward_model.ensemble_size=1", "rlhf.exploration_bonus=0.1"], "reward_model.ensemble_size=1: "),
    (["rlhf.exploration_bonus=0.1"], "reward_model.ensemble_size=null (1 reward model): "),  # query=random's own
])
def test_a_bonus_on_one_reward_model_is_refused_in_one_line_before_any_work(overrides, shown, compose):
    with pytest.raises(ConfigError) as caught:
        check_before_work(job(compose("rlhf", *overrides, hydra=True)), "rlhf")
    error = caught.value
    assert error.key == "reward_model.ensemble_size" and str(error).startswith(shown) and "\n" not in str(error)
    assert "rlhf.exploration_bonus=0.1" in str(error) and "≥ 2" in str(error)
    check_before_work(job(compose("rlhf", *overrides[:-1], "rlhf.exploration_bonus=0", hydra=True)), "rlhf")
    check_before_work(job(compose("rlhf", "reward_model.ensemble_size=2", "rlhf.exploration_bonus=0.1", hydra=True)),
                      "rlhf")
    check_before_work(job(compose("rlhf", "query=disagreement", "rlhf.exploration_bonus=0.1", hydra=True)), "rlhf")


@pytest.mark.parametrize("key, value", [("rlhf.exploration_bonus", "-0.1"), ("rlhf.exploration_bonus", "nan"),
                                        ("rlhf.exploration_decay", "-1e-4"), ("rlhf.exploration_decay", "1.5")])
def test_a_negative_bonus_or_a_decay_outside_0_1_is_refused_naming_its_key(key, value, compose):
    with pytest.raises(ConfigError) as caught:
        check_before_work(job(compose("rlhf", "reward_model.ensemble_size=3", f"{key}={value}", hydra=True)), "rlhf")
    assert caught.value.key == key and "\n" not in str(caught.value)
    name = key.split(".")[1]
    with pytest.raises(ValueError, match=rf"^{key}="):
        RLHFConfig(**{name: float(value)})


def test_the_loop_itself_refuses_a_bonus_on_one_reward_model():
    with pytest.raises(ValueError, match=r"^reward_model\.ensemble_size=1: .*rlhf\.exploration_bonus=0\.2"):
        check_ensemble(0.2, 1)
    check_ensemble(0.0, 1), check_ensemble(0.2, 2)


@pytest.mark.slow
def test_launch_rlhf_refuses_a_bonus_on_one_reward_model_in_one_line_and_creates_no_run(tmp_path):
    store = tmp_path / "store"
    store.mkdir()
    env = dict(os.environ, MLFLOW_TRACKING_URI=f"sqlite:///{store / 'mlflow.db'}", MLFLOW_DISABLE_TELEMETRY="true")
    command = [sys.executable, str(ROOT / "launch" / "rlhf.py"), "+debug=rlhf", "rlhf.exploration_bonus=0.1"]
    out = subprocess.run(command, env=env, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    line = out.stderr.strip().splitlines()[-1]
    assert line.startswith("error: reward_model.ensemble_size=null") and "rlhf.exploration_bonus=0.1" in line
    assert not (store / "mlflow.db").exists()
