r"""The manifold base class: points as flat tensors and geoopt's vocabulary.

Points are plain tensors of shape ``(..., D)`` where ``D`` is the ambient size; every method
broadcasts over the leading dimensions. The vocabulary follows geoopt (``projx``, ``proju``,
``expmap``, ``retr``, ``logmap``, ``dist``, ``random``), and :meth:`Manifold.to_geoopt` hands
out the matching geoopt manifold for Riemannian optimisers.
"""

from __future__ import annotations

from collections.abc import Sequence

import geoopt
import torch
from torch import Tensor

__all__ = ["Manifold", "DEFAULT_ATOL"]

#: Default tolerance on ``| ||x|| - 1 |`` when checking points of spheres.
DEFAULT_ATOL = 1e-4


def _sqnorm(x: Tensor) -> Tensor:
    return (x * x).sum(-1, keepdim=True)


def _safe_norm(x: Tensor) -> tuple[Tensor, Tensor]:
    """Return (||x||, mask ||x|| > 0), with a gradient that is finite at x = 0."""
    sq = _sqnorm(x)
    positive = sq > torch.finfo(x.dtype).tiny
    norm = torch.where(positive, torch.sqrt(torch.where(positive, sq, torch.ones_like(sq))), 0.0)
    return norm, positive


def _first_index(mask: Tensor) -> tuple[int, ...]:
    return tuple(int(i) for i in torch.nonzero(mask)[0])


class Manifold:
    """Base class: a manifold embedded in R^D, with points as tensors of shape (..., D).

    Subclasses implement the geoopt vocabulary; all methods broadcast over leading dimensions.
    """

    D: int

    # ---- structure -------------------------------------------------------------------------
    @property
    def factors(self) -> tuple[Manifold, ...]:
        """The factors of a product; a single manifold is its own only factor."""
        return (self,)

    @property
    def dims(self) -> list[int]:
        """Ambient size of each factor, in order."""
        return [f.D for f in self.factors]

    def split(self, x: Tensor) -> list[Tensor]:
        """Split points (..., D) into one tensor (..., D_i) per factor."""
        return list(torch.split(x, self.dims, dim=-1))

    def join(self, parts: Sequence[Tensor]) -> Tensor:
        """Concatenate per-factor tensors (..., D_i) into points (..., D)."""
        return torch.cat(list(parts), dim=-1)

    # ---- geometry (overridden) ---------------------------------------------------------------
    def projx(self, x: Tensor) -> Tensor:
        """Project ambient vectors x (..., D) onto the manifold."""
        raise NotImplementedError

    def proju(self, x: Tensor, u: Tensor) -> Tensor:
        """Project ambient vectors u (..., D) onto the tangent space at x (..., D)."""
        raise NotImplementedError

    def expmap(self, x: Tensor, u: Tensor) -> Tensor:
        """Exponential map: follow the geodesic from x along tangent vector u."""
        raise NotImplementedError

    def retr(self, x: Tensor, u: Tensor) -> Tensor:
        """First-order retraction projx(x + u)."""
        return self.projx(x + u)

    def logmap(self, x: Tensor, y: Tensor) -> Tensor:
        """Logarithm map: the tangent vector at x whose exponential reaches y."""
        raise NotImplementedError

    def dist(self, x: Tensor, y: Tensor) -> Tensor:
        """Distance between points x and y (..., D), shape (...)."""
        raise NotImplementedError

    def inner(self, x: Tensor, u: Tensor, v: Tensor) -> Tensor:
        """Riemannian inner product of tangent vectors u, v at x, shape (...)."""
        return (u * v).sum(-1)

    def norm(self, x: Tensor, u: Tensor) -> Tensor:
        """Riemannian norm of tangent vector u at x, shape (...)."""
        return self.inner(x, u, u).clamp_min(0).sqrt()

    def egrad2rgrad(self, x: Tensor, grad: Tensor) -> Tensor:
        """Riemannian gradient from a Euclidean gradient (embedded metric: a projection)."""
        return self.proju(x, grad)

    def transp(self, x: Tensor, y: Tensor, v: Tensor) -> Tensor:
        """Vector transport of v from x to y by projection onto the tangent space at y."""
        return self.proju(y, v)

    def random(
        self,
        *shape: int,
        generator: torch.Generator | None = None,
        dtype: torch.dtype | None = None,
        device: torch.device | str | None = None,
    ) -> Tensor:
        """Random points of shape (*shape, D); see each subclass for the law."""
        raise NotImplementedError

    def to_geoopt(self) -> geoopt.Manifold:
        """The matching geoopt manifold, for ``geoopt.ManifoldParameter`` and its optimisers."""
        raise NotImplementedError

    # ---- validation --------------------------------------------------------------------------
    def check(self, x: Tensor, name: str = "x", atol: float = DEFAULT_ATOL) -> None:
        """Raise ``ValueError`` saying what is wrong and where if x is not a batch of points."""
        if not isinstance(x, Tensor):
            raise ValueError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
        if x.dim() == 0 or x.shape[-1] != self.D:
            raise ValueError(
                f"{name} must have last dimension {self.D} for {self!r}, got shape {tuple(x.shape)}"
            )
        bad = ~torch.isfinite(x).all(-1)
        if bad.any():
            raise ValueError(
                f"{name} has {int(bad.sum())} point(s) with non-finite entries, first at index "
                f"{_first_index(bad)}"
            )
        self._check_values(x, name, atol)

    def _check_values(self, x: Tensor, name: str, atol: float) -> None:
        """Hook for manifold constraints beyond shape and finiteness."""

    # ---- identity ----------------------------------------------------------------------------
    def __eq__(self, other: object) -> bool:
        return isinstance(other, Manifold) and repr(self) == repr(other)

    def __hash__(self) -> int:
        return hash(repr(self))
