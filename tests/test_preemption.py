"""Pre-emption that resumes: the training loops' stop hook (``should_stop``: forward RL, RLHF mid-round) and the
pre-emption decisions of ``bridge/cluster/preemption.py``, in-process, without a cluster.
"""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

import pytest

from composing import compose

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
TRAIN_TINY = [
    "+debug=train",
    "agent.sac.updates_per_step=0.25",  # 8 updates a batch of 32: the stop tests below count calls with it
    "final_eval.report.episodes_per_gap=2", "~final_eval.sampled",
]
RLHF_TINY = ["+debug=rlhf", "~final_eval.sampled"]


class StopAfter:
    """A ``should_stop`` that answers True from its ``n``-th call on (once armed)."""

    def __init__(self, n: int, armed: bool = True):
        self.n, self.armed, self.calls = n, armed, 0

    def __call__(self) -> bool:
        if self.armed:
            self.calls += 1
        return self.armed and self.calls >= self.n


class Recorder:
    """A tracker that keeps every metric (name → [(step, value)])."""

    def __init__(self):
        self.metrics = {}

    def log_metrics(self, metrics, step):
        for name, value in metrics.items():
            self.metrics.setdefault(name, []).append((step, value))

    def flush(self):
        pass


# ---------------------------------------------------------------------------------------------- the stop hook

def forward_trainer(tmp_path, should_stop=None):
    from bridge.agents.training import ForwardTrainer, TrainConfig
    from bridge.envs import make_reward
    from bridge.experiment import make_agent, make_env_factory, task_settings

    cfg = compose("train", *TRAIN_TINY)
    make_env, reward = make_env_factory(cfg), make_reward(cfg.reward)
    train_cfg = TrainConfig(**{**cfg.train, "total_frames": 256, "eval_every": 0, "checkpoint_every": 10**9,
                               "stop_at_success": None})
    return ForwardTrainer(make_agent(cfg), lambda seed: make_env(seed, reward), train_cfg, task_settings(cfg.sim),
                          checkpoint_path=tmp_path / "checkpoint", should_stop=should_stop)


def test_a_stopped_forward_run_checkpoints_between_updates_and_resumes_to_the_same_counts(tmp_path):
    import torch

    from bridge.agents.training import TrainingStopped

    torch.manual_seed(0)
    whole = forward_trainer(tmp_path / "whole")
    whole.run(evaluate_at_end=False)

    torch.manual_seed(0)
    stop = StopAfter(12)  # one call per batch, one per SAC update: this lands between two updates of a batch
    first = forward_trainer(tmp_path / "stopped", should_stop=stop)
    with pytest.raises(TrainingStopped, match=r"training stopped on request at \d+ transitions") as stopped:
        first.run(evaluate_at_end=False)
    frames, updates = stopped.value.progress.frames, first.agent.num_updates
    assert 0 < frames < 256 and first.progress.pending_updates >= 1  # the batch's remaining updates are owed
    saved = torch.load(tmp_path / "stopped" / "checkpoint" / "checkpoint.pt", weights_only=False)
    assert saved["progress"]["frames"] == frames and saved["agent"]["num_updates"] == updates

    resumed = forward_trainer(tmp_path / "stopped")
    assert resumed.load_checkpoint() and resumed.progress.frames == frames
    resumed.run(evaluate_at_end=False)
    assert resumed.progress.frames == whole.progress.frames == 256
    assert resumed.agent.num_updates == whole.agent.num_updates  # no update lost or doubled by the stop


def rlhf_loop(run_dir, tracker, should_stop=None, on_round=None, overrides=()):
    from hydra.utils import instantiate

    from bridge.experiment import (ensemble_size, make_agent, make_ensemble, make_env_factory, make_loop_config,
                                   make_reward_trainer, task_settings)
    from bridge.rlhf.loop import RLHFLoop

    cfg = compose("rlhf", *RLHF_TINY, *overrides)  # as launch/rlhf.py builds its loop
    query = instantiate(cfg.query)
    reward = make_reward_trainer(cfg, make_ensemble(cfg, ensemble_size(cfg, query)))
    return RLHFLoop(make_agent(cfg), reward, query, instantiate(cfg.feedback), instantiate(cfg.schedule),
                    make_env_factory(cfg), make_loop_config(cfg), task_settings(cfg.sim), run_dir, tracker=tracker,
                    seed=0, on_round=on_round, should_stop=should_stop)


