"""Devices of distributions: where a prior's draws live, and calling it from another device."""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor
from torch.distributions import Distribution

__all__ = ["distribution_device", "on_device"]


def distribution_device(dist: Distribution) -> torch.device:
    """The device a distribution's draws (and so its parameters) live on."""
    with torch.random.fork_rng(devices=[]), torch.no_grad():
        return dist.sample().device


def on_device(fn: Callable[[Tensor], Tensor], device: torch.device) -> Callable[[Tensor], Tensor]:
    """``fn`` evaluated on ``device``, its result moved back to the input's device (a
    differentiable move): a prior on the CPU serves a posterior on a GPU."""

    def moved(theta: Tensor) -> Tensor:
        if theta.device == device:
            return fn(theta)
        return fn(theta.to(device)).to(theta.device)

    return moved
