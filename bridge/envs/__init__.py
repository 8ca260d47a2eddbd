"""The bridge task as a torchrl environment, and the rewards it can pay (:mod:`bridge.envs.rewards`)."""

from bridge.envs.bridge_env import BridgeEnv, MaskedRandomPolicy, masked_random_policy
from bridge.envs.rewards import (
    REWARD_NAMES,
    THETA_STAR,
    LinearFeatureReward,
    ModularReward,
    RewardFn,
    make_reward,
)

__all__ = [
    "BridgeEnv", "MaskedRandomPolicy", "masked_random_policy",
    "LinearFeatureReward", "ModularReward", "RewardFn", "make_reward", "THETA_STAR", "REWARD_NAMES",
]
