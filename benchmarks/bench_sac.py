"""Benchmark of the learner: time per SAC update of the `paper` and default presets on every device, and env steps/s.

    python benchmarks/bench_sac.py [--updates 20] [--paper-updates 5] [--threads 2] [--envs 16] [--devices cpu,cuda]
                               [--presets egocentric,small]

Both presets are measured in one run, on replay data from random play, at their own batch sizes, on the CPU
and on each GPU torch sees (``device=`` of the launchers); ``--presets`` times more of ``conf/agent/`` beside them, at
``--updates`` each, with their ratio to the default. A GPU's time per update is measured after a
synchronisation, so it is the update's and not only its launch.

Each row also gives the update's arithmetic (floating-point operations of its forward and backward passes, counted
by torch's ``FlopCounterMode`` on the networks) and the rate it ran at; on the CPU, the rate of a 512 × 512 matrix
product timed in the same run is printed as the reference of what these cores do at best.
"""

from __future__ import annotations

import argparse
import time

import torch
from torch.utils.flop_counter import FlopCounterMode

from bridge.agents.replay import expand
from bridge.agents.sac import SACAgent, SACConfig
from bridge.benchmarks.presets import preset
from bridge.devices import resolve_device
from bridge.envs import BridgeEnv
from bridge.envs.bridge_env import MaskedRandomPolicy
from bridge.sim.observation import NUM_PLANES


def update_flops(agent: SACAgent, batch) -> int:
    """Floating-point operations of one SAC update of ``agent`` on ``batch`` (an expanded replay batch).

    What the update computes (``BoundedDiscreteSACLoss.forward``): the actor on the observations with a gradient
    and on the next observations without; each twin critic the same, the delayed targets standing for the
    critics on the next observations. The optimisers' and the target update's elementwise work is not counted.
    """
    loss = agent.loss
    policy, critic = loss._policy_net, loss._critic_net
    observation, mask = batch.get("observation"), batch.get("action_mask")

    def counted(run) -> int:
        counter = FlopCounterMode(display=False)
        with counter:
            run()
        return counter.get_total_flops()

    with torch.no_grad():
        actor_forward = counted(lambda: policy(observation, mask))
        critic_forward = counted(lambda: critic(observation))
    actor_both = counted(lambda: policy(observation, mask)[0].sum().backward())
    critic_both = counted(lambda: critic(observation).sum().backward())
    for module in (policy, critic):
        module.zero_grad(set_to_none=True)
    return actor_both + actor_forward + loss.num_qvalue_nets * (critic_both + critic_forward)


def matmul_gflops(device: str, size: int = 512, repeats: int = 40) -> float:
    """The rate of a ``size`` × ``size`` float32 matrix product on ``device``, best of five timings."""
    a, b = torch.randn(size, size, device=device), torch.randn(size, size, device=device)
    a @ b
    best = float("inf")
    for _ in range(5):
        synchronise(device)
        start = time.perf_counter()
        for _ in range(repeats):
            a @ b
        synchronise(device)
        best = min(best, (time.perf_counter() - start) / repeats)
    return 2 * size ** 3 / best / 1e9


def time_updates(name: str, data, updates: int, device: str = "cpu") -> tuple[float, int, int, int]:
    """Seconds per update of preset ``name`` on ``device``, its batch size, parameter count and FLOPs an update."""
    network, sac = preset(name)
    sac = SACConfig(**{**sac.__dict__, "buffer_capacity": data.numel(), "warmup": 1})
    agent = SACAgent(NUM_PLANES, 16, network, sac, device=device)
    agent.store(data)
    flops = update_flops(agent, expand(agent.buffer.sample().to(agent.device)))
    for _ in range(3):
        agent.update()  # first-call overheads (and a GPU's kernel selection) out of the timing
    synchronise(device)
    start = time.perf_counter()
    for _ in range(updates):
        agent.update()
    synchronise(device)
    params = sum(p.numel() for p in agent.loss.actor_network_params.flatten_keys().values())
    params += sum(p.numel() for p in agent.loss.qvalue_network_params.flatten_keys().values())
    return (time.perf_counter() - start) / updates, sac.batch_size, params, flops


def synchronise(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize(device)


def devices(requested: str | None) -> list[str]:
    """The CPU and every GPU torch sees, or the ``--devices`` asked for."""
    if requested:
        return [resolve_device(d).type if d == "auto" else d for d in requested.split(",")]
    return ["cpu"] + [f"cuda:{i}" for i in range(torch.cuda.device_count())]


def env_steps_per_second(envs: int, steps: int) -> float:
    """Transitions per second of a batched env under masked random play (automatic partial resets)."""
    env = BridgeEnv(batch_size=(envs,), seed=0)
    env.rollout(5, MaskedRandomPolicy(0), break_when_any_done=False)
    start = time.perf_counter()
    env.rollout(steps, MaskedRandomPolicy(1), break_when_any_done=False)
    return envs * steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=30, help="timed updates of the default preset")
    parser.add_argument("--paper-updates", type=int, default=5, help="timed updates of the paper preset")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--envs", type=int, default=16)
    parser.add_argument("--devices", default=None, help="comma-separated (default: the CPU and every GPU)")
    parser.add_argument("--presets", default="", help="more agent presets to time beside the default, comma-separated")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    data = BridgeEnv(batch_size=(16,), seed=0).rollout(64, MaskedRandomPolicy(0), break_when_any_done=False)
    data = data.reshape(-1)
    print(f"SAC update, {args.threads} torch threads (CPU):")
    print(f"{'device':<8} {'preset':<10} {'batch':>5} {'parameters':>10} {'ms/update':>10} {'GFLOP/update':>12} "
          f"{'GFLOP/s':>8}")

    def row(device: str, name: str, timed: tuple, note: str = "") -> None:
        seconds, batch, params, flops = timed
        print(f"{device:<8} {name:<10} {batch:>5} {params:>10} {1e3 * seconds:>10.1f} {flops / 1e9:>12.3f} "
              f"{flops / seconds / 1e9:>8.1f}{note}", flush=True)

    for device in devices(args.devices):
        paper = time_updates("paper", data, args.paper_updates, device)
        fast = time_updates("fast", data, args.updates, device)
        row(device, "paper", paper)
        row(device, "fast", fast)
        print(f"{device:<8} ratio paper/fast: {paper[0] / fast[0]:.1f}x per update")
        for name in filter(None, args.presets.split(",")):
            timed = time_updates(name, data, args.updates, device)
            row(device, name, timed, f"  ({timed[0] / fast[0]:.2f}x the default)")
        print(f"{device:<8} a 512 x 512 matrix product: {matmul_gflops(device):.1f} GFLOP/s")
    rate = env_steps_per_second(args.envs, 200)
    print(f"\nbatched env, {args.envs} sub-environments, masked random play: {rate:.0f} env steps/s")


if __name__ == "__main__":
    main()
