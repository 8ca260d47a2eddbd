"""The policy and the reward model as MLflow models (``mlflow.pytorch``), with a signature and an input example.

Each is wrapped in a small module with one tensor in and one out, the form MLflow's pyfunc serves:

- :class:`PolicyLogits`: observations ``(B, 16, H, W)`` float32 → logits ``(B, 6)`` of the six directions,
  before masking (mask the invalid directions, ``BridgeSim.valid_directions()``, before taking the argmax);
- :class:`TransitionReward`: transitions ``(B, 6)`` (the features φ) → rewards ``(B,)``, the ensemble's mean;
  for a model that reads the planes (the CNN), ``(B, 6 + 16·H·W)``: φ, then the next observation flattened.

``mlflow.pytorch.load_model(model_info.model_uri)`` (or ``runs:/<run id>/policy``) gives the module back; it is
pickled, so it loads where this package is installed. The checkpoint stays the way to resume a run.
"""

from __future__ import annotations

import contextlib
import copy
import logging
import os
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import nn

from bridge.sim import NUM_DIRECTIONS, NUM_FEATURES

if TYPE_CHECKING:
    from mlflow.models.model import ModelInfo

    from bridge.rlhf.reward_models import RewardEnsemble
    from bridge.sim import TaskSettings
    from bridge.sim.episode import Episode
    from bridge.tracking.mlflow_run import MlflowRun

log = logging.getLogger(__name__)

POLICY, REWARD_MODEL = "policy", "reward_model"


class PolicyLogits(nn.Module):
    """A :class:`~bridge.agents.networks.PolicyNet` with observations as its only input: logits of all six
    directions (the network's logits do not depend on the mask, which only guards against terminal states)."""

    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        mask = torch.ones(observation.shape[:-3] + (NUM_DIRECTIONS,), dtype=torch.bool, device=observation.device)
        return self.net(observation, mask)[0]


class TransitionReward(nn.Module):
    """The mean reward of an ensemble's members for a batch of transitions packed into one tensor.

    Args:
        members: the reward models (``RewardEnsemble.members``).
        observation_shape: ``(C, H, W)`` of the next observation packed after the features, for members that
            read it; ``None`` for members that read the features only.
    """

    def __init__(self, members: nn.ModuleList, observation_shape: tuple[int, ...] | None = None):
        super().__init__()
        self.members = members
        self.observation_shape = None if observation_shape is None else tuple(observation_shape)

    def forward(self, transitions: torch.Tensor) -> torch.Tensor:
        features = transitions[..., :NUM_FEATURES]
        observation = None
        if self.observation_shape is not None:
            observation = transitions[..., NUM_FEATURES:].reshape(transitions.shape[:-1] + self.observation_shape)
        return torch.stack([m(features, observation) for m in self.members]).mean(0)


def policy_module(actor) -> PolicyLogits:
    """A CPU copy of the actor's policy network, wrapped (the agent's own network is left as it is)."""
    net = actor.module[0].module if hasattr(actor, "module") else actor
    return PolicyLogits(copy.deepcopy(net).cpu().eval())


def reward_module(ensemble: "RewardEnsemble", observation_shape: tuple[int, ...] | None) -> TransitionReward:
    """A CPU copy of the ensemble's members (without their optimisers), wrapped."""
    shape = observation_shape if ensemble.needs_observations else None
    return TransitionReward(copy.deepcopy(ensemble.members).cpu().eval(), shape)


def example_observations(settings: "TaskSettings") -> np.ndarray:
    """The first observations of the smallest and the largest gap, ``(2, C, H, W)`` float32: the policy's
    input example (two rows, so that the exported model keeps its batch size free)."""
    from bridge.sim.distribution import draw_episode
    from bridge.sim.observation import observation_planes

    rng = np.random.default_rng(0)
    sims = [draw_episode(gap, settings, rng) for gap in (min(settings.gaps), max(settings.gaps))]
    return np.stack([observation_planes(sim) for sim in sims]).astype(np.float32)


