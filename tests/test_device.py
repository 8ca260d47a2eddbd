"""``device=cpu|cuda|auto``: where the networks run, with the simulator, environments and replay storage on the
CPU. The CPU path runs everywhere; the GPU test needs one and is skipped without."""

import numpy as np
import pytest
import torch

from bridge.agents.evaluate import evaluate, policy_logits
from bridge.agents.networks import NetworkSpec
from bridge.agents.sac import SACAgent, SACConfig
from bridge.agents.training import ForwardTrainer, TrainConfig
from bridge.devices import module_device, on_device_of, resolve_device
from bridge.envs import BridgeEnv
from bridge.envs.bridge_env import MaskedRandomPolicy
from bridge.rlhf.reward_models import CNNRewardModel, LinearRewardModel, RewardEnsemble
from bridge.sim import TaskSettings
from bridge.sim.observation import NUM_PLANES

TINY = NetworkSpec(conv_layers=1, channels=4, fc_layers=1, fc_width=8, batch_norm=False)
GAP_1 = TaskSettings(gaps=(1,))
GPU = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device on this machine")


def test_auto_is_the_gpu_when_there_is_one_else_the_cpu():
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    assert resolve_device("cpu") == torch.device("cpu")


@pytest.mark.parametrize("name, words", [("tpu", "allowed: cpu, cuda"), ("gpu0", "allowed: cpu, cuda"),
                                         ("cuda:99", "cuda")])
def test_bad_devices_are_refused_naming_the_key_and_what_is_allowed(name, words):
    if name == "cuda:99" and not torch.cuda.is_available():
        words = "no CUDA device"
    with pytest.raises(ValueError, match=f"device={name}.*{words}"):
        resolve_device(name)


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU")
def test_cuda_without_a_gpu_says_so_and_what_to_use_instead():
    with pytest.raises(ValueError, match="device=cuda: torch sees no CUDA device.*device=cpu or device=auto"):
        SACAgent(NUM_PLANES, 16, TINY, SACConfig(), device="cuda")


def test_a_model_is_called_on_its_device_and_answers_on_the_caller_s():
    model = LinearRewardModel(seed=0)
    features = torch.randn(5, 6)
    out = on_device_of(model, features, None)
    assert out.device == features.device and torch.allclose(out, model(features))
    assert module_device(lambda x: x) == torch.device("cpu")


def make_agent(device):
    cfg = SACConfig(batch_size=16, warmup=16, buffer_capacity=2000, updates_per_step=0.25)
    return SACAgent(NUM_PLANES, 16, TINY, cfg, device=device)


def train_briefly(device, reward=None):
    """A few collector batches, updates, a relabel and a greedy evaluation, all on ``device``."""
    torch.manual_seed(0)
    agent = make_agent(device)
    trainer = ForwardTrainer(agent, lambda seed: BridgeEnv(batch_size=(4,), settings=GAP_1, seed=seed, reward=reward),
                             TrainConfig(total_frames=256, frames_per_batch=32, eval_every=0, eval_episodes=2,
                                         stop_at_success=None), GAP_1, seed=0)
    trainer.run()
    return agent


def test_the_cpu_path_keeps_networks_and_storage_on_the_cpu():
    agent = train_briefly("cpu")
    assert agent.num_updates > 0 and module_device(agent.loss).type == "cpu"
    assert agent.buffer.storage._storage.get("observation").device.type == "cpu"


@GPU
def test_training_relabelling_and_evaluation_run_on_the_gpu_with_storage_on_the_host():
    ensemble = RewardEnsemble([CNNRewardModel(seed=i, network=dict(conv_layers=1, channels=4, fc_layers=1,
                                                                   fc_width=8, batch_norm=False)) for i in range(2)])
    ensemble.to("cuda")
    agent = train_briefly("cuda", reward=ensemble)
    assert module_device(agent.loss).type == "cuda" and module_device(ensemble).type == "cuda"
    assert agent.buffer.storage._storage.get("observation").device.type == "cpu"
    before = agent.buffer.storage._storage.get(("next", "reward"))[: len(agent.buffer)].clone()
    agent.relabel(RewardEnsemble([LinearRewardModel(seed=3)]).to("cuda"))
    after = agent.buffer.storage._storage.get(("next", "reward"))[: len(agent.buffer)]
    assert after.device.type == "cpu" and not torch.equal(before, after)
    results = evaluate(policy_logits(agent.actor), GAP_1, 2, greedy=True, seed=0)
    assert set(results) == {1} and np.isfinite(results[1].mean_return)
    data = BridgeEnv(batch_size=(4,), settings=GAP_1, seed=1).rollout(8, MaskedRandomPolicy(0),
                                                                     break_when_any_done=False)
    assert all(np.isfinite(v) for v in agent.update().values()) and data.numel() == 32
