"""Benchmark of the exact judge's evaluation of a CNN reward ensemble: its members one after another beside one
batched pass (:meth:`RewardEnsemble.stacked_mean`), in one command.

    python benchmarks/bench_judge.py             # gap 7, layout 10: cnn_small and cnn_egocentric, 3 and 10 members
    python benchmarks/bench_judge.py --gap 5 --layout 8 --members 3 --threads 2

The task's tree is read from the cache of episode trees (walked with its planes the first time, minutes). For each
network and ensemble size it prints the tree's nodes and distinct steps, the seconds of
:func:`bridge.rlhf.judge.node_rewards` over the tree both ways, their ratio, and the largest difference between the
two (the same sums in another order). Only the ratio of one invocation compares: the machine may be shared.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from bridge.rlhf.judge import node_rewards
from bridge.rlhf.reward_models import CNNRewardModel, RewardEnsemble
from bridge.sim import TaskSettings
from bridge.sim.episode_tree import cached_episode_tree

NETWORKS = {"cnn_small": dict(conv_layers=1, channels=8, fc_layers=1, fc_width=32, batch_norm=False),
            "cnn_egocentric": dict(conv_layers=1, channels=8, fc_layers=1, fc_width=32, batch_norm=False,
                                   view_radius=13)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--gap", type=int, default=7)
    parser.add_argument("--layout", type=int, default=10, help="the right support's column (gap + 1 .. grid − 1)")
    parser.add_argument("--members", type=int, nargs="+", default=[3, 10])
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    settings = TaskSettings()
    tree = cached_episode_tree(args.gap, settings, args.layout, observations=True)
    print(f"gap {args.gap}, layout {args.layout}: {len(tree)} nodes, {len(tree.observations)} distinct steps; "
          f"{args.threads} thread(s)")
    print(f"{'network':<16}{'members':>8}{'one by one':>12}{'batched':>10}{'ratio':>8}{'max difference':>16}")
    for name, network in NETWORKS.items():
        for size in args.members:
            ensemble = RewardEnsemble([CNNRewardModel(seed=i, grid_size=settings.grid_size, network=network,
                                                      step_features=["success", "failure"]).eval()
                                       for i in range(size)])
            start = time.perf_counter()
            plain = node_rewards(ensemble, tree, needs_observations=True)
            middle = time.perf_counter()
            batched = node_rewards(ensemble.stacked_mean, tree, needs_observations=True)
            end = time.perf_counter()
            print(f"{name:<16}{size:>8}{middle - start:>11.2f}s{end - middle:>9.2f}s"
                  f"{(middle - start) / (end - middle):>8.2f}{np.abs(plain - batched).max():>16.1e}")


if __name__ == "__main__":
    main()
