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

Box constraints (a prior uniform on a box :math:`[l, u]` over a Euclidean factor, e.g. the
position of a grasp) are handled by a *projected* step: after the exponential map the point is
clamped component-wise onto the box,

.. math:: \theta_{k+1} = \Pi_{[l, u]}\big(\exp_{\theta_k}(\alpha_i \, d_k)\big),
    \qquad \Pi_{[l, u]}(\theta)_j = \min(\max(\theta_j, l_j), u_j),

so the iterate stays on the support and keeps moving along the box's faces towards a maximiser
on the boundary (projected gradient ascent). :func:`support_box` reads the box off a prior. Any
other way of leaving the support (value :math:`-\infty` or NaN at a point the box does not
exclude) is undone and that start's step size halved: a fallback for supports that are not boxes.
With ``optimizer="sgd"`` a step that lowers the objective is undone the same way (backtracking):
the paper's fixed step sizes would otherwise oscillate around a sharp mode.

Protocol: score all initial points once, keep the ``num_to_optimize`` best, optimise them in one
batch (the loss is summed over independent starts, so each start sees its own gradient), keep the
best iterate of each start, and return the best overall. Returned points are projected onto the
manifold (and into the box).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor
from torch.distributions import Distribution, Independent, Uniform

from sbi_manifold.distributions import ProductDistribution, UniformBox
from sbi_manifold.manifolds import Euclidean, Manifold, Sphere

