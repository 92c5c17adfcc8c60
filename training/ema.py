"""Exponential moving average of the weights (LW-DETR: decay 0.9997, every step, buffers included)."""

from __future__ import annotations

import copy
import math

import torch


class ModelEMA:
    """A frozen copy of the model whose floating-point state follows `decay * ema + (1 - decay) * model`."""

    def __init__(self, model: torch.nn.Module, decay: float = 0.9997, tau: float = 0.0) -> None:
        self.module = copy.deepcopy(model).eval()
        for parameter in self.module.parameters():
            parameter.requires_grad_(False)
        self.decay = decay
        self.tau = tau
        self.updates = 0

    def current_decay(self) -> float:
        if self.tau > 0:
            return self.decay * (1 - math.exp(-self.updates / self.tau))
        return self.decay

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        self.updates += 1
        decay = self.current_decay()
        source = model.state_dict()
        averaged, current = [], []
        for name, value in self.module.state_dict().items():
            if value.dtype.is_floating_point:
                averaged.append(value)
                current.append(source[name].detach())
            else:
                value.copy_(source[name])
        if averaged:
            # One multi-tensor kernel per op instead of two small ops per tensor (~370 tensors per step).
            torch._foreach_mul_(averaged, decay)
            torch._foreach_add_(averaged, current, alpha=1 - decay)

    def state_dict(self) -> dict:
        return {"module": self.module.state_dict(), "updates": self.updates}

    def load_state_dict(self, state: dict) -> None:
        self.module.load_state_dict(state["module"])
        self.updates = int(state["updates"])
