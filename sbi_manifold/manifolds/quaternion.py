r"""Unit quaternions :math:`q = (w, x, y, z)` as rotations: :math:`S^3` with :math:`q \sim -q`.

:class:`Quaternion` keeps the sphere's metric on :math:`S^3` but measures distances between
rotations: ``dist`` is the rotation angle

.. math:: \phi(q, p) = 4 \operatorname{atan2}(\min(\|q-p\|, \|q+p\|), \max(\|q-p\|, \|q+p\|)),

which lies in :math:`[0, \pi]`, is invariant to the sign of either argument, equals twice the
sphere distance to the nearer representative, and stays accurate in float32 down to
:math:`10^{-6}` rad. ``logmap`` points to the nearer representative, so
``dist(q, p) == 2 * ||logmap(q, p)||``. Conversions to and from rotation matrices and the
Hamilton product live in :mod:`sbi_manifold.rotations`.
"""

from __future__ import annotations

import torch
from torch import Tensor

from sbi_manifold.manifolds.base import _safe_norm
from sbi_manifold.manifolds.sphere import Sphere

__all__ = ["Quaternion"]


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