__all__ = [
    "BlockGeometry",
    "geometry",
    "MAPResult",
    "riemannian_map",
    "factor_step_sizes",
    "evaluate_in_chunks",
    "factor_row",
    "support_box",
    "project_box",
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
    inner products are :math:`((x \odot u) B) B^\top` (zero on Euclidean coordinates), so

    .. math::

        P_x u = u - ((x \odot u) B B^\top) \odot x, \qquad
        \exp_x(u) = \cos(n) \odot x + \operatorname{sinc}(n) \odot u,\quad
        n = \sqrt{(u \odot u) B}\, B^\top,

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


Bounds = tuple[Tensor, Tensor]


def _box_of(distribution: Distribution) -> Bounds | None:
    """Closed bounds (float64, shape (*batch, D)) of a box distribution, or None."""
    if isinstance(distribution, UniformBox):
        return distribution.low.double(), distribution.high.double()
    if (
        isinstance(distribution, Independent)
        and isinstance(distribution.base_dist, Uniform)
        and len(distribution.event_shape) == 1
        and distribution.reinterpreted_batch_ndims == 1
    ):  # sbi's BoxUniform; torch's Uniform gives log(0) at high, so stop one float below it
        base = distribution.base_dist
        high = base.high.double()
        return base.low.double(), torch.nextafter(high, torch.full_like(high, -torch.inf))
    if isinstance(distribution, ProductDistribution):
        parts = [_box_of(d) for d in distribution.distributions]
        if all(part is None for part in parts):
            return None
        batch = tuple(distribution.batch_shape)
        device = next(part[0].device for part in parts if part is not None)
        lows, highs = [], []
        for d, part in zip(distribution.distributions, parts, strict=True):
            n = int(d.event_shape[0])
            if part is None:
                inf = torch.full((n,), torch.inf, dtype=torch.float64, device=device)
                part = (-inf, inf)
            lows.append(part[0].double().expand(*batch, n))
            highs.append(part[1].double().expand(*batch, n))
        return torch.cat(lows, -1), torch.cat(highs, -1)
    return None


def _round_inward(low: Tensor, high: Tensor, dtype: torch.dtype) -> Bounds:
    """low, high cast to dtype, each rounded towards the inside of [low, high]."""
    lo, hi = low.to(dtype), high.to(dtype)
    lo = torch.where(lo.double() < low, torch.nextafter(lo, torch.full_like(lo, torch.inf)), lo)
    hi = torch.where(hi.double() > high, torch.nextafter(hi, torch.full_like(hi, -torch.inf)), hi)
    return lo, hi


def _euclidean_coordinates(manifold: Manifold) -> Tensor:
    """(D,) bool: True on the coordinates of Euclidean factors."""
    return torch.cat([torch.full((f.D,), isinstance(f, Euclidean)) for f in manifold.factors])


def support_box(
    distribution: Distribution, manifold: Manifold, dtype: torch.dtype = torch.float32
) -> Bounds | None:
    r"""The box :math:`[l, u]` a prior's support spans on the Euclidean factors of ``manifold``.

    Recognised boxes: :class:`~sbi_manifold.distributions.UniformBox`, sbi's ``BoxUniform``
    (``Independent(Uniform)``, whose support excludes ``high``: the bound is the largest float
    below it) and, factor by factor, :class:`~sbi_manifold.distributions.ProductDistribution`.
    Coordinates that are not on a Euclidean factor of ``manifold``, or whose factor is not a box,
    get :math:`l = -\infty, u = +\infty`. Bounds are cast to ``dtype`` and rounded inwards, so
    every point of the closed box ``[low, high]`` has a finite prior density.

    Args:
        distribution: the prior (for a conditional prior: its distribution for one context).
        manifold: the parameter manifold; ``manifold.D`` must equal the event size.
        dtype: dtype of the returned bounds (that of the iterates).

    Returns:
        ``(low, high)`` of shape (*batch_shape, D), or None when no coordinate is bounded.
    """
    if tuple(distribution.event_shape) != (manifold.D,):
        raise ValueError(
            f"distribution has event_shape {tuple(distribution.event_shape)} but the manifold "
            f"{manifold!r} has points of size {manifold.D}"
        )
    box = _box_of(distribution)
    if box is None:
        return None
    flat = _euclidean_coordinates(manifold).to(box[0].device)
    low = torch.where(flat, box[0], -torch.inf)
    high = torch.where(flat, box[1], torch.inf)
    if not (torch.isfinite(low).any() or torch.isfinite(high).any()):
        return None
    return _round_inward(low, high, dtype)


def project_box(x: Tensor, bounds: Bounds | None) -> Tensor:
    """Clamp points x (N, D) component-wise into the box ``bounds = (low, high)`` (broadcast
    against x); x itself when ``bounds`` is None."""
    if bounds is None:
        return x
    return torch.maximum(torch.minimum(x, bounds[1]), bounds[0])


def _check_bounds(manifold: Manifold, bounds: Bounds, init: Tensor) -> Bounds:
    """bounds as (1 or N, D) tensors of init's dtype, checked against the manifold."""
    low, high = (torch.as_tensor(b, dtype=init.dtype, device=init.device) for b in bounds)
    n, d = init.shape
    if low.shape != high.shape or low.shape not in ((d,), (1, d), (n, d)):
        raise ValueError(
            f"bounds must be (low, high) of shape ({d},) or ({n}, {d}), got "
            f"{tuple(low.shape)} and {tuple(high.shape)}"
        )
    low, high = low.reshape(-1, d), high.reshape(-1, d)
    if (low > high).any() or torch.isnan(low).any() or torch.isnan(high).any():
        raise ValueError("bounds must satisfy low <= high in every coordinate")
    curved = ~_euclidean_coordinates(manifold).to(init.device)
    if (torch.isfinite(low[:, curved]).any()) or torch.isfinite(high[:, curved]).any():
        raise ValueError(
            f"bounds may be finite only on the Euclidean factors of {manifold!r} (use -inf/inf "
            "on the others)"
        )
    return low, high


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
    bounds: Bounds | None = None,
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
        bounds: ``(low, high)``, each of shape (D,) or (N, D) (one box per initial point), a
            closed box on the Euclidean coordinates (``-inf``/``inf`` elsewhere, e.g. from
            :func:`support_box`). The initial points and every step are projected onto it.

    Returns:
        A :class:`MAPResult`; ``point`` lies on the manifold to 1e-6 and in ``bounds``.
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
    box = None if bounds is None else _check_bounds(manifold, bounds, init)
    init = project_box(init, box)

    scores = _finite_or(evaluate_in_chunks(objective, init), float("-inf"))
    if not torch.isfinite(scores).any():
        raise ValueError("the objective is -inf or NaN at every initial point")
    k = min(int(num_to_optimize), init.shape[0])
    kept = torch.topk(scores, k).indices
    x = init[kept].detach().clone()
    if box is not None and box[0].shape[0] > 1:
        box = (box[0][kept], box[1][kept])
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
            x = project_box(geo.expmap(prev_x, lr * step_scale * direction), box)
            with torch.enable_grad():
                val, grad = value_and_grad(x)
            bad = ~torch.isfinite(val)
            if optimizer == "sgd":
                # Fixed-length gradient steps overshoot where the objective is steep: a step
                # that lowers the objective is undone and that start's step halved
                # (backtracking), so plain gradient ascent never goes downhill.
                bad = bad | (val < prev_v)
            if bad.any():
                # Left a support that is not the box, or (sgd) went downhill: undo the step and
                # halve the step size.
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

    points = project_box(manifold.projx(best_x), box)
    values = _finite_or(evaluate_in_chunks(objective, points), float("-inf"))
    order = torch.argsort(values, descending=True)
    points, values = points[order], values[order]
    _check_on_manifold(manifold, points)
    return MAPResult(points[0], values[0], points, values, torch.stack(history))


def _check_on_manifold(manifold: Manifold, points: Tensor, atol: float = 1e-6) -> None:
    err = (manifold.projx(points) - points).abs().max()
    if not float(err) <= atol:
        raise RuntimeError(f"MAP points are off the manifold by {float(err):.3g} > {atol:g}")
