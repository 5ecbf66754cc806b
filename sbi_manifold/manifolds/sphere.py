r"""The unit sphere :math:`S^n \subset \mathbb{R}^{n+1}` with the round metric.

- tangent projection :math:`P_x u = u - \langle x, u\rangle x`;
- exponential map :math:`\exp_x(u) = \cos(\|u\|)\, x + \operatorname{sinc}(\|u\|)\, u`;
- geodesic distance :math:`\theta(x, y) = 2 \operatorname{atan2}(\|x - y\|, \|x + y\|)`, which is
  accurate near 0 and near :math:`\pi` (unlike :math:`\arccos\langle x, y\rangle`);
- logarithm :math:`\log_x(y) = \theta\, P_x(y - x) / \|P_x(y - x)\|`.
"""

from __future__ import annotations

import geoopt
import torch
from torch import Tensor

from sbi_manifold.manifolds.base import Manifold, _safe_norm

__all__ = ["Sphere"]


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
        if not x.is_floating_point():  # integer unit vectors exist, but no sphere's maths
            raise ValueError(f"{name} must be a floating-point tensor for {self!r}, got {x.dtype}")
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
