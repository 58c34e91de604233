"""Named layer outputs, in fourd's layer names and layouts.

Every module calls ``rec(name, tensor)`` with the tensor in the layout fourd's
Observer reports (same shape, row-major), so a trace from `fourd trace` can be
compared name by name. A name seen more than once in one step (the TAM layers,
once per scored pair) is stored as ``name``, ``name#1``, ``name#2``, ...
"""

from __future__ import annotations

import torch


class Recorder:
    """Collects layer outputs of one step (detached f32 copies)."""

    def __init__(self, enabled: bool = True):
        self.enabled = enabled
        self.layers: dict[str, torch.Tensor] = {}
        self.order: list[str] = []

    def __call__(self, name: str, t: torch.Tensor) -> None:
        if not self.enabled:
            return
        key = name
        k = 1
        while key in self.layers:
            key = f"{name}#{k}"
            k += 1
        self.layers[key] = t.detach().to(torch.float32).contiguous().clone()
        self.order.append(key)


NO_RECORD = Recorder(enabled=False)
