"""Checkpoints of a learner: agent, optimisers, replay buffer and the caller's own state, in one folder.

The folder is written beside the old one and swapped in by renames, so a kill at any moment leaves either
the previous checkpoint or the new one, never a mix of the two.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import torch

from bridge.agents.sac import SACAgent


def save_checkpoint(path: Path, agent: SACAgent, state: dict) -> None:
    """Write ``agent`` (with its replay buffer) and ``state`` to the folder ``path``."""
    path = Path(path)
    tmp, old = path.with_name(path.name + ".tmp"), path.with_name(path.name + ".old")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    agent.save_buffer(tmp / "buffer")
    torch.save({"agent": agent.state_dict(), **state}, tmp / "checkpoint.pt")
    if path.exists():
        shutil.rmtree(old, ignore_errors=True)
        path.replace(old)
    tmp.replace(path)
    shutil.rmtree(old, ignore_errors=True)


def load_checkpoint(path: Path, agent: SACAgent) -> dict | None:
    """Restore ``agent`` from the folder ``path`` (or the previous one if a kill interrupted the swap).

    Returns:
        The caller's state saved with it, or ``None`` if there is no checkpoint.
    """
    path = Path(path)
    for folder in (path, path.with_name(path.name + ".old")):
        if (folder / "checkpoint.pt").exists():
            state = torch.load(folder / "checkpoint.pt", weights_only=False, map_location=agent.device)
            agent.load_state_dict(state.pop("agent"))
            agent.buffer.empty()
            agent.load_buffer(folder / "buffer")
            return state
    return None
