r"""Manifold-aware features :math:`\phi(\theta)` of the parameters of a ratio estimator.

A point :math:`\theta` of a product manifold enters a network through a feature map chosen per
factor:

- Euclidean :math:`\mathbb{R}^n`: z-scoring :math:`(\theta - \mu) / \sigma` with :math:`\mu,
  \sigma` fitted on the training parameters, or the inverse box bijection
  :math:`B^{-1}(\theta) = (\theta - m) / h \in [-1, 1]^n` for a box of centre :math:`m` and
  half-width :math:`h` (the paper's position rescaling).
- Sphere :math:`S^{n}`: the unit vector itself (already bounded and smooth).
- Unit quaternions :math:`S^3 / \{\pm 1\}`: features that do not change under
  :math:`q \to -q`, so the network cannot tell a rotation's two representatives apart:
  either the 10 unique entries of :math:`q q^\top` (diagonal as :math:`2 q_i^2 - 1`, off-diagonal
  as :math:`2 q_i q_j`, all in :math:`[-1, 1]`), which determine :math:`q` up to sign, or the 9
  entries of the rotation matrix :math:`R(q)`.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from sbi_manifold.manifolds import Euclidean, Manifold, Product, Quaternion, Sphere
from sbi_manifold.rotations import quaternion_to_matrix

__all__ = [
    "quaternion_outer_features",
    "quaternion_rotation_features",
    "manifold_factor_kinds",
    "ParameterFeatures",
]

_TRIU = torch.triu_indices(4, 4, offset=1)


def quaternion_outer_features(q: Tensor) -> Tensor:
    r"""Sign-invariant features of quaternions: the 10 unique entries of :math:`q q^\top`.

    Args:
        q: unit quaternions ``(w, x, y, z)`` of shape ``(*, 4)``.

    Returns:
        Features of shape ``(*, 10)``: ``2 q_i^2 - 1`` (4) then ``2 q_i q_j`` for ``i < j`` (6).
    """
    diag = 2.0 * q * q - 1.0
    off = 2.0 * q[..., _TRIU[0]] * q[..., _TRIU[1]]
    return torch.cat([diag, off], dim=-1)


def quaternion_rotation_features(q: Tensor) -> Tensor:
    """Sign-invariant features of quaternions: the 9 entries of the rotation matrix R(q).

    Args:
        q: unit quaternions ``(w, x, y, z)`` of shape ``(*, 4)``.

    Returns:
        Row-major entries of ``R(q)``, shape ``(*, 9)``.
    """
    return quaternion_to_matrix(q).flatten(-2)


def manifold_factor_kinds(manifold: Manifold) -> list[tuple[str, int]]:
    """List ``(kind, D)`` for each factor, kind in ``{"euclidean", "sphere", "quaternion"}``."""
    factors = list(manifold.factors) if isinstance(manifold, Product) else [manifold]
    kinds = []
    for factor in factors:
        if isinstance(factor, Quaternion):
            kinds.append(("quaternion", int(factor.D)))
        elif isinstance(factor, Sphere):
            kinds.append(("sphere", int(factor.D)))
        elif isinstance(factor, Euclidean):
            kinds.append(("euclidean", int(factor.D)))
        else:
            raise ValueError(f"manifold factor {factor!r} has no feature map.")
    return kinds


class ParameterFeatures(nn.Module):
    r"""Feature map :math:`\phi(\theta)` of points of a (product) manifold.

    Args:
        manifold: the parameter manifold (``Euclidean``, ``Sphere``, ``Quaternion`` or a
            ``Product`` of these).
        theta: training parameters of shape ``(N, D)`` used to fit the z-scoring of Euclidean
            factors (ignored for ``euclidean="box"``/``"none"``).
        quaternion: ``"outer"`` (10 entries of ``q q^T``) or ``"rotation"`` (9 entries of R(q)).
        euclidean: ``"zscore"``, ``"box"`` (needs ``bounds``) or ``"none"``.
        bounds: ``(low, high)`` tensors of shape ``(n_euclidean,)`` covering all Euclidean
            coordinates in order, for ``euclidean="box"``.

    Attributes:
        num_features: size ``F`` of the output.
    """

    def __init__(
        self,
        manifold: Manifold,
        theta: Tensor | None = None,
        quaternion: str = "outer",
        euclidean: str = "zscore",
        bounds: tuple[Tensor, Tensor] | None = None,
    ) -> None:
        super().__init__()
        if quaternion not in ("outer", "rotation"):
            raise ValueError(f"quaternion must be 'outer' or 'rotation', got {quaternion!r}.")
        if euclidean not in ("zscore", "box", "none"):
            raise ValueError(f"euclidean must be 'zscore', 'box' or 'none', got {euclidean!r}.")
        self.kinds = manifold_factor_kinds(manifold)
        self.dims = [d for _, d in self.kinds]
        self.quaternion = quaternion
        self.euclidean = euclidean
        starts = [sum(self.dims[:i]) for i in range(len(self.dims))]
        eu_index = [
            start + j
            for start, (kind, d) in zip(starts, self.kinds, strict=True)
            if kind == "euclidean"
            for j in range(d)
        ]
        self.register_buffer("eu_index", torch.tensor(eu_index, dtype=torch.long))
        loc, scale = self._fit_euclidean(theta, bounds)
        self.register_buffer("loc", loc)
        self.register_buffer("scale", scale)
        quaternion_size = 10 if quaternion == "outer" else 9
        self.num_features = sum(
            quaternion_size if kind == "quaternion" else d for kind, d in self.kinds
        )

    def _fit_euclidean(
        self, theta: Tensor | None, bounds: tuple[Tensor, Tensor] | None
    ) -> tuple[Tensor, Tensor]:
        n = len(self.eu_index)
        loc, scale = torch.zeros(n), torch.ones(n)
        if n == 0 or self.euclidean == "none":
            return loc, scale
        if self.euclidean == "box":
            if bounds is None:
                raise ValueError("bounds=(low, high) is required for euclidean='box'.")
            low, high = (torch.as_tensor(b, dtype=torch.float32).reshape(-1) for b in bounds)
            if low.shape != (n,) or high.shape != (n,) or not bool((high > low).all()):
                raise ValueError(f"bounds must be two tensors of shape ({n},) with high > low.")
            return (low + high) / 2, (high - low) / 2
        if theta is not None:
            values = theta.detach().reshape(-1, sum(self.dims))[:, self.eu_index].float()
            loc = values.mean(0)
            std = values.std(0) if values.shape[0] > 1 else torch.ones(n)
            scale = torch.where(std > 1e-8, std, torch.ones_like(std))
        return loc, scale

    def forward(self, theta: Tensor) -> Tensor:
        """Map ``theta`` of shape ``(*, D)`` to features of shape ``(*, num_features)``."""
        parts = []
        eu_seen = 0
        for (kind, d), piece in zip(self.kinds, theta.split(self.dims, dim=-1), strict=True):
            if kind == "euclidean":
                loc = self.loc[eu_seen : eu_seen + d]
                scale = self.scale[eu_seen : eu_seen + d]
                parts.append((piece - loc) / scale)
                eu_seen += d
            elif kind == "sphere":
                parts.append(piece)
            elif self.quaternion == "outer":
                parts.append(quaternion_outer_features(piece))
            else:
                parts.append(quaternion_rotation_features(piece))
        return torch.cat(parts, dim=-1)
