"""Where the networks run: ``device=cpu|cuda|cuda:N|auto``.

The simulator, the environments and the replay buffer's storage stay on the CPU (numpy, Python, and host
memory for a million transitions); the agent's networks, the reward models, each sampled batch and the
evaluation's forward passes go to the chosen device. ``auto`` is the GPU when torch sees one, else the CPU.
"""

from __future__ import annotations

import torch

ALLOWED = "cpu, cuda, cuda:<index>, auto"


def resolve_device(name: str | torch.device) -> torch.device:
    """The ``torch.device`` of a ``device=`` setting.

    Raises:
        ValueError: naming the key and the allowed values, for an unknown name or a GPU this machine lacks.
    """
    if isinstance(name, torch.device):
        return name
    text = str(name).strip().lower()
    if text == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(text)
    except RuntimeError:
        raise ValueError(f"device={name} is not a device; allowed: {ALLOWED}") from None
    if device.type not in ("cpu", "cuda"):
        raise ValueError(f"device={name} is not supported; allowed: {ALLOWED}")
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"device={name}: torch sees no CUDA device on this machine "
                             f"(torch.cuda.is_available() is False); use device=cpu or device=auto")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise ValueError(f"device={name}: this machine has {torch.cuda.device_count()} CUDA device(s), "
                             f"cuda:0..cuda:{torch.cuda.device_count() - 1}")
    return device


def module_device(module) -> torch.device:
    """The device of a module's first parameter or buffer (the CPU for a plain function or an empty module)."""
    if isinstance(module, torch.nn.Module):
        for tensor in (*module.parameters(), *module.buffers()):
            return tensor.device
    return torch.device("cpu")


def on_device_of(fn, *tensors: torch.Tensor) -> torch.Tensor:
    """``fn(*tensors)`` computed on the device of ``fn`` if it is a module (:func:`module_device`), the result
    back on the first tensor's device: an environment or buffer on the CPU calling a reward model on a GPU."""
    if not isinstance(fn, torch.nn.Module):
        return fn(*tensors)
    device, home = module_device(fn), tensors[0].device
    out = fn(*(t.to(device) if t is not None else None for t in tensors))
    return out.to(home)
