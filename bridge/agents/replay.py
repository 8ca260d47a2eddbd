"""The replay buffer of :class:`bridge.agents.sac.SACAgent`: how a transition is laid out in it, and its storage.

Observations are stored compactly (int8, planes last, the friction plane's μ beside them: :func:`compact`) and
turned back into float32 planes on each sampled batch (:func:`expand`); :class:`RowStorage` reads a batch row by
row. :func:`relabel_rewards` rewrites the stored rewards in place, and :func:`save_transitions` /
:func:`load_transitions` write and refill the stored part of a buffer (not its preallocated capacity).
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers import RandomSampler

from bridge.devices import on_device_of
from bridge.sim.observation import FRICTION_PLANE

OBSERVATION_KEYS = ("observation", ("next", "observation"))
# How a saved replay buffer lays out its observations (``compact``): planes last. Older buffers have none.
PLANES_LAST = "planes_last"
REWARD_KEY = ("next", "reward")


def make_replay_buffer(capacity: int, batch_size: int, device: str = "cpu") -> TensorDictReplayBuffer:
    """Uniform replay (prioritised replay does not load with torch 2.13; docs/contributing.md#torchrl-traps), read
    row by row (:class:`RowStorage`)."""
    return TensorDictReplayBuffer(
        storage=RowStorage(capacity, device=device), sampler=RandomSampler(), batch_size=batch_size
    )


def friction_key(key):
    """Where the μ of an observation key is kept (beside it, as one float per transition)."""
    return (*key[:-1], f"{key[-1]}_friction") if isinstance(key, tuple) else f"{key}_friction"


def compact(td: TensorDictBase) -> TensorDictBase:
    """Store observations as int8, planes last: 4× less replay memory, and batches that convolve fast.

    Every plane value is a multiple of ½, except the friction plane's μ: that constant plane is kept exactly,
    as one float per transition beside the observation, and put back by :func:`expand`. The planes are stored
    ``(…, H, W, C)``, so that :func:`expand` hands the networks channels-last observations without a transpose
    (:class:`bridge.agents.networks.ChannelsLastConv2d`).
    """
    for key in OBSERVATION_KEYS:
        if key in td.keys(include_nested=True):
            planes = td.get(key)
            td.set(friction_key(key), planes[..., FRICTION_PLANE, 0, 0].to(torch.float32))
            td.set(key, _planes_last((planes * 2).to(torch.int8)))
    return td


def _planes_last(planes: torch.Tensor) -> torch.Tensor:
    """``(…, C, H, W)`` observations stored ``(…, H, W, C)``, as :func:`compact` keeps them."""
    return planes.movedim(-3, -1).contiguous()


def expand(td: TensorDictBase) -> TensorDictBase:
    """Undo :func:`compact` on a sampled batch: float32 observations ``(…, C, H, W)``, channels-last in memory."""
    for key in OBSERVATION_KEYS:
        if key in td.keys(include_nested=True):
            planes = td.get(key).to(torch.float32).mul_(0.5)
            planes[..., FRICTION_PLANE] = td.get(friction_key(key))[..., None, None]
            td.set(key, planes.movedim(-1, -3))
    return td


class RowStorage(LazyTensorStorage):
    """``LazyTensorStorage`` that reads a sampled batch with ``index_select``.

    torchrl indexes every stored tensor with the batch's indices (``tensor[index]``), which for an int8
    observation is an element-by-element gather: about 0.5 ms for 128 observations on this project's CPU,
    against 25 µs for ``index_select``'s copy of whole rows. The same rows in the same order.
    """

    def get(self, index):
        if not (self.initialized and isinstance(index, torch.Tensor) and index.ndim == 1
                and not index.is_floating_point() and index.dtype != torch.bool):
            return super().get(index)
        rows = index.to(self.device)
        return self._storage.apply(lambda stored: stored.index_select(0, rows), batch_size=rows.shape)


def stored_rewards(buffer: TensorDictReplayBuffer) -> torch.Tensor:
    """The ``("next", "reward")`` of every stored transition, a view of the storage (writing to it relabels)."""
    return buffer.storage._storage.get(REWARD_KEY)[: len(buffer)]


def relabel_rewards(buffer: TensorDictReplayBuffer, reward, chunk: int = 4096) -> None:
    """Rewrite every stored ``("next", "reward")`` as ``reward(features, next_observation)``, ``chunk`` rows at a
    time (on the reward's device, :func:`bridge.devices.on_device_of`)."""
    n = len(buffer)
    if n == 0:
        return
    storage = buffer.storage._storage
    rewards = storage.get(REWARD_KEY)
    for start in range(0, n, chunk):
        part = storage[start : min(start + chunk, n)]
        kept = part.select(("next", "observation"), friction_key(("next", "observation"))).clone()
        observation = expand(kept).get(("next", "observation"))
        new = on_device_of(reward, part.get(("next", "features")), observation)
        rewards[start : start + new.shape[0]] = new.reshape(rewards[start : start + new.shape[0]].shape)


def save_transitions(buffer: TensorDictReplayBuffer, path: Path) -> None:
    """Write the stored transitions (not the whole preallocated capacity) and the write cursor to the folder ``path``.

    ``TensorDictReplayBuffer.dumps`` writes the full capacity, gigabytes for a few transitions.
    """
    n = len(buffer)
    path.mkdir(parents=True, exist_ok=True)
    if n:
        buffer.storage._storage[:n].memmap(str(path / "transitions"))
    torch.save({"count": n, "cursor": buffer._writer._cursor, "layout": PLANES_LAST}, path / "cursor.pt")


def load_transitions(buffer: TensorDictReplayBuffer, path: Path) -> None:
    """Refill the (empty) ``buffer`` from :func:`save_transitions`'s folder, in either observation layout."""
    meta = torch.load(path / "cursor.pt")
    if meta["count"]:
        transitions = TensorDict.load_memmap(str(path / "transitions")).clone()
        if meta.get("layout") != PLANES_LAST:  # saved before observations were stored planes last
            for key in OBSERVATION_KEYS:
                if key in transitions.keys(include_nested=True):
                    transitions.set(key, _planes_last(transitions.get(key)))
        buffer.extend(transitions)
    buffer._writer._cursor = meta["cursor"]
