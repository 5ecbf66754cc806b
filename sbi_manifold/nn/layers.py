"""Building blocks of the ratio networks: fitted z-scoring and a residual MLP."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

__all__ = ["Standardize", "ResidualMLP"]


class Standardize(nn.Module):
    """Z-score inputs of event shape ``event_shape`` elementwise with fitted statistics.

    Args:
        event_shape: event shape of one input.
        data: optional samples of shape ``(N, *event_shape)`` to fit mean and standard deviation;
            without it the map is the identity until a state dict sets the statistics.
    """

    def __init__(self, event_shape: tuple[int, ...], data: Tensor | None = None) -> None:
        super().__init__()
        self.event_shape = tuple(event_shape)
        n = math.prod(self.event_shape)
        loc, scale = torch.zeros(n), torch.ones(n)
        if data is not None and data.shape[0] > 1:
            flat = data.detach().reshape(data.shape[0], n).float()
            loc, std = flat.mean(0), flat.std(0)
            scale = torch.where(std > 1e-8, std, torch.ones_like(std))
        self.register_buffer("loc", loc)
        self.register_buffer("scale", scale)

    def forward(self, value: Tensor) -> Tensor:
        """``(*B, *event_shape) -> (*B, *event_shape)``."""
        batch = value.shape[: value.dim() - len(self.event_shape)]
        return ((value.reshape(*batch, -1) - self.loc) / self.scale).reshape(value.shape)


class ResidualMLP(nn.Module):
    """Residual MLP ``R^in -> R^out``: a linear layer, ``num_blocks`` pre-activation residual
    blocks of two linear layers, then a linear read-out.

    Args:
        in_features, out_features: input and output sizes.
        hidden_features: width of the hidden layers.
        num_blocks: number of residual blocks.
        activation: activation module class.
    """

    def __init__(
        self,
        in_features: int,
        out_features: int = 1,
        hidden_features: int = 128,
        num_blocks: int = 2,
        activation: type[nn.Module] = nn.SiLU,
    ) -> None:
        super().__init__()
        self.inp = nn.Linear(in_features, hidden_features)
        self.blocks = nn.ModuleList(
            nn.Sequential(
                activation(),
                nn.Linear(hidden_features, hidden_features),
                activation(),
                nn.Linear(hidden_features, hidden_features),
            )
            for _ in range(num_blocks)
        )
        self.out = nn.Sequential(activation(), nn.Linear(hidden_features, out_features))

    def forward(self, value: Tensor) -> Tensor:
        """``(N, in_features) -> (N, out_features)``."""
        return self.from_first_layer(self.inp(value))

    def from_first_layer(self, h: Tensor) -> Tensor:
        """The network after its input layer: ``(*, hidden_features) -> (*, out_features)``
        (for callers that compute the first layer's output another way)."""
        for block in self.blocks:
            h = h + block(h)
        return self.out(h)