def test_a_stopped_rlhf_round_is_checkpointed_mid_round_and_continues_without_asking_again(tmp_path):
    import torch

    from bridge.agents.training import TrainingStopped

    # Armed once round 0 is over, the second call is the first batch of round 1's policy improvement (the
    # first is the check between rounds): round 1 has asked and fitted, its SAC training has begun.
    stop = StopAfter(2, armed=False)
    first = rlhf_loop(tmp_path, Recorder(), should_stop=stop, on_round=lambda k, m, a: setattr(stop, "armed", True))
    with pytest.raises(TrainingStopped):
        first.run()
    loop_state = torch.load(tmp_path / "checkpoint" / "checkpoint.pt", weights_only=False)["loop"]
    assert loop_state["next_round"] == 1 and loop_state["stopped"]["stage"] == 1
    asked = len(first.preferences)
    assert asked == sum(first.counts[:2])  # round 1's comparisons are logged already

    tracker, rounds = Recorder(), []
    resumed = rlhf_loop(tmp_path, tracker, on_round=lambda k, metrics, answered: rounds.append((k, len(answered))))
    assert resumed.load_checkpoint() and resumed.state.stopped["stage"] == 1
    resumed.run()
    assert rounds == [(1, first.counts[1]), (2, first.counts[2])]  # round 1 finished with its own answers
    assert len(resumed.preferences) == sum(first.counts)  # nothing asked twice
    assert [step for step, _ in tracker.metrics["reward/loss"]] == [1, 2]
    assert resumed.state.finished and resumed.state.stopped is None
    assert resumed.state.episodes >= 12 * 4  # three rounds and the final training, 12 episodes at least each


def test_an_rlhf_run_killed_in_its_final_training_resumes_from_that_training_s_last_checkpoint(tmp_path):
    overrides = ["final_train.total_episodes=60", "final_train.checkpoint_every=64",  # 64 transitions: every batch
                 "rlhf.checkpoint_every=64"]

    class Killed(Exception):
        pass

    def crash_after_a_final_checkpoint():  # dies like a killed process: no stop, no checkpoint of its own
        if first.state.stopped is not None and first.state.stopped["stage"] == len(first.counts):
            raise Killed
        return False

    first = rlhf_loop(tmp_path, Recorder(), should_stop=crash_after_a_final_checkpoint, overrides=overrides)
    with pytest.raises(Killed):
        first.run()
    before = first.state.episodes  # the rounds' episodes: the final training's are added when it ends
    frames_before = first.state.frames

    tracker = Recorder()
    resumed = rlhf_loop(tmp_path, tracker, overrides=overrides)
    assert resumed.load_checkpoint() and resumed.state.next_round == len(resumed.counts)
    saved = resumed.state.stopped["progress"]
    assert resumed.state.stopped["stage"] == len(resumed.counts) and saved["frames"] >= 64 and saved["episodes"] > 0
    resumed.run()
    first_batch = min(step for step, _ in tracker.metrics["train/updates"])
    assert first_batch == frames_before + saved["frames"] + 64  # its first batch follows the saved ones
    final_episodes = resumed.state.episodes - before
    assert resumed.state.finished and resumed.state.stopped is None
    assert 60 <= final_episodes < 60 + 64  # its budget spent once (≤ 64 episodes a batch of 64 transitions)


# ---------------------------------------------------------------------------------------------- pre-emption

class FakeRequeuer:
    """submitit's SignalHandler as finish_job uses it."""

    def __init__(self):
        self.calls = []

    def checkpoint_and_try_requeue(self, signum):
        self.calls.append(signum)
        sys.exit(-1)


