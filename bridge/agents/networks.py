"""Policy and Q networks over the observation planes: a convolutional encoder, then fully connected layers.

The report's network (annex A.2, Table 5) is ``conv_layers=5, channels=64, fc_layers=3, fc_width=64,
batch_norm=True, dueling=True``: 1 + 4 convolutions of 3×3, stride 1, no padding (16 → 14 → 12 → 10 → 8 → 6).

With ``view_radius`` set, the encoder re-centres its convolutions' output on the block that the next action is
placed against (:class:`EgocentricEncoder`): every layout of a gap is then the same picture, shifted, and what the fully
connected layers learn on one layout holds on the others (docs/algorithm.md#the-egocentric-view).
"""

from __future__ import annotations

import dataclasses

import torch
from torch import nn

from bridge.sim import NUM_DIRECTIONS
from bridge.sim import lattice as L
from bridge.sim.observation import LAST_BLOCK_PLANES, REGION_PLANES, SUPPORT_PLANES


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
        view_radius: ``None``: the encoder's output as it is, in grid coordinates (the report's). An integer R:
            a (2R+1)×(2R+1) window of it centred on the block the next action is placed against, with one more
            channel marking the grid (:class:`EgocentricEncoder`); R = the output's side − 1 (13 for one
            convolution on the report's grid) sees all of it from anywhere.
    """

    conv_layers: int = 5
    channels: int = 64
    fc_layers: int = 3
    fc_width: int = 64
    batch_norm: bool = True
    dueling: bool = True
    view_radius: int | None = None

    def __post_init__(self):
        for name in ("conv_layers", "channels", "fc_layers", "fc_width"):
            if getattr(self, name) < (0 if name in ("conv_layers", "fc_layers") else 1):
                raise ValueError(f"network.{name} must be ≥ {0 if name in ('conv_layers', 'fc_layers') else 1}")
        if self.view_radius is not None and (type(self.view_radius) is not int or self.view_radius < 1):
            raise ValueError(f"network.view_radius must be null (the whole grid, as it is) or an integer ≥ 1; "
                             f"got {self.view_radius!r}")


class EgocentricEncoder(nn.Module):
    """Convolutions over the grid, then the window of their output centred on the anchor: the encoder of a
    network with ``view_radius``.

    The anchor is the block the next action places against: the last placed block (its lowest lattice
    offset, read from planes 6–7), or before the first placement the virtual block under the right support
    that the first action places from (found from the right support's cell: support planes 8–9 in region 1,
    planes 12–13). The convolutions run on the grid as the plain encoder's do; since a convolution commutes
    with a shift, cropping its output around the anchor gives what cropping the planes first would, at a
    quarter of the cost. The window is ``(2R+1)×(2R+1)`` positions of the convolutions' output with the anchor
    at the centre, zero outside the grid, plus one channel that is 1 on the grid and 0 outside. A layout that
    shifts the supports along the grid therefore shifts nothing in the view but the grid's edges.

    Args:
        convolutions: the convolution stack (planes → feature map, shrinking each side by ``2·shrink``).
        radius: R. shrink: how many 3×3 valid convolutions the stack has.
    """

    def __init__(self, convolutions: nn.Module, radius: int, shrink: int):
        super().__init__()
        self.convolutions, self.radius, self.shrink = convolutions, radius, shrink
        dx, dy = L.DIRECTION_OFFSETS[L.FIRST_DIRECTION]
        self.register_buffer("_first_from", torch.tensor([-1 - dx, -dy]), persistent=False)

    def anchors(self, planes: torch.Tensor) -> torch.Tensor:
        """Lattice index ``(x, y)`` of each observation's anchor, ``(B, 2)`` int64 (``planes``: ``(B, C, S, S)``).

        The lowest x of the cells marked and, apart, their lowest y, both for the last block's planes and for the
        right support's cells (``side`` where there is none): the first row and the first column that hold one.
        """
        side = planes.shape[-1]
        last = planes[:, LAST_BLOCK_PLANES].amax(1) > 0
        right = (planes[:, SUPPORT_PLANES] * (planes[:, REGION_PLANES] > 0.25)).amax(1) > 0
        cells = torch.stack([last, right])                           # (2, B, S, S): both in one pass

        def first(hit: torch.Tensor) -> torch.Tensor:               # (..., S) → the first True, else side
            return torch.where(hit.any(-1), hit.to(torch.uint8).argmax(-1), side)

        x, y = first(cells.any(3)), first(cells.any(2))              # (2, B) each
        has_last = last.flatten(1).any(1, keepdim=True)
        return torch.where(has_last, torch.stack([x[0], y[0]], 1), torch.stack([x[1], y[1]], 1) + self._first_from)

    def forward(self, planes: torch.Tensor) -> torch.Tensor:
        features = self.convolutions(planes)
        batch, side = features.shape[0], features.shape[-1]
        # One gather reads the window and the grid channel together: a channel of ones is the grid, and one zero
        # position past the end of every flattened channel is where the window's cells outside the grid read from.
        marked = torch.cat([features, features.new_ones(batch, 1, side, side)], dim=1).flatten(2)
        marked = nn.functional.pad(marked, (0, 1))
        offsets = torch.arange(-self.radius, self.radius + 1, device=planes.device)
        centre = self.anchors(planes) - self.shrink               # the anchor in the feature map's coordinates
        x = centre[:, :1] + offsets                                 # (B, W) rows and columns of the window
        y = centre[:, 1:] + offsets
        inside = ((x >= 0) & (x < side))[:, :, None] & ((y >= 0) & (y < side))[:, None, :]
        flat = torch.where(inside, x[:, :, None] * side + y[:, None, :], side * side).reshape(batch, 1, -1)
        return marked.gather(2, flat.expand(batch, marked.shape[1], -1)).flatten(1)  # flattened, like the plain encoder


class ChannelsLastConv2d(nn.Conv2d):
    """An encoder's first convolution, over the observation's planes, computed on channels-last memory, its output
    returned in the usual layout.

    On the CPU, oneDNN's convolution of the observation's 16 planes is about twice as fast, forward and backward,
    when its input is laid out channels-last (``(B, H, W, C)`` in memory); the same numbers up to the order of
    float sums (the tests compare the two; a whole run can therefore part from one with ``nn.Conv2d``). The output goes back to the contiguous layout, so that the bias, ReLU and the flattening
    that follow (also under the critics' ``vmap``) run on plain memory. An input already channels-last, as the
    replay buffer's batches are (``bridge.agents.replay.expand``), is not copied. The parameters are ``nn.Conv2d``'s,
    so checkpoints are unchanged. The convolutions after it stay ``nn.Conv2d``: under the critics' ``vmap`` their
    input is batched, and ``vmap`` cannot ask a batched tensor for another memory format; nor can it this one's
    when the planes themselves are batched (copies of a network vmapped over their own inputs,
    ``benchmarks/bench_stacked.py``): it then convolves them in the plain layout.
    """

    def forward(self, planes: torch.Tensor) -> torch.Tensor:
        try:
            planes = planes.contiguous(memory_format=torch.channels_last)
        except RuntimeError:  # under vmap, a batched input cannot be asked for another layout: the plain one
            return self._conv_forward(planes, self.weight, self.bias)
        return self._conv_forward(planes, self.weight, self.bias).contiguous()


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
        conv = nn.Conv2d if layers else ChannelsLastConv2d
        layers.append(conv(channels, spec.channels, kernel_size=3))
        if spec.batch_norm:
            layers.append(nn.BatchNorm2d(spec.channels))
        layers.append(nn.ReLU())
        channels = spec.channels
    if spec.view_radius is not None:
        width = 2 * spec.view_radius + 1
        return EgocentricEncoder(nn.Sequential(*layers), spec.view_radius, spec.conv_layers), (channels + 1) * width**2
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
