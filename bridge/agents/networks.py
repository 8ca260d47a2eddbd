"""Policy and Q networks over the observation planes: a convolutional encoder, then fully connected layers.

The report's network (annex A.2, Table 5) is ``conv_layers=5, channels=64, fc_layers=3, fc_width=64,
batch_norm=True, dueling=True``: 1 + 4 convolutions of 3×3, stride 1, no padding (16 → 14 → 12 → 10 → 8 → 6).
"""

from __future__ import annotations

import dataclasses

import torch
from torch import nn

from bridge.sim import NUM_DIRECTIONS


@dataclasses.dataclass(frozen=True)
class NetworkSpec:
    """Shape of the policy and Q networks (each has its own encoder).

    Attributes:
        conv_layers: 3×3 convolutions, stride 1, no padding (each shrinks the planes by 2).
        channels: channels of every convolution.
        fc_layers: fully connected hidden layers after the encoder.
        fc_width: width of each hidden layer.
        batch_norm: batch norm after every convolution.
        dueling: Q = V + A − mean(A) (Q networks only).
    """

    conv_layers: int = 5
    channels: int = 64
    fc_layers: int = 3
    fc_width: int = 64
    batch_norm: bool = True
    dueling: bool = True

    def __post_init__(self):
        for name in ("conv_layers", "channels", "fc_layers", "fc_width"):
            if getattr(self, name) < (0 if name in ("conv_layers", "fc_layers") else 1):
                raise ValueError(f"network.{name} must be ≥ {0 if name in ('conv_layers', 'fc_layers') else 1}")


def make_encoder(in_planes: int, grid: int, spec: NetworkSpec) -> tuple[nn.Module, int]:
    """The convolutional encoder and the size of its flattened output.

    Raises:
        ValueError: if the convolutions would shrink the planes to nothing.
    """
    if grid - 2 * spec.conv_layers < 1:
        raise ValueError(
            f"network.conv_layers={spec.conv_layers} shrinks {grid}×{grid} planes to nothing; "
            f"allowed: 0..{(grid - 1) // 2}"
        )
    layers, channels = [], in_planes
    for _ in range(spec.conv_layers):
        layers.append(nn.Conv2d(channels, spec.channels, kernel_size=3))
        if spec.batch_norm:
            layers.append(nn.BatchNorm2d(spec.channels))
        layers.append(nn.ReLU())
        channels = spec.channels
    layers.append(nn.Flatten())
    side = grid - 2 * spec.conv_layers
    return nn.Sequential(*layers), channels * side * side


def make_mlp(in_features: int, spec: NetworkSpec, out_features: int) -> nn.Sequential:
    """``fc_layers`` hidden layers of ``fc_width`` with ReLU, then a linear output layer."""
    layers, width = [], in_features
    for _ in range(spec.fc_layers):
        layers += [nn.Linear(width, spec.fc_width), nn.ReLU()]
        width = spec.fc_width
    layers.append(nn.Linear(width, out_features))
    return nn.Sequential(*layers)


class PolicyNet(nn.Module):
    """Logits over the six directions, and a mask that is never all False (terminal states).

    Args:
        in_planes: observation planes; grid: their side; spec: the network's shape.
    """

    def __init__(self, in_planes: int, grid: int, spec: NetworkSpec):
        super().__init__()
        self.encoder, size = make_encoder(in_planes, grid, spec)
        self.head = make_mlp(size, spec, NUM_DIRECTIONS)

    def forward(self, observation: torch.Tensor, action_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(logits, safe_mask)``; ``safe_mask`` is all True where ``action_mask`` has no valid direction."""
        logits = self.head(self.encoder(_batched(observation)).reshape(observation.shape[:-3] + (-1,)))
        safe = action_mask | ~action_mask.any(-1, keepdim=True)
        return logits, safe


class QNet(nn.Module):
    """Soft Q-values of the six directions, optionally dueling (``V + A − mean A``)."""

    def __init__(self, in_planes: int, grid: int, spec: NetworkSpec):
        super().__init__()
        self.encoder, size = make_encoder(in_planes, grid, spec)
        self.dueling = spec.dueling
        self.head = make_mlp(size, spec, NUM_DIRECTIONS + (1 if spec.dueling else 0))

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        """Q-values, shape ``(..., 6)``."""
        out = self.head(self.encoder(_batched(observation)).reshape(observation.shape[:-3] + (-1,)))
        if not self.dueling:
            return out
        value, advantage = out[..., :1], out[..., 1:]
        return value + advantage - advantage.mean(-1, keepdim=True)


def _batched(observation: torch.Tensor) -> torch.Tensor:
    """Flatten any leading batch dimensions into one for the convolutions."""
    return observation.reshape((-1,) + observation.shape[-3:])
