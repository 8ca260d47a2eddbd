"""Benchmark: N copies of a network in one batched pass (``torch.func.vmap`` over their stacked parameters) beside
one copy after another, forward and backward, at 1 and 2 torch threads, in one command.

    python benchmarks/bench_stacked.py                         # the default agent's SAC networks, 1 2 5 copies
    python benchmarks/bench_stacked.py --agents fast,egocentric --rewards cnn,cnn_egocentric --copies 1,3,5,10

It answers whether N seeds' SAC updates (or an ensemble's N reward members) would cost less in one process, their
networks stacked, than one after another. Each copy is built with its own initialisation, the way a seed's agent
or a member would be:

- ``agent``: the networks of one SAC update of ``conf/agent/<name>.yaml`` at its batch size: the actor and both
  critics forward and backward on a batch of observations, each copy on its own batch (seeds do not share
  transitions), and the same three forward without gradient on the next observations (the targets' part);
- ``reward``: a reward model of ``conf/reward_model/<name>.yaml`` forward and backward on ``--rows`` steps, each copy
  on its own rows (the members' own mini-batches of a bootstrapped fit) and, apart, all copies on the same rows
  (members fitted on shared mini-batches; the judge's pass is that one without the backward).

The observations are those of masked random play on the default task. Two 1-thread processes at best halve the
time of one copy after another at 1 thread; so the batched pass at 2 threads beats them by 1.5× only where it is
3× faster than the one-by-one pass at 1 thread: the last column. Only ratios of one invocation compare: the machine
may be shared.
"""

from __future__ import annotations

import argparse
import copy
import time
from pathlib import Path
from typing import Callable

import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from torch import nn

from bridge.agents.networks import PolicyNet, QNet
from bridge.benchmarks.presets import preset
from bridge.envs import BridgeEnv
from bridge.envs.bridge_env import MaskedRandomPolicy
from bridge.sim.observation import NUM_PLANES

CONF = Path(__file__).resolve().parents[1] / "conf"
# Two 1-thread processes at best halve the one-by-one time; 1.5x better than them is 3x the one-by-one pass.
THRESHOLD = 3.0


