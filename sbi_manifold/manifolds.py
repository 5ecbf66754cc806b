r"""Manifolds for parameters: Euclidean space, spheres, unit quaternions and their products.

Points are plain tensors of shape ``(..., D)`` where ``D`` is the ambient size; every method
broadcasts over the leading dimensions. The vocabulary follows geoopt (``projx``, ``proju``,
``expmap``, ``retr``, ``logmap``, ``dist``, ``random``), and :meth:`Manifold.to_geoopt` hands
out the matching geoopt manifold for Riemannian optimisers.

Mathematics, for a sphere :math:`S^n \subset \mathbb{R}^{n+1}` with the round metric:

- tangent projection :math:`P_x u = u - \langle x, u\rangle x`;
- exponential map :math:`\exp_x(u) = \cos(\|u\|)\, x + \operatorname{sinc}(\|u\|)\, u`;
- geodesic distance :math:`\theta(x, y) = 2 \operatorname{atan2}(\|x - y\|, \|x + y\|)`, which is
  accurate near 0 and near :math:`\pi` (unlike :math:`\arccos\langle x, y\rangle`);
- logarithm :math:`\log_x(y) = \theta\, P_x(y - x) / \|P_x(y - x)\|`.

Unit quaternions :math:`q = (w, x, y, z)` represent rotations, with :math:`q` and :math:`-q`
the same rotation. :class:`Quaternion` keeps the sphere's metric on :math:`S^3` but measures
distances between rotations: ``dist`` is the rotation angle

.. math:: \phi(q, p) = 4 \operatorname{atan2}(\min(\|q-p\|, \|q+p\|), \max(\|q-p\|, \|q+p\|)),

which lies in :math:`[0, \pi]`, is invariant to the sign of either argument, equals twice the
sphere distance to the nearer representative, and stays accurate in float32 down to
:math:`10^{-6}` rad. ``logmap`` points to the nearer representative, so
``dist(q, p) == 2 * ||logmap(q, p)||``.

A :class:`Product` concatenates its factors along the last axis: ``Product(Euclidean(3),
Quaternion())`` holds 7 numbers (x, y, z, qw, qx, qy, qz); its distance is
:math:`\sqrt{\sum_i d_i^2}` over the factors' own distances.
"""

from __future__ import annotations

from collections.abc import Sequence

import geoopt
import torch
from torch import Tensor

__all__ = ["Manifold", "Euclidean", "Sphere", "Quaternion", "Product", "DEFAULT_ATOL"]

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


class Sphere(Manifold):
    """The unit sphere S^n of R^(n+1); points of shape (..., n + 1).

    ``random`` draws uniformly on the sphere (normalised Gaussians).
    """

    def __init__(self, n: int) -> None:
        if not isinstance(n, int) or n < 1:
            raise ValueError(f"n must be a positive int (S^n lives in R^(n+1)), got {n!r}")
        self.n = n
        self.D = n + 1

    def __repr__(self) -> str:
        return f"Sphere({self.n})"

    def projx(self, x: Tensor) -> Tensor:
        norm, positive = _safe_norm(x)
        # The zero vector has no nearest point; map it to the first basis vector.
        e0 = torch.zeros_like(x)
        e0[..., 0] = 1.0
        return torch.where(positive, x / torch.where(positive, norm, 1.0), e0)

    def proju(self, x: Tensor, u: Tensor) -> Tensor:
        return u - (x * u).sum(-1, keepdim=True) * x

    def expmap(self, x: Tensor, u: Tensor) -> Tensor:
        n, positive = _safe_norm(u)
        small = n < 1e-4
        n_big = torch.where(small, torch.ones_like(n), n)
        sinc = torch.where(small, 1.0 - n * n / 6.0, torch.sin(n_big) / n_big)
        cos = torch.where(small, 1.0 - n * n / 2.0, torch.cos(n_big))
        return self.projx(cos * x + sinc * u)

    def _angle(self, x: Tensor, y: Tensor) -> Tensor:
        """Geodesic distance on the sphere, shape (..., 1)."""
        return 2.0 * torch.atan2(_safe_norm(x - y)[0], _safe_norm(x + y)[0])

    def logmap(self, x: Tensor, y: Tensor) -> Tensor:
        """Logarithm map; at the antipode (undefined) it returns a vector of norm ~0."""
        diff = y - x
        u = diff - (x * diff).sum(-1, keepdim=True) * x
        un, positive = _safe_norm(u)
        theta = self._angle(x, y)
        scale = torch.where(positive, theta / torch.where(positive, un, 1.0), 1.0)
        return scale * u

    def dist(self, x: Tensor, y: Tensor) -> Tensor:
        return self._angle(x, y).squeeze(-1)

    def random(
        self,
        *shape: int,
        generator: torch.Generator | None = None,
        dtype: torch.dtype | None = None,
        device: torch.device | str | None = None,
    ) -> Tensor:
        g = torch.randn(*shape, self.D, generator=generator, dtype=dtype, device=device)
        return self.projx(g)

    def to_geoopt(self) -> geoopt.Manifold:
        return geoopt.Sphere()

    def _check_values(self, x: Tensor, name: str, atol: float) -> None:
        err = (torch.linalg.vector_norm(x, dim=-1) - 1.0).abs()
        bad = err > atol
        if bad.any():
            worst = int(torch.argmax(err.reshape(-1)))
            index = tuple(int(i) for i in torch.unravel_index(torch.tensor(worst), err.shape))
            raise ValueError(
                f"{name} must hold unit vectors for {self!r}: {int(bad.sum())} of {err.numel()} "
                f"point(s) have | ||x|| - 1 | > {atol:g}; the largest is {float(err.max()):.3g} "
                f"at index {index}"
            )


class Quaternion(Sphere):
    """Unit quaternions (w, x, y, z) as rotations: S^3 with q and -q the same point.

    ``dist`` is the rotation angle in [0, pi] (sign invariant, atan2 form); ``logmap`` points
    to the nearer of y and -y.
    """

    def __init__(self) -> None:
        super().__init__(3)

    def __repr__(self) -> str:
        return "Quaternion()"

    def _nearer(self, x: Tensor, y: Tensor) -> Tensor:
        sign = torch.where((x * y).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(y.dtype)
        return sign * y

    def logmap(self, x: Tensor, y: Tensor) -> Tensor:
        return super().logmap(x, self._nearer(x, y))

    def dist(self, x: Tensor, y: Tensor) -> Tensor:
        a = _safe_norm(x - y)[0]
        b = _safe_norm(x + y)[0]
        return (4.0 * torch.atan2(torch.minimum(a, b), torch.maximum(a, b))).squeeze(-1)

    @staticmethod
    def canonical(q: Tensor) -> Tensor:
        """The representative with w >= 0 (ties at w = 0 keep their sign)."""
        return torch.where(q[..., :1] < 0, -q, q)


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
