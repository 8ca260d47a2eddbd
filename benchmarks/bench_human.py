"""Benchmark: the RLHF loop's throughput with `feedback=human` and a scripted labeller answering over HTTP,
against `feedback=synthetic`, in one run.

The labeller is a thread that asks the labelling page for the next pair (GET /api/next), decides as the
perfect θ* teacher would, and answers (POST /api/answer, with the page's Origin), the way a person's phone
would. The server draws the animations of the pairs it hands out (prefetch), as for a person, in its separate
drawing process; the table counts them. The loop's own time is what is compared: the ratio should stay near 1.

    python benchmarks/bench_human.py [--rounds 4] [--queries 40] [--max-pending 0]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import torch

from bridge.agents.networks import NetworkSpec
from bridge.agents.sac import SACAgent, SACConfig
from bridge.agents.training import TrainConfig
from bridge.envs import BridgeEnv
from bridge.feedback.store import QueryStore
from bridge.rlhf.teachers import HumanFeedback, SyntheticTeacher
from bridge.rlhf.loop import RLHFLoop
from bridge.rlhf.loop_config import RLHFConfig
from bridge.rlhf.queries import RandomQuery
from bridge.rlhf.reward_models import LinearRewardModel, RewardEnsemble
from bridge.rlhf.reward_training import RewardTrainer, RewardTraining
from bridge.rlhf.schedule import query_schedule
from bridge.sim import TaskSettings
from bridge.sim.observation import NUM_PLANES


def make_loop(run_dir: Path, feedback, rounds: int, queries: int) -> RLHFLoop:
    """A small RLHF run with the default agent's network."""
    torch.manual_seed(0)
    agent = SACAgent(NUM_PLANES, 16, NetworkSpec(conv_layers=1, channels=8, fc_layers=1, fc_width=32, batch_norm=False),
                     SACConfig(batch_size=128, lr=3e-4, weight_decay=0.0, tau=5e-3, updates_per_step=0.25, warmup=500))
    cfg = RLHFConfig(policy_episodes=100, final=TrainConfig(total_frames=None, total_episodes=0, stop_at_success=None,
                                                          checkpoint_every=10_000),
                     eval_episodes=2, heldout_pairs=20)
    reward = RewardTrainer(RewardEnsemble([LinearRewardModel(seed=0)]), RewardTraining(epochs=100, lr=1e-2))
    return RLHFLoop(agent, reward, RandomQuery(), feedback,
                    query_schedule(queries, rounds), lambda seed, reward: BridgeEnv(batch_size=(16,), reward=reward,
                                                                                    seed=seed),
                    cfg, TaskSettings(), run_dir=run_dir, seed=0)


def scripted_labeller(url: str, store_path: Path, stop: threading.Event, latencies: list) -> None:
    """Answer every pair the page offers as the θ* teacher would, over HTTP."""
    store, teacher, rng = QueryStore(store_path), SyntheticTeacher(), np.random.default_rng(0)
    base = url.split("?")[0].rstrip("/")
    headers = {"Content-Type": "application/json", "Origin": base}  # the server refuses a POST from elsewhere
    while not stop.is_set():
        with urllib.request.urlopen(f"{base}/api/next?labeller=script") as response:
            if response.status == 204:
                time.sleep(0.05)
                continue
            query_id = json.loads(response.read())["query"]["id"]
        query = store.get(query_id)  # what a person would see in the two animations
        mu = teacher.preference(query.first, query.second, rng)
        answer = {1.0: "top", 0.5: "same", 0.0: "bottom"}[mu]
        body = json.dumps({"query_id": query_id, "answer": answer, "labeller": "script"}).encode()
        request = urllib.request.Request(f"{base}/api/answer", body, headers)
        start = time.perf_counter()
        try:
            urllib.request.urlopen(request).read()
        except urllib.error.HTTPError as error:  # 409: answered meanwhile
            if error.code != 409:
                raise
        latencies.append(time.perf_counter() - start)
    store.close()


def timed_run(loop: RLHFLoop) -> float:
    start = time.perf_counter()
    while loop.state.next_round < len(loop.counts):
        loop.run_round(loop.state.next_round)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--queries", type=int, default=40)
    parser.add_argument("--max-pending", type=int, default=0, help="0: the loop waits for every answer")
    args = parser.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        synthetic = timed_run(make_loop(tmp / "synthetic", SyntheticTeacher(), args.rounds, args.queries))
        store_path = tmp / "human" / "feedback" / "queries.sqlite"
        human = HumanFeedback(store_path, max_pending=args.max_pending, poll_seconds=0.05)
        stop, latencies = threading.Event(), []
        labeller = threading.Thread(target=scripted_labeller, args=(human.url, store_path, stop, latencies), daemon=True)
        labeller.start()
        loop = make_loop(tmp / "human", human, args.rounds, args.queries)
        human_seconds = timed_run(loop)
        stop.set()
        labeller.join()
        answered = len(loop.preferences)
        human.close()
        drawn = len(list((store_path.parent / "media").glob("*.gif")))
    print(f"RLHF loop, {args.rounds} rounds, {args.queries} queries, 100 SAC episodes per round, "
          f"max_pending={args.max_pending}")
    print(f"{'feedback':<26} {'seconds':>8} {'s/round':>8} {'comparisons':>11}")
    print(f"{'synthetic':<26} {synthetic:>8.1f} {synthetic / args.rounds:>8.1f} {args.queries:>11}")
    print(f"{'human (scripted, HTTP)':<26} {human_seconds:>8.1f} {human_seconds / args.rounds:>8.1f} {answered:>11}")
    print(f"ratio human/synthetic: {human_seconds / synthetic:.2f}; answer round trip median "
          f"{1e3 * np.median(latencies):.1f} ms over {len(latencies)} answers; {drawn} GIFs drawn meanwhile "
          "by the server's drawing process")


if __name__ == "__main__":
    main()