def example_transitions(episode: "Episode", needs_observations: bool, gamma: float = 0.9) -> np.ndarray:
    """The transitions of ``episode`` as :class:`TransitionReward` reads them, ``(T, 6 [+ C·H·W])`` float32
    (twice over for a one-step episode)."""
    from bridge.rlhf.preferences import EpisodeBatch

    batch = EpisodeBatch.of([episode], gamma, with_observations=needs_observations)
    parts = [batch.features[0]]
    if needs_observations:
        parts.append(batch.observations[0].reshape(len(episode), -1))
    transitions = torch.cat(parts, dim=-1).numpy().astype(np.float32)
    return np.concatenate([transitions] * 2) if len(transitions) < 2 else transitions  # a free batch size, as above


def log_model(tracker: "MlflowRun", module: nn.Module, name: str, example: np.ndarray, step: int = 0) -> "ModelInfo":
    """Log ``module`` as the MLflow model ``name`` of the run, with the signature of ``example`` and its output.

    The model is created in the run's experiment and linked to the run (the UI's Models column), its
    requirements are given rather than inferred (which would load it again in a subprocess), and the serving
    example is checked once by MLflow. MLflow links the run's metrics logged at ``step`` to the model: pass
    the step of the final evaluation, so that the model's metrics are ``final/*``.
    """
    import mlflow
    import mlflow.pytorch
    from mlflow.models import infer_signature

    with torch.no_grad():
        output = module(torch.from_numpy(example)).numpy()
    signature = infer_signature(example, output)
    requirements = [f"torch=={torch.__version__}", f"mlflow=={mlflow.__version__}", f"numpy=={np.__version__}"]
    tracker.flush()  # the metrics at ``step`` must be in the store to be linked
    model = tracker.client.create_logged_model(tracker.experiment_id, name=name, source_run_id=tracker.run_id)
    with fluent_store(tracker.tracking_uri):
        return mlflow.pytorch.log_model(module, name=name, model_id=model.model_id, run_id=tracker.run_id,
                                        signature=signature, input_example=example, pip_requirements=requirements,
                                        step=step)


@contextlib.contextmanager
def fluent_store(tracking_uri: str):
    """Point MLflow's fluent API (which ``mlflow.pytorch.log_model`` writes through) at ``tracking_uri``, and leave
    ``$MLFLOW_TRACKING_URI`` as it was afterwards.

    ``mlflow.set_tracking_uri`` also writes the environment variable, and resetting it with ``None`` deletes it: the
    next job of the same process (a Hydra multirun) would then log to the default store. Every run of this project
    names its store explicitly (:func:`bridge.tracking.mlflow_run.resolve_tracking_uri`), so the fluent URI left
    set afterwards reaches none of them; the environment, which the next job resolves its store from, is restored.
    """
    import mlflow

    before = os.environ.get("MLFLOW_TRACKING_URI")
    mlflow.set_tracking_uri(tracking_uri)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("MLFLOW_TRACKING_URI", None)
        else:
            os.environ["MLFLOW_TRACKING_URI"] = before


def log_policy(tracker: "MlflowRun", actor, settings: "TaskSettings", step: int = 0) -> "ModelInfo":
    """Log the actor's policy as the model ``policy`` (input example: :func:`example_observations`) at ``step``."""
    return log_model(tracker, policy_module(actor), POLICY, example_observations(settings), step)


def log_reward_model(tracker: "MlflowRun", ensemble: "RewardEnsemble", episode: "Episode", gamma: float = 0.9,
                     step: int = 0) -> "ModelInfo":
    """Log the ensemble as the model ``reward_model`` (input example: the transitions of ``episode``) at
    ``step``."""
    example = example_transitions(episode, ensemble.needs_observations, gamma)
    shape = None
    if ensemble.needs_observations:
        from bridge.sim.observation import observation_planes

        shape = observation_planes(episode.start()).shape
    return log_model(tracker, reward_module(ensemble, shape), REWARD_MODEL, example, step)