class UpdateNetworks(nn.Module):
    """The actor and twin critics of one SAC update, as one module: ``forward`` passes them over the next
    observations without a gradient (the targets' part), and returns the sum of their outputs on the observations."""

    def __init__(self, in_planes: int, grid: int, spec, seed: int):
        super().__init__()
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.actor, self.q1, self.q2 = PolicyNet(in_planes, grid, spec), QNet(in_planes, grid, spec), QNet(
                in_planes, grid, spec)

    def forward(self, observation: torch.Tensor, mask: torch.Tensor, next_observation: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            self.actor(next_observation, mask), self.q1(next_observation), self.q2(next_observation)
        return self.actor(observation, mask)[0].sum() + self.q1(observation).sum() + self.q2(observation).sum()


def observations(rows: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``rows`` observations of masked random play and their action masks."""
    envs = 16
    data = BridgeEnv(batch_size=(envs,), seed=0).rollout(-(-rows // envs), MaskedRandomPolicy(0),
                                                         break_when_any_done=False).reshape(-1)
    return data["observation"][:rows].float(), data["action_mask"][:rows]


def one_by_one(models: list[nn.Module], inputs: Callable[[int], tuple]) -> Callable[[], None]:
    def run() -> None:
        total = sum(model(*inputs(i)).sum() for i, model in enumerate(models))
        total.backward()
    return run


def stacked(models: list[nn.Module], inputs: Callable[[int], tuple], shared: bool,
            params: dict | None = None) -> Callable[[], None]:
    """The batched pass; ``params``: the stacked parameters to use (default: the models', stacked here)."""
    stacked_params, buffers = torch.func.stack_module_state(models)
    params = stacked_params if params is None else params
    skeleton = copy.deepcopy(models[0]).to("meta")
    batched = inputs(None)

    def one(p, b, *args):
        return torch.func.functional_call(skeleton, (p, b), args)

    dims = (0, 0) + (None if shared else 0,) * len(batched)

    def run() -> None:
        torch.func.vmap(one, in_dims=dims)(params, buffers, *batched).sum().backward()
    return run


def gradient_gap(models: list[nn.Module], inputs: Callable[[int], tuple], shared: bool) -> float:
    """The largest difference between the batched pass's gradients and those of one copy after another."""
    for model in models:
        model.zero_grad(set_to_none=True)
    one_by_one(models, inputs)()
    params, _ = torch.func.stack_module_state(models)
    stacked(models, inputs, shared, params)()
    return max(float((params[name].grad[i] - p.grad).abs().max()) for i, model in enumerate(models)
               for name, p in model.named_parameters() if p.grad is not None)


def seconds(run: Callable[[], None], repeats: int) -> float:
    run()  # first-call overheads out of the timing
    best = float("inf")
    for _ in range(3):
        start = time.perf_counter()
        for _ in range(repeats):
            run()
        best = min(best, (time.perf_counter() - start) / repeats)
    return best


def compare(label: str, build: Callable[[int], tuple[list[nn.Module], Callable]], copies: list[int],
            repeats: int, shared: bool = False) -> None:
    print(f"\n{label}")
    print(f"{'copies':>6} {'one by one, 1 thread':>21} {'batched, 1 thread':>18} {'one by one, 2':>14} "
          f"{'batched, 2':>11} {'batched 2 / one by one 1':>25} {'max |Δ gradient|':>17}")
    for n in copies:
        models, inputs = build(n)
        times = {}
        for threads in (1, 2):
            torch.set_num_threads(threads)
            times["loop", threads] = seconds(one_by_one(models, inputs), repeats)
            times["vmap", threads] = seconds(stacked(models, inputs, shared), repeats)
        gain = times["loop", 1] / times["vmap", 2]
        print(f"{n:>6} {1e3 * times['loop', 1]:>18.1f} ms {1e3 * times['vmap', 1]:>15.1f} ms "
              f"{1e3 * times['loop', 2]:>11.1f} ms {1e3 * times['vmap', 2]:>8.1f} ms {gain:>24.2f}x "
              f"{gradient_gap(models, inputs, shared):>17.1e}"
              f"{'' if gain >= THRESHOLD else '  (< 3x: two 1-thread processes win)'}", flush=True)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", default="fast", help="conf/agent presets, comma-separated (default fast)")
    parser.add_argument("--rewards", default="", help="conf/reward_model presets of a CNN reward, comma-separated")
    parser.add_argument("--copies", default="1,2,5", help="numbers of copies (default 1,2,5)")
    parser.add_argument("--rows", type=int, default=400, help="steps a reward copy sees per pass (default 400)")
    parser.add_argument("--repeats", type=int, default=10, help="passes per timing (best of three timings)")
    args = parser.parse_args(argv)
    copies = [int(c) for c in args.copies.split(",")]
    largest = max(copies)
    for name in filter(None, args.agents.split(",")):
        spec, sac = preset(name)
        obs, mask = observations(2 * sac.batch_size * largest)
        obs = obs.reshape(largest, 2, sac.batch_size, *obs.shape[1:])
        mask = mask.reshape(largest, 2, sac.batch_size, -1)

        def build(n, spec=spec, obs=obs, mask=mask):
            models = [UpdateNetworks(NUM_PLANES, obs.shape[-1], spec, seed) for seed in range(n)]
            return models, lambda i: ((obs[:n, 0], mask[:n, 0], obs[:n, 1]) if i is None else
                                      (obs[i, 0], mask[i, 0], obs[i, 1]))

        compare(f"agent={name}: one SAC update's networks, batch {sac.batch_size}, each copy on its own batch",
                build, copies, args.repeats)
    for name in filter(None, args.rewards.split(",")):
        with initialize_config_dir(version_base="1.3", config_dir=str(CONF)):
            cfg = compose("rlhf", overrides=[f"reward_model={name}"])
        obs, _ = observations(args.rows * largest)
        obs = obs.reshape(largest, args.rows, *obs.shape[1:])
        features = torch.zeros(largest, args.rows, 6)

        def build(n, cfg=cfg, obs=obs, features=features, shared=False):
            models = [instantiate(cfg.reward_model.model, seed=seed) for seed in range(n)]
            if shared:
                return models, lambda i: (features[0], obs[0])
            return models, lambda i: (features[:n], obs[:n]) if i is None else (features[i], obs[i])

        compare(f"reward_model={name}: {args.rows} steps, each copy on its own", build, copies, args.repeats)
        compare(f"reward_model={name}: {args.rows} steps, the same for every copy",
                lambda n, build=build: build(n, shared=True), copies, args.repeats, shared=True)


if __name__ == "__main__":
    main()
