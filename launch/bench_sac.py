"""Benchmark of the learner: time per SAC update of the `paper` and default presets, and env steps/s.

    python launch/bench_sac.py [--updates 20] [--paper-updates 5] [--threads 2] [--envs 16]

Both presets are measured in one run, on replay data from random play, at their own batch sizes.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir

import bridge.configs  # noqa: F401  (registers the sim schema that conf/sim is checked against)
from bridge.agents.networks import NetworkSpec
from bridge.agents.sac import SACAgent, SACConfig
from bridge.envs import BridgeEnv
from bridge.envs.bridge_env import MaskedRandomPolicy
from bridge.sim.observation import NUM_PLANES

CONF = Path(__file__).resolve().parents[1] / "conf"


def preset(name: str):
    """The network and SAC settings of ``conf/agent/<name>.yaml``."""
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF)):
        cfg = compose("train", overrides=[f"agent={name}"])
    return NetworkSpec(**cfg.agent.network), SACConfig(**cfg.agent.sac)


def time_updates(name: str, data, updates: int) -> tuple[float, int, int]:
    """Seconds per update of preset ``name``, its batch size and parameter count."""
    network, sac = preset(name)
    sac = SACConfig(**{**sac.__dict__, "buffer_capacity": data.numel(), "warmup": 1})
    agent = SACAgent(NUM_PLANES, 16, network, sac)
    agent.store(data)
    agent.update()  # first-call overheads out of the timing
    start = time.perf_counter()
    for _ in range(updates):
        agent.update()
    params = sum(p.numel() for p in agent.loss.actor_network_params.flatten_keys().values())
    params += sum(p.numel() for p in agent.loss.qvalue_network_params.flatten_keys().values())
    return (time.perf_counter() - start) / updates, sac.batch_size, params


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
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    data = BridgeEnv(batch_size=(16,), seed=0).rollout(64, MaskedRandomPolicy(0), break_when_any_done=False)
    data = data.reshape(-1)
    paper = time_updates("paper", data, args.paper_updates)
    fast = time_updates("fast", data, args.updates)
    rate = env_steps_per_second(args.envs, 200)
    print(f"SAC update, {args.threads} torch threads:")
    print(f"{'preset':<8} {'batch':>5} {'parameters':>10} {'ms/update':>10}")
    for name, (seconds, batch, params) in (("paper", paper), ("fast", fast)):
        print(f"{name:<8} {batch:>5} {params:>10} {1e3 * seconds:>10.1f}")
    print(f"ratio paper/fast: {paper[0] / fast[0]:.1f}x per update")
    print(f"\nbatched env, {args.envs} sub-environments, masked random play: {rate:.0f} env steps/s")


if __name__ == "__main__":
    main()