class FakeRun:
    run_id = "run-1"

    def __init__(self):
        self.tags, self.status, self.flushed = {}, None, False

    def set_tags(self, tags):
        self.tags.update(tags)

    def flush(self):
        self.flushed = True

    def finish(self, status="FINISHED"):
        self.status = status


@pytest.fixture
def job_preemption(monkeypatch):
    """A Preemption as ``install`` makes in a Slurm job (restart 0), with ``scontrol`` answers to set."""
    from bridge.cluster import preemption

    answers = {}
    monkeypatch.setattr(preemption, "slurm_job_state", lambda job_id=None: dict(answers))
    monkeypatch.delenv("SLURM_RESTART_COUNT", raising=False)
    current = preemption.Preemption(FakeRequeuer())
    monkeypatch.setattr(preemption, "_current", current)
    return current, answers


@pytest.mark.parametrize("signum,job,outcome,status", [
    (signal.SIGUSR2, {}, "requeue", None),  # submitit's warning before the time limit
    (signal.SIGTERM, {"JobState": "RUNNING", "Restarts": "0"}, "requeue", None),  # scancel --signal=TERM
    (signal.SIGTERM, {"JobState": "COMPLETING", "Restarts": "1"}, "requeued by Slurm", None),  # scontrol requeue
    (signal.SIGTERM, {"JobState": "COMPLETING", "Restarts": "0"}, "ended by Slurm", "KILLED"),  # scancel
])
def test_a_stop_signal_is_a_flag_and_the_stop_decides_on_requeueing(job_preemption, signum, job, outcome, status):
    from bridge.cluster import preemption

    current, answers = job_preemption
    answers.update(job)
    assert not preemption.stop_requested()
    current.request(signum)
    current.request(signal.SIGTERM)  # a second signal changes nothing
    assert preemption.stop_requested() and current.signal == signum
    run = FakeRun()
    preemption.stopped(run, "96 transitions")
    assert current.outcome == outcome and run.status == status
    assert run.tags["preempted"] == f"{signal.Signals(signum).name} at 96 transitions: {outcome}"
    if outcome == "ended by Slurm":
        with pytest.raises(RuntimeError, match=r"Slurm ended job .* after it checkpointed at 96 transitions; it was "
                                               r"not requeued: rerun the sweep"):
            preemption.finish_job()
    else:
        with pytest.raises(SystemExit):  # no result: the launching process waits for the requeued job
            preemption.finish_job()
        assert current.requeuer.calls == ([signum] if outcome == "requeue" else [])


def test_a_signal_inside_a_sac_update_stops_the_training_at_the_next_safe_point(job_preemption, tmp_path):
    from bridge.agents.training import TrainingStopped
    from bridge.cluster import preemption

    current, _ = job_preemption
    trainer = forward_trainer(tmp_path, should_stop=preemption.stop_requested)
    landed = []

    def signal_inside(module, args):  # deep in torchrl's loss, where submitit's SystemExit used to land
        if module.training and not landed:
            landed.append(trainer.agent.num_updates)
            os.kill(os.getpid(), signal.SIGUSR2)

    for module in trainer.agent.loss.modules():
        module.register_forward_pre_hook(signal_inside)
    previous = signal.signal(signal.SIGUSR2, current.request)
    try:
        with pytest.raises(TrainingStopped):
            trainer.run(evaluate_at_end=False)
    finally:
        signal.signal(signal.SIGUSR2, previous)
    assert current.signal == signal.SIGUSR2 and landed == [0]
    assert trainer.agent.num_updates == 1  # the update it landed in finished; the next one never began
    assert (tmp_path / "checkpoint" / "checkpoint.pt").exists()


def test_a_stop_without_a_signal_is_an_error_and_a_job_that_was_not_stopped_finishes(job_preemption):
    from bridge.cluster import preemption

    with pytest.raises(RuntimeError, match="the training stopped on request, but this job received no stop signal"):
        preemption.stopped(FakeRun(), "round 1")
    preemption.finish_job()  # the job returned normally: nothing to do


