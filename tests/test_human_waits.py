"""Human feedback: the loop waits for the last answers before the final reward, counts the labels it used and
the queries that went unanswered, and says loudly when it used none.

A scripted labeller answers through the run's query store (as the web page records answers), in a thread.
"""

import logging
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch

from bridge.agents.networks import NetworkSpec
from bridge.agents.sac import SACAgent, SACConfig
from bridge.agents.training import TrainConfig, TrainingStopped
from bridge.envs import BridgeEnv
from bridge.feedback.store import QueryStore
from bridge.rlhf.teachers import HumanFeedback
from bridge.rlhf.loop import RLHFConfig, RLHFLoop
from bridge.rlhf.queries import RandomQuery
from bridge.rlhf.reward_models import LinearRewardModel, RewardEnsemble
from bridge.rlhf.reward_training import RewardTrainer, RewardTraining
from bridge.sim import TaskSettings
from bridge.sim.observation import NUM_PLANES

ROOT = Path(__file__).resolve().parents[1]
GAPS_1_2 = TaskSettings(gaps=(1, 2))
pytestmark = pytest.mark.timeout(300)


def human(run_dir, **settings):
    """The human source over ``run_dir``'s store, without its web page, polling often."""
    settings = {"max_pending": 20, "poll_seconds": 0.02, "serve": False, **settings}  # 20: conf/feedback/human.yaml
    return HumanFeedback(run_dir / "feedback" / "queries.sqlite", **settings)


def tiny_loop(run_dir, feedback, counts, tracker=None, should_stop=None):
    torch.manual_seed(0)
    agent = SACAgent(NUM_PLANES, 16, NetworkSpec(conv_layers=1, channels=4, fc_layers=1, fc_width=16, batch_norm=False),
                     SACConfig(batch_size=16, warmup=32, buffer_capacity=5000, updates_per_step=0.25))
    reward = RewardTrainer(RewardEnsemble([LinearRewardModel(seed=i) for i in range(2)]),
                           RewardTraining(lr=1e-2, epochs=5, batch_size=4))
    final = TrainConfig(total_frames=None, total_episodes=4, frames_per_batch=64, eval_every=0, eval_episodes=1,
                        checkpoint_every=10_000, stop_at_success=None)
    cfg = RLHFConfig(policy_episodes=4, final=final, eval_episodes=1, heldout_pairs=4)
    return RLHFLoop(agent, reward, RandomQuery(), feedback, counts,
                    lambda seed, reward: BridgeEnv(batch_size=(4,), settings=GAPS_1_2, reward=reward, seed=seed),
                    cfg, GAPS_1_2, run_dir=run_dir, tracker=tracker, seed=7, should_stop=should_stop)


class Labeller(threading.Thread):
    """Answers every pending query of the store at ``path``, one each ``delay`` seconds, once ``from_round``
    has queued its pairs; the ``not_sure`` query ids get "not sure", the others top and bottom in turn."""

    def __init__(self, path, delay=0.05, from_round=0, not_sure=()):
        super().__init__(daemon=True)
        self.path, self.delay, self.from_round, self.not_sure = path, delay, from_round, set(not_sure)
        self.stop, self.answered = threading.Event(), []

    def run(self):
        while not self.path.exists() and not self.stop.is_set():
            time.sleep(0.01)
        store = QueryStore(self.path)
        try:
            while not self.stop.is_set():
                latest = store.latest_round()
                query = store.next_pending() if latest is not None and latest >= self.from_round else None
                if query is None:
                    time.sleep(0.01)
                    continue
                time.sleep(self.delay)  # a person watches the two animations
                answer = "not_sure" if query.id in self.not_sure else ("top", "bottom")[len(self.answered) % 2]
                store.answer(query.id, answer, labeller="ada")
                self.answered.append(query.id)
        finally:
            store.close()

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.join(timeout=10)


def record_fits(loop, store_path):
    """Per reward fit: the comparisons it was given and the queries unanswered at that moment."""
    fits, fit, store = [], loop.reward.fit, QueryStore(store_path)

    def recorded(comparisons, *args, **kwargs):
        fits.append((len(comparisons), store.counts()["pending"]))
        return fit(comparisons, *args, **kwargs)

    loop.reward.fit = recorded
    return fits


def waiting_counts(caplog):
    """The pending counts the waits logged, in order."""
    return [int(m[1]) for r in caplog.records if r.name == "bridge.rlhf.teachers"
            and (m := re.search(r"waiting for answers, until .*?: (\d+) pending", r.getMessage()))]


def test_the_last_round_waits_for_every_answer_and_counts_the_labels(tmp_path, recorder, caplog):
    caplog.set_level(logging.INFO, logger="bridge.rlhf.teachers")
    feedback = human(tmp_path)  # max_pending 20: more than the run asks, so only the final wait waits
    loop = tiny_loop(tmp_path, feedback, [3, 3], tracker=recorder)
    fits = record_fits(loop, feedback.store.path)
    # The person starts once the last round has asked, and is slow: every answer comes after that round queued.
    with Labeller(feedback.store.path, from_round=1, not_sure={4}) as labeller:
        loop.run()
    feedback.close()
    assert sorted(labeller.answered) == [1, 2, 3, 4, 5, 6]
    assert fits == [(0, 3), (5, 0)]  # round 0 went on with its 3 pending; the final fit had every answer
    assert (loop.labels_used, loop.labels_missing) == (5, 0)  # "not sure" is answered, but no label
    assert {c.source for c in loop.preferences.comparisons} == {"human:ada"}
    assert {c.round for c in loop.preferences.comparisons} == {0, 1}
    final = [m for _, m in recorder.logged if "labels/used" in m]
    assert len(final) == 1 and (final[0]["labels/used"], final[0]["labels/missing"]) == (5, 0)
    reported = waiting_counts(caplog)  # the wait said how many were pending as answers came in (6 at most)
    assert 6 >= reported[0] > reported[-1] == 0 and reported == sorted(reported, reverse=True)
    assert "until every answer (the final reward's fit)" in caplog.text
    assert not [r for r in caplog.records if r.name.startswith("bridge") and r.levelno >= logging.WARNING]


