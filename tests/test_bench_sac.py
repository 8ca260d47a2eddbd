"""benchmarks/bench_sac.py: the arithmetic it reports for an update, and its reference rate."""

import importlib.util
from pathlib import Path

import pytest

from bridge.agents.networks import NetworkSpec
from bridge.agents.replay import expand
from bridge.agents.sac import SACAgent, SACConfig
from bridge.envs import BridgeEnv
from bridge.envs.bridge_env import MaskedRandomPolicy
from bridge.sim import TaskSettings
from bridge.sim.observation import NUM_PLANES

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_sac", ROOT / "benchmarks" / "bench_sac.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def network_flops(batch: int, grid: int, channels: int, width: int, heads: int) -> tuple[int, int]:
    """Forward FLOPs, and forward-plus-backward FLOPs, of one 3×3 convolution (no padding) and two linear layers,
    written out by hand: a multiply-add is two operations; the backward of the first convolution computes only
    its weight gradient (the observation needs none), every linear layer its weight and input gradients."""
    side = grid - 2
    conv = 2 * batch * side * side * channels * NUM_PLANES * 9
    hidden = 2 * batch * channels * side * side * width
    out = 2 * batch * width * heads
    forward = conv + hidden + out
    return forward, forward + conv + 2 * hidden + 2 * out


def test_an_update_counts_each_network_pass_it_makes(bench):
    grid, batch, channels, width = 8, 4, 3, 5
    network = NetworkSpec(conv_layers=1, channels=channels, fc_layers=1, fc_width=width, batch_norm=False, dueling=True)
    agent = SACAgent(NUM_PLANES, grid, network, SACConfig(batch_size=batch, warmup=1, buffer_capacity=64))
    data = BridgeEnv(batch_size=(4,), seed=0, settings=TaskSettings(grid_size=grid - 1, gaps=(1, 2))).rollout(
        8, MaskedRandomPolicy(0), break_when_any_done=False).reshape(-1)
    agent.store(data)
    actor_forward, actor_both = network_flops(batch, grid, channels, width, heads=6)
    critic_forward, critic_both = network_flops(batch, grid, channels, width, heads=7)  # dueling: V and six A
    expected = actor_both + actor_forward + 2 * (critic_both + critic_forward)
    assert bench.update_flops(agent, expand(agent.buffer.sample())) == expected
    assert all(p.grad is None for p in agent.loss.parameters())  # counting leaves no gradient behind


def test_the_matrix_product_rate_is_positive_and_finite(bench):
    rate = bench.matmul_gflops("cpu", size=64, repeats=2)
    assert 0 < rate < float("inf")

