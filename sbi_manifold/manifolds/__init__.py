r"""Manifolds for parameters: Euclidean space, spheres, unit quaternions and their products.

Points are plain tensors of shape ``(..., D)`` where ``D`` is the ambient size; every method
broadcasts over the leading dimensions. The vocabulary follows geoopt (``projx``, ``proju``,
``expmap``, ``retr``, ``logmap``, ``dist``, ``random``), and :meth:`Manifold.to_geoopt` hands
out the matching geoopt manifold for Riemannian optimisers.

- :mod:`~sbi_manifold.manifolds.base`: the :class:`Manifold` base class and point checks;
- :mod:`~sbi_manifold.manifolds.euclidean`: :class:`Euclidean` (R^n);
- :mod:`~sbi_manifold.manifolds.sphere`: :class:`Sphere` (S^n in R^(n+1));
- :mod:`~sbi_manifold.manifolds.quaternion`: :class:`Quaternion` (S^3 with q ~ -q, rotations);
- :mod:`~sbi_manifold.manifolds.product`: :class:`Product` and its :class:`BlockGeometry`.
"""

from sbi_manifold.manifolds.base import DEFAULT_ATOL, Manifold
from sbi_manifold.manifolds.euclidean import Euclidean
from sbi_manifold.manifolds.product import BlockGeometry, Product, factor_row, geometry
from sbi_manifold.manifolds.quaternion import Quaternion
from sbi_manifold.manifolds.sphere import Sphere

__all__ = [
    "Manifold",
    "Euclidean",
    "Sphere",
    "Quaternion",
    "Product",
    "BlockGeometry",
    "geometry",
    "factor_row",
    "DEFAULT_ATOL",
]
