"""Euclidean space R^n with the flat metric: every map is the identity or a translation."""

from __future__ import annotations

import geoopt
import torch
from torch import Tensor

from sbi_manifold.manifolds.base import Manifold, _safe_norm

__all__ = ["Euclidean"]


class Euclidean(Manifold):
    """R^n with the flat metric; points of shape (..., n). ``random`` draws N(0, I)."""

    def __init__(self, n: int) -> None:
        if not isinstance(n, int) or n < 1:
            raise ValueError(f"n must be a positive int, got {n!r}")
        self.n = n
        self.D = n

    def __repr__(self) -> str:
        return f"Euclidean({self.n})"

    def projx(self, x: Tensor) -> Tensor:
        return x

    def proju(self, x: Tensor, u: Tensor) -> Tensor:
        return u

    def expmap(self, x: Tensor, u: Tensor) -> Tensor:
        return x + u

    def retr(self, x: Tensor, u: Tensor) -> Tensor:
        return x + u

    def logmap(self, x: Tensor, y: Tensor) -> Tensor:
        return y - x

    def dist(self, x: Tensor, y: Tensor) -> Tensor:
        return _safe_norm(y - x)[0].squeeze(-1)

    def random(
        self,
        *shape: int,
        generator: torch.Generator | None = None,
        dtype: torch.dtype | None = None,
        device: torch.device | str | None = None,
    ) -> Tensor:
        return torch.randn(*shape, self.D, generator=generator, dtype=dtype, device=device)

    def to_geoopt(self) -> geoopt.Manifold:
        return geoopt.Euclidean(ndim=1)
