r"""Products of manifolds, and the block geometry that steps whole (N, D) tensors at once.

A :class:`Product` concatenates its factors along the last axis: ``Product(Euclidean(3),
Quaternion())`` holds 7 numbers (x, y, z, qw, qx, qy, qz); its distance is
:math:`\sqrt{\sum_i d_i^2}` over the factors' own distances.

:class:`BlockGeometry` applies ``proju``, ``expmap`` and ``projx`` of a product of Euclidean
and sphere factors without splitting the tensor into factors: with the (D, F) indicator matrix
:math:`B` of the sphere factors' coordinates, per-factor inner products are
:math:`(x \odot u) B B^\top` (zero on Euclidean coordinates; one matrix product with
:math:`S = B B^\top`), so

.. math::

    P_x u = u - ((x \odot u) B B^\top) \odot x, \qquad
    \exp_x(u) = \cos(n) \odot x + \operatorname{sinc}(n) \odot u,\quad
    n = \sqrt{(u \odot u) B B^\top},

which is the flat step :math:`x + u` where :math:`n = 0`, i.e. on Euclidean coordinates. The
inner loops of MAP and MCMC use it (:meth:`Product.block_geometry`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import geoopt
import torch
from torch import Tensor

from sbi_manifold.manifolds.base import Manifold
from sbi_manifold.manifolds.euclidean import Euclidean
from sbi_manifold.manifolds.sphere import Sphere

__all__ = ["Product", "BlockGeometry", "geometry", "factor_row"]


class Product(Manifold):
    """Cartesian product of manifolds, points concatenated along the last axis.

    Args:
        *factors: the factor manifolds, e.g. ``Product(Euclidean(3), Quaternion())`` (D = 7).
    """

    def __init__(self, *factors: Manifold) -> None:
        if len(factors) == 1 and isinstance(factors[0], (list, tuple)):
            factors = tuple(factors[0])
        if not factors:
            raise ValueError("factors must hold at least one manifold")
        for i, f in enumerate(factors):
            if not isinstance(f, Manifold):
                raise ValueError(f"factors[{i}] must be a Manifold, got {type(f).__name__}")
        self._factors = tuple(factors)
        self.D = sum(f.D for f in factors)

    def __repr__(self) -> str:
        return f"Product({', '.join(repr(f) for f in self._factors)})"

    @property
    def factors(self) -> tuple[Manifold, ...]:
        return self._factors

    def _map(self, method: str, *args: Tensor) -> Tensor:
        parts = zip(*(self.split(a) for a in args), strict=True)
        return self.join(
            [getattr(f, method)(*p) for f, p in zip(self._factors, parts, strict=True)]
        )

    def projx(self, x: Tensor) -> Tensor:
        return self._map("projx", x)

    def proju(self, x: Tensor, u: Tensor) -> Tensor:
        return self._map("proju", x, u)

    def expmap(self, x: Tensor, u: Tensor) -> Tensor:
        return self._map("expmap", x, u)

    def retr(self, x: Tensor, u: Tensor) -> Tensor:
        return self._map("retr", x, u)

    def logmap(self, x: Tensor, y: Tensor) -> Tensor:
        return self._map("logmap", x, y)

    def dist_factors(self, x: Tensor, y: Tensor) -> list[Tensor]:
        """Each factor's distance, a list of tensors of shape (...)."""
        return [
            f.dist(a, b)
            for f, a, b in zip(self._factors, self.split(x), self.split(y), strict=True)
        ]

    def dist(self, x: Tensor, y: Tensor) -> Tensor:
        sq = sum(d * d for d in self.dist_factors(x, y))
        positive = sq > 0
        return torch.where(positive, torch.sqrt(torch.where(positive, sq, 1.0)), 0.0)

    def inner(self, x: Tensor, u: Tensor, v: Tensor) -> Tensor:
        parts = zip(self._factors, self.split(x), self.split(u), self.split(v), strict=True)
        return sum(f.inner(a, b, c) for f, a, b, c in parts)

    def random(
        self,
        *shape: int,
        generator: torch.Generator | None = None,
        dtype: torch.dtype | None = None,
        device: torch.device | str | None = None,
    ) -> Tensor:
        return self.join(
            [
                f.random(*shape, generator=generator, dtype=dtype, device=device)
                for f in self._factors
            ]
        )

    def to_geoopt(self) -> geoopt.Manifold:
        return geoopt.ProductManifold(*((f.to_geoopt(), f.D) for f in self._factors))

    def _check_values(self, x: Tensor, name: str, atol: float) -> None:
        start = 0
        for f, part in zip(self._factors, self.split(x), strict=True):
            f.check(part, name=f"{name}[..., {start}:{start + f.D}]", atol=atol)
            start += f.D

    def block_geometry(self) -> BlockGeometry | Product:
        """The :class:`BlockGeometry` of this product when every factor is Euclidean or a
        sphere, else the product itself (same ``proju``/``expmap``/``projx`` methods)."""
        return geometry(self)


