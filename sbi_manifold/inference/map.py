r"""Riemannian maximisation of a log density on a product manifold (MAP and MLE).

To maximise :math:`f(\theta) = \log \hat r(\theta, x) + \log p(\theta)` (MAP; without the prior
term, the MLE) over :math:`\mathcal{M} = \mathcal{M}_1 \times \dots \times \mathcal{M}_m`
(Marlier et al. 2023, Sec. IV-D), the Euclidean gradient :math:`\nabla f` of the embedded point
is projected onto each factor's tangent space, :math:`\operatorname{grad} f = P_\theta \nabla f`
(the identity on :math:`\mathbb{R}^n`, :math:`I - \theta\theta^\top` on a sphere), and each factor
moves along its geodesic,

.. math:: \theta_{k+1} = \exp_{\theta_k}(\alpha_i \, d_k),

with its own step size :math:`\alpha_i` (the paper: 0.008 for position, 0.005 for orientation).
The direction :math:`d_k` is the Riemannian gradient (``optimizer="sgd"``, the paper's rule) or
the Riemannian Adam direction (``optimizer="adam"``, Becigneul & Ganea 2019: moment estimates
carried along by vector transport, here the projection onto the new tangent space), which makes
the step length insensitive to the scale of :math:`\nabla f`.

Protocol: score all initial points once, keep the ``num_to_optimize`` best, optimise them in one
batch (the loss is summed over independent starts, so each start sees its own gradient), keep the
best iterate of each start, and return the best overall. A step that leaves the support of the
objective (value :math:`-\infty` or NaN, e.g. outside a box prior) is undone and that start's
step size halved. Returned points are projected onto the manifold.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from sbi_manifold.manifolds import Euclidean, Manifold, Sphere

__all__ = [
    "BlockGeometry",
    "geometry",
    "MAPResult",
    "riemannian_map",
    "factor_step_sizes",
    "evaluate_in_chunks",
    "factor_row",
]


@dataclass
class MAPResult:
    """Outcome of :func:`riemannian_map`.

    Attributes:
        point: the best point, shape (D,).
        value: its objective value, a scalar tensor.
        points: the best iterate of every optimised start, shape (K, D), best first.
        values: their objective values, shape (K,), descending.
        history: the best objective value over all starts after each step, (num_iter + 1,).
    """

    point: Tensor
    value: Tensor
    points: Tensor
    values: Tensor
    history: Tensor


def factor_step_sizes(manifold: Manifold, learning_rate: float | Sequence[float]) -> list[float]:
    """One step size per factor of ``manifold`` from a float or a sequence (one per factor)."""
    n = len(manifold.factors)
    if isinstance(learning_rate, (int, float)):
        rates = [float(learning_rate)] * n
    else:
        rates = [float(r) for r in learning_rate]
        if len(rates) != n:
            raise ValueError(
                f"learning_rate must be a float or hold one value per factor ({n} for "
                f"{manifold!r}), got {len(rates)} values"
            )
    if any(not r > 0 for r in rates):
        raise ValueError(f"learning_rate values must be > 0, got {rates}")
    return rates


def factor_row(manifold: Manifold, values: Sequence[float], dtype: torch.dtype) -> Tensor:
    """A (1, D) row holding values[i] on the coordinates of factor i."""
    pairs = zip(manifold.dims, values, strict=True)
    return torch.cat([torch.full((1, d), float(v), dtype=dtype) for d, v in pairs], 1)


def evaluate_in_chunks(fn: Callable[[Tensor], Tensor], theta: Tensor, chunk: int = 8192) -> Tensor:
    """fn over theta (N, D) in chunks of rows without gradients, shape (N,)."""
    with torch.no_grad():
        return torch.cat([fn(t) for t in torch.split(theta, chunk)])


class BlockGeometry:
    r"""``proju``, ``expmap`` and ``projx`` of a product of Euclidean and sphere factors, applied
    to whole (N, D) tensors at once.

    With the (D, F) indicator matrix :math:`B` of the sphere factors' coordinates, per-factor
    inner products are :math:`((x \odot u) B) B^	op` (zero on Euclidean coordinates), so

    .. math::

        P_x u = u - ((x \odot u) B B^	op) \odot x, \qquad
        \exp_x(u) = \cos(n) \odot x + \operatorname{sinc}(n) \odot u,\quad
        n = \sqrt{(u \odot u) B}\, B^	op,

    which is the flat step :math:`x + u` where :math:`n = 0`, i.e. on Euclidean coordinates.
    This avoids splitting and joining tensors in the inner loops of MAP and MCMC.

    Args:
        manifold: a product of :class:`Euclidean` and :class:`Sphere` factors (quaternions
            included), or one such factor.
    """

    def __init__(self, manifold: Manifold) -> None:
        spheres = [isinstance(f, Sphere) for f in manifold.factors]
        if not all(isinstance(f, (Sphere, Euclidean)) for f in manifold.factors):
            raise ValueError(f"BlockGeometry needs Euclidean and Sphere factors, got {manifold!r}")
        self.manifold = manifold
        cols = []
        start = 0
        for f, is_sphere in zip(manifold.factors, spheres, strict=True):
            if is_sphere:
                col = torch.zeros(manifold.D)
                col[start : start + f.D] = 1.0
                cols.append(col)
            start += f.D
        self.has_sphere = bool(cols)
        self.block = torch.stack(cols, 1) if cols else torch.zeros(manifold.D, 0)
        self.block_t = self.block.T.contiguous()
        self.flat = (1.0 - self.block.sum(1)).reshape(1, -1)

    @staticmethod
    def supports(manifold: Manifold) -> bool:
        """Whether every factor is Euclidean or a sphere."""
        return all(isinstance(f, (Sphere, Euclidean)) for f in manifold.factors)

    def _spread(self, per_factor: Tensor) -> Tensor:
        return per_factor @ self.block_t.to(per_factor.dtype)

    def _sum(self, v: Tensor) -> Tensor:
        return v @ self.block.to(v.dtype)

    def proju(self, x: Tensor, u: Tensor) -> Tensor:
        """Tangent projection of u (N, D) at x (N, D)."""
        if not self.has_sphere:
            return u
        return u - self._spread(self._sum(x * u)) * x

    def projx(self, x: Tensor) -> Tensor:
        """Normalise the sphere factors of x (N, D)."""
        if not self.has_sphere:
            return x
        return x / (self._spread(self._sum(x * x).sqrt()) + self.flat.to(x.dtype))

    def expmap(self, x: Tensor, u: Tensor) -> Tensor:
        """Exponential map of tangent vectors u (N, D) at x (N, D)."""
        if not self.has_sphere:
            return x + u
        n = self._spread(self._sum(u * u).sqrt())
        n_safe = n.clamp_min(1e-12)
        return self.projx(torch.cos(n) * x + (torch.sin(n_safe) / n_safe) * u)


def geometry(manifold: Manifold) -> BlockGeometry | Manifold:
    """A :class:`BlockGeometry` where it applies, else the manifold itself (same methods)."""
    return BlockGeometry(manifold) if BlockGeometry.supports(manifold) else manifold


def _finite_or(values: Tensor, fill: float) -> Tensor:
    return torch.where(torch.isfinite(values), values, torch.full_like(values, fill))


def riemannian_map(
    objective: Callable[[Tensor], Tensor],
    manifold: Manifold,
    init: Tensor,
    num_to_optimize: int = 100,
    num_iter: int = 300,
    learning_rate: float | Sequence[float] = 0.01,
    optimizer: str = "adam",
    betas: tuple[float, float] = (0.9, 0.999),
    eps: float = 1e-8,
) -> MAPResult:
    r"""Maximise ``objective`` on ``manifold`` from the best of ``init`` by Riemannian ascent.

    Args:
        objective: maps points (K, D) to values (K,) to maximise (e.g. an unnormalised log
            posterior); differentiable in its input, rows independent.
        manifold: the manifold (a product, or a single factor).
        init: candidate starting points (N, D) on the manifold, e.g. prior draws.
        num_to_optimize: how many of the best candidates are optimised (at most N).
        num_iter: number of gradient steps.
        learning_rate: one step size for all factors, or one per factor, e.g. (0.008, 0.005)
            for R^3 x S^3.
        optimizer: ``"adam"`` (Riemannian Adam) or ``"sgd"`` (plain Riemannian gradient).
        betas, eps: Adam's coefficients.

    Returns:
        A :class:`MAPResult`; ``point`` lies on the manifold to 1e-6.
    """
    if optimizer not in ("adam", "sgd"):
        raise ValueError(f"optimizer must be 'adam' or 'sgd', got {optimizer!r}")
    if init.dim() != 2 or init.shape[1] != manifold.D:
        raise ValueError(f"init must have shape (N, {manifold.D}), got {tuple(init.shape)}")
    if num_to_optimize < 1 or num_iter < 0:
        raise ValueError(
            f"num_to_optimize must be >= 1 and num_iter >= 0, got {num_to_optimize}, {num_iter}"
        )
    rates = factor_step_sizes(manifold, learning_rate)
    geo = geometry(manifold)

    scores = _finite_or(evaluate_in_chunks(objective, init), float("-inf"))
    if not torch.isfinite(scores).any():
        raise ValueError("the objective is -inf or NaN at every initial point")
    k = min(int(num_to_optimize), init.shape[0])
    x = init[torch.topk(scores, k).indices].detach().clone()
    step_scale = torch.ones(k, 1, dtype=x.dtype)
    lr = factor_row(manifold, rates, x.dtype)
    m1 = torch.zeros_like(x)
    m2 = torch.zeros_like(x)

    def value_and_grad(points: Tensor) -> tuple[Tensor, Tensor]:
        points = points.detach().requires_grad_(True)
        val = objective(points)
        (grad,) = torch.autograd.grad(_finite_or(val, 0.0).sum(), points)
        return val.detach(), torch.nan_to_num(grad, nan=0.0, posinf=0.0, neginf=0.0)

    val, grad = value_and_grad(x)
    best_x, best_v = x.clone(), _finite_or(val, float("-inf"))
    history = [best_v.max()]
    prev_x, prev_v, prev_g = x, val, grad
    b1, b2 = betas
    with torch.no_grad():
        for t in range(1, num_iter + 1):
            rgrad = geo.proju(prev_x, prev_g)
            if optimizer == "adam":
                m1 = b1 * m1 + (1 - b1) * rgrad
                m2 = b2 * m2 + (1 - b2) * rgrad * rgrad
                direction = (m1 / (1 - b1**t)) / ((m2 / (1 - b2**t)).sqrt() + eps)
                direction = geo.proju(prev_x, direction)
            else:
                direction = rgrad
            x = geo.expmap(prev_x, lr * step_scale * direction)
            with torch.enable_grad():
                val, grad = value_and_grad(x)
            bad = ~torch.isfinite(val)
            if bad.any():
                # Undo the step for starts that left the support and halve their step size.
                x = torch.where(bad[:, None], prev_x, x)
                val = torch.where(bad, prev_v, val)
                grad = torch.where(bad[:, None], prev_g, grad)
                step_scale = torch.where(bad[:, None], 0.5 * step_scale, step_scale)
            if optimizer == "adam":
                m1 = geo.proju(x, m1)  # vector transport by projection
            improved = val > best_v
            best_x = torch.where(improved[:, None], x, best_x)
            best_v = torch.where(improved, val, best_v)
            history.append(best_v.max())
            prev_x, prev_v, prev_g = x, val, grad

    points = manifold.projx(best_x)
    values = _finite_or(evaluate_in_chunks(objective, points), float("-inf"))
    order = torch.argsort(values, descending=True)
    points, values = points[order], values[order]
    _check_on_manifold(manifold, points)
    return MAPResult(points[0], values[0], points, values, torch.stack(history))


def _check_on_manifold(manifold: Manifold, points: Tensor, atol: float = 1e-6) -> None:
    err = (manifold.projx(points) - points).abs().max()
    if not float(err) <= atol:
        raise RuntimeError(f"MAP points are off the manifold by {float(err):.3g} > {atol:g}")