def test_every_fit_waits_down_to_max_pending_and_the_final_one_for_all(tmp_path, recorder):
    feedback = human(tmp_path, max_pending=2)
    loop = tiny_loop(tmp_path, feedback, [4, 4, 4], tracker=recorder)
    fits = record_fits(loop, feedback.store.path)
    with Labeller(feedback.store.path, delay=0.1):
        loop.run()
    feedback.close()
    assert [pending <= 2 for _, pending in fits[:2]] == [True, True]
    assert fits[2] == (12, 0)
    assert (loop.labels_used, loop.labels_missing) == (12, 0)


def test_answers_that_never_come_are_counted_missing_after_the_wait_limit_and_no_labels_is_said(
        tmp_path, recorder, caplog):
    feedback = human(tmp_path, wait_seconds=0.3)
    loop = tiny_loop(tmp_path, feedback, [2, 2], tracker=recorder)
    started = time.monotonic()
    loop.run()
    feedback.close()
    assert time.monotonic() - started >= 0.3  # the last round waited, then gave up
    assert (loop.labels_used, loop.labels_missing) == (0, 4)
    rounds = {step: m for step, m in recorder.logged if "time/label_s" in m}
    assert rounds[1]["time/label_s"] >= 0.3 and rounds[1]["queries/pending"] == 4
    final = [m for _, m in recorder.logged if "labels/used" in m]
    assert len(final) == 1 and (final[0]["labels/used"], final[0]["labels/missing"]) == (0, 4)
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert any("stopped waiting for answers after" in m and "4 queries unanswered" in m for m in warnings)
    assert any(m.startswith("NO LABELS WERE USED: 4 queries asked, 4 unanswered") for m in warnings)


def test_a_stop_requested_while_waiting_stops_before_the_fit_and_the_resumed_round_waits_again(tmp_path, caplog):
    calls = []

    def stop_from_the_second_call():  # the first is the check before round 0; the second, the wait's
        calls.append(1)
        return len(calls) >= 2

    feedback = human(tmp_path)
    loop = tiny_loop(tmp_path, feedback, [2], should_stop=stop_from_the_second_call)
    fits = record_fits(loop, feedback.store.path)
    with pytest.raises(TrainingStopped):
        loop.run()
    feedback.close()
    assert fits == [] and len(loop.preferences) == 0 and loop.state.next_round == 0
    assert any("stopped waiting for answers on request" in r.getMessage() for r in caplog.records)

    feedback = human(tmp_path)
    resumed = tiny_loop(tmp_path, feedback, [2])
    with Labeller(feedback.store.path):
        resumed.run()
    assert feedback.store.counts()["total"] == 2  # nothing asked twice
    feedback.close()
    assert (resumed.labels_used, resumed.labels_missing) == (2, 0) and resumed.state.finished


@pytest.mark.slow
def test_a_launched_run_whose_answers_never_come_says_it_used_no_labels(tmp_path):
    tiny = ["+debug=rlhf", "schedule.total_queries=4", "schedule.rounds=2", "rlhf.policy_episodes=4",
            "final_train.total_episodes=4", "feedback=human", "feedback.serve=false", "feedback.poll_seconds=0.05",
            "feedback.wait_seconds=0.5"]
    env = dict(os.environ, MLFLOW_TRACKING_URI=f"sqlite:///{tmp_path / 'mlflow.db'}", MLFLOW_DISABLE_TELEMETRY="true",
               MLFLOW_LOGGING_LEVEL="WARNING")
    out = subprocess.run([sys.executable, str(ROOT / "launch" / "rlhf.py"), *tiny, f"hydra.run.dir={tmp_path / 'run'}"],
                         env=env, capture_output=True, text=True, timeout=280, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    lines = out.stdout.splitlines()
    summary = next(i for i, line in enumerate(lines) if " comparisons, " in line and " transitions;" in line)
    assert lines[summary].startswith("rlhf-linear-random-human-q4-seed0: 0 comparisons, ")
    assert lines[summary].endswith("; labels: 0 used, 4 unanswered")
    assert lines[summary + 1].startswith("WARNING: no labels were used (4 queries unanswered)")
    from bridge.benchmarks.rlhf_runs import SUMMARY  # what benchmarks/bench_rlhf.py reads of the line still reads

    found = SUMMARY.search(lines[summary])
    assert found and int(found["queries"]) == 0 and len(found["success"].split()) == 2
    assert "NO LABELS WERE USED" in (tmp_path / "run" / "rlhf.log").read_text()
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=env["MLFLOW_TRACKING_URI"])
    (run_,) = client.search_runs([client.get_experiment_by_name("bridge-rlhf").experiment_id])
    assert (run_.data.metrics["labels/used"], run_.data.metrics["labels/missing"]) == (0, 4)