def factor_row(manifold: Manifold, values: Sequence[float], dtype: torch.dtype) -> Tensor:
    """A (1, D) row holding values[i] on the coordinates of factor i."""
    pairs = zip(manifold.dims, values, strict=True)
    return torch.cat([torch.full((1, d), float(v), dtype=dtype) for d, v in pairs], 1)


class BlockGeometry:
    r"""``proju``, ``expmap`` and ``projx`` of a product of Euclidean and sphere factors on
    whole (..., D) tensors (see the module docstring for the mathematics).

    Args:
        manifold: a product of :class:`Euclidean` and :class:`Sphere` factors (quaternions
            included), or one such factor.

    One (D, D) matrix :math:`S = B B^\top` (1 where two coordinates lie in the same sphere
    factor) turns per-coordinate products into per-factor sums spread back over the factor's
    coordinates, :math:`(x \odot u) S`, in one matrix product; a step costs about a dozen tensor
    operations whatever the number of factors.
    """

    def __init__(self, manifold: Manifold) -> None:
        if not self.supports(manifold):
            raise ValueError(f"BlockGeometry needs Euclidean and Sphere factors, got {manifold!r}")
        self.manifold = manifold
        cols = []
        start = 0
        for f in manifold.factors:
            if isinstance(f, Sphere):
                col = torch.zeros(manifold.D)
                col[start : start + f.D] = 1.0
                cols.append(col)
            start += f.D
        self.has_sphere = bool(cols)
        self.block = torch.stack(cols, 1) if cols else torch.zeros(manifold.D, 0)
        self.same = self.block @ self.block.T
        self.flat = (1.0 - self.block.sum(1)).reshape(1, -1)
        self._cache: dict = {}

    @staticmethod
    def supports(manifold: Manifold) -> bool:
        """Whether every factor is Euclidean or a sphere."""
        return all(isinstance(f, (Sphere, Euclidean)) for f in manifold.factors)

    def _constants(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """(S, flat, 1/pi) in x's dtype and on its device, made once per (dtype, device)."""
        key = (x.dtype, x.device)
        found = self._cache.get(key)
        if found is None:
            found = (
                self.same.to(x),
                self.flat.to(x),
                torch.tensor(1.0 / math.pi, dtype=x.dtype, device=x.device),
            )
            self._cache[key] = found
        return found

    def factor_sum(self, v: Tensor) -> Tensor:
        """Per-factor sums of v (..., D) over each sphere factor's coordinates, spread back over
        them; zero on Euclidean coordinates."""
        return v @ self._constants(v)[0]

    def proju(self, x: Tensor, u: Tensor) -> Tensor:
        """Tangent projection of u (..., D) at x (..., D)."""
        if not self.has_sphere:
            return u
        return torch.addcmul(u, self.factor_sum(x * u), x, value=-1.0)

    def projx(self, x: Tensor) -> Tensor:
        """Normalise the sphere factors of x (..., D)."""
        if not self.has_sphere:
            return x
        same, flat, _ = self._constants(x)
        if x.dim() == 2:
            return x * torch.rsqrt(torch.addmm(flat, x * x, same))
        return x * torch.rsqrt((x * x) @ same + flat)

    def expmap(self, x: Tensor, u: Tensor) -> Tensor:
        """Exponential map of tangent vectors u (..., D) at x (..., D)."""
        if not self.has_sphere:
            return x + u
        same, _, inv_pi = self._constants(x)
        n = ((u * u) @ same).sqrt_()
        # sin(n) / n = sinc(n / pi), 1 at n = 0 (the Euclidean coordinates): x + u there.
        return self.projx(torch.addcmul(torch.cos(n) * x, torch.sinc(n * inv_pi), u))


def geometry(manifold: Manifold) -> BlockGeometry | Manifold:
    """A :class:`BlockGeometry` where it applies, else the manifold itself (same methods)."""
    return BlockGeometry(manifold) if BlockGeometry.supports(manifold) else manifold
