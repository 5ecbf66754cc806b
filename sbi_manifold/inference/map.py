r"""Riemannian maximisation of a log density on a product manifold (MAP and MLE).

To maximise :math:`f(\theta) = \log \hat r(\theta, x) + \log p(\theta)` (MAP; without the prior
term, the MLE) over :math:`\mathcal{M} = \mathcal{M}_1 \times \dots \times \mathcal{M}_m`
(Marlier et al. 2023, Sec. IV-D), the Euclidean gradient :math:`\nabla f` of the embedded point
is projected onto each factor's tangent space, :math:`\operatorname{grad} f = P_\theta \nabla f`
(the identity on :math:`\mathbb{R}^n`, :math:`I - \theta\theta^\top` on a sphere), and each factor
moves along its geodesic,

.. math:: \theta_{k+1} = \exp_{\theta_k}(\alpha_i \, d_k),

with its own step size :math:`\alpha_i` (the paper: 0.008 for position, 0.005 for orientation).
The direction :math:`d_k` is the Riemannian gradient (``optimizer="sgd"``, the paper's rule)
or Riemannian Adam (``optimizer="adam"``, Becigneul & Ganea 2019: the first moment carried along
by vector transport), which makes the step length insensitive to the scale of :math:`\nabla f`.
Two implementations of the same steps (``backend=``; :mod:`~sbi_manifold.inference.map_steps`):

- ``"geoopt"``: geoopt's optimisers. Every factor is one ``geoopt.ManifoldParameter``
  (``geoopt.Euclidean`` or ``geoopt.SphereExact``, whose retraction is the exponential map) in
  its own parameter group with its own step size; ``geoopt.optim.RiemannianSGD`` or
  ``geoopt.optim.RiemannianAdam`` (second moment: the squared Riemannian norm per factor).
- ``"block"`` (default): the steps written on whole (B, K, D) tensors with the product's block
  geometry (:class:`~sbi_manifold.manifolds.BlockGeometry`: one matrix product gives every
  factor's inner products, so no tensor is split per factor; Adam's second moment per
  coordinate).

Why ``"block"`` is the default (``benchmarks/map_speed.py --quick``, one thread, R^3 x S^3,
1000 draws scored, 10 optimised for 300 steps, 20-mode antipodal mixture prior, 64x2 head, on
the shared 2-core machine): both reach the same optimum (objective -4.4858 for both), and the
geoopt steps cost about 50% more CPU time (0.34 s against 0.22 s):
geoopt runs about 20 small tensor operations per factor per step where the block steps run
about 30 for all factors, and at ten points per step the time goes to the number of
operations, not their size.

Box constraints (a prior uniform on a box :math:`[l, u]` over a Euclidean factor, e.g. the
position of a grasp; :mod:`sbi_manifold.distributions.support`) are handled by a *projected*
step: after each optimiser step the point is clamped onto the box,
:math:`\theta_{k+1} = \Pi_{[l, u]}(\exp_{\theta_k}(\alpha_i d_k))`, so the iterate stays on the
support and slides along the box's faces towards a maximiser on the boundary. Any other way of
leaving the support (value :math:`-\infty` or NaN at a point the box does not exclude) is
undone and that start's step size halved; only the ``"geoopt"`` backend's ``"adam"`` stops
the start there instead (its optimiser keeps one step size per factor, and Adam's normalised
steps would repeat the same step). With ``"sgd"`` a step that lowers the
objective is undone the same way (backtracking): the paper's fixed steps would otherwise
oscillate around a sharp mode. The per-start step sizes of SGD are applied by scaling each
start's gradient, which is exactly a per-start learning rate for plain gradient steps.

Protocol: score all initial points once, keep the ``num_to_optimize`` best, optimise them in one
batch (the loss is summed over independent starts, so each start sees its own gradient), keep the
best iterate of each start, and return the best overall. Returned points are projected onto the
manifold (and into the box).

Batches of problems: ``init`` of shape ``(B, N, D)`` and an objective mapping ``(B, K, D)`` to
``(B, K)`` solve ``B`` independent problems (one per observation) in the same steps; the sum
over all starts of all problems is one loss, so every start still sees its own gradient.

Speed (the protocol above, ``benchmarks/map_speed.py --quick``, CPU time, one thread, best of
several repeats on the shared 2-core machine): 0.18 s with 1 start optimised and 0.22 s with 10
(head 64x2), 0.19 s and 0.23 s with a 128x2 head, against the 0.25 s target (0.25-0.30 s before
the head was folded, 0.39-0.47 s before the fused prior). Of a step, the head's forward and
backward pass takes ~0.27 ms at ten points (0.081 s over 300 steps, measured alone; 0.13 s
unfolded), the prior's value and gradient ~0.12 ms (0.036 s). What made the difference: the
ratio network evaluated at a fixed observation folds the observation and its feature map into
its first layer (:mod:`sbi_manifold.folding`), the prior's density returns its gradient with
its value (one autograd node for the whole product instead of about ten:
:mod:`~sbi_manifold.distributions.fused`), the block geometry needs one matrix product per
factor sum, the Adam update runs in place on the (B K, D) matrix of all starts without Python
numbers inside tensor operations (each costs a conversion), the finiteness of the values is
checked on their sum (no masking node in the graph), and the best iterate of each start is
picked once after the loop. geoopt's optimisers on the same problem take 0.32-0.39 s.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from sbi_manifold.distributions.support import (
    Bounds,
    euclidean_coordinates,
    project_box,
    support_box,
)
from sbi_manifold.inference.map_steps import (
    Stopping,
    block_steps,
    finite_or,
    geoopt_factors,
    geoopt_steps,
)
from sbi_manifold.manifolds import (
    BlockGeometry,
    Manifold,
    factor_row,
)

__all__ = [
    "MAPResult",
    "Stopping",
    "riemannian_map",
    "factor_step_sizes",
    "evaluate_in_chunks",
    "geoopt_factors",
    "factor_row",
    "support_box",
    "project_box",
]


@dataclass
class MAPResult:
    """Outcome of :func:`riemannian_map`.

    Attributes:
        point: the best point, shape (D,) (or (B, D) for a batch of problems).
        value: its objective value, shape () (or (B,)).
        points: the best iterate of every optimised start, shape (K, D) (or (B, K, D)), best
            first.
        values: their objective values, shape (K,) (or (B, K)), descending.
        history: the best objective value over all starts after each step taken, shape
            (steps + 1,) (or (B, steps + 1)); ``steps`` is ``num_iter`` unless ``stop`` ended
            the steps sooner.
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


def evaluate_in_chunks(
    fn: Callable[[Tensor], Tensor], theta: Tensor, chunk: int = 8192, dim: int = 0
) -> Tensor:
    """fn over theta in chunks along ``dim`` without gradients: (N, D) -> (N,), or along
    dim=1, (B, N, D) -> (B, N)."""
    with torch.no_grad():
        return torch.cat([fn(t) for t in torch.split(theta, chunk, dim=dim)], dim=dim)


def _check_bounds(manifold: Manifold, bounds: Bounds, init: Tensor) -> Bounds:
    """bounds as (B or 1, N or 1, D) tensors of init's dtype (init (B, N, D)), checked."""
    low, high = (torch.as_tensor(b, dtype=init.dtype, device=init.device) for b in bounds)
    b, n, d = init.shape
    allowed = {(d,), (1, d), (n, d), (b, 1, d), (b, n, d), (1, 1, d)}
    if low.shape != high.shape or tuple(low.shape) not in allowed:
        raise ValueError(
            f"bounds must be (low, high) of shape ({d},) or ({n}, {d}) (one box per initial "
            f"point), or for {b} problems ({b}, 1, {d}) or ({b}, {n}, {d}); got "
            f"{tuple(low.shape)} and {tuple(high.shape)}"
        )
    if low.dim() < 3:
        low, high = low.reshape(1, -1, d), high.reshape(1, -1, d)
    if (low > high).any() or torch.isnan(low).any() or torch.isnan(high).any():
        raise ValueError("bounds must satisfy low <= high in every coordinate")
    curved = ~euclidean_coordinates(manifold).to(init.device)
    if torch.isfinite(low[..., curved]).any() or torch.isfinite(high[..., curved]).any():
        raise ValueError(
            f"bounds may be finite only on the Euclidean factors of {manifold!r} (use -inf/inf "
            "on the others)"
        )
    return low, high


def _gather_rows(values: Tensor, index: Tensor) -> Tensor:
    """values (B, N, D) at index (B, K) -> (B, K, D)."""
    return values.gather(1, index[..., None].expand(*index.shape, values.shape[-1]))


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
    backend: str = "block",
    stop: Stopping | None = None,
) -> MAPResult:
    r"""Maximise ``objective`` on ``manifold`` from the best of ``init`` by Riemannian ascent.

    Args:
        objective: maps points (K, D) to values (K,) to maximise (e.g. an unnormalised log
            posterior); for a batch of problems, (B, K, D) to (B, K). Differentiable in its
            input, rows independent.
        manifold: the manifold (a product, or a single factor).
        init: candidate starting points (N, D) on the manifold, e.g. prior draws; or (B, N, D)
            for B problems at once.
        num_to_optimize: how many of the best candidates are optimised (at most N), per
            problem.
        num_iter: number of gradient steps.
        learning_rate: one step size for all factors, or one per factor, e.g. (0.008, 0.005)
            for R^3 x S^3.
        optimizer: ``"adam"`` (geoopt's RiemannianAdam) or ``"sgd"`` (RiemannianSGD, plain
            Riemannian gradient steps with backtracking).
        betas, eps: Adam's coefficients.
        bounds: ``(low, high)``, each of shape (D,) or (N, D) (one box per initial point), or
            (B, 1, D) / (B, N, D) for a batch of problems: a closed box on the Euclidean
            coordinates (``-inf``/``inf`` elsewhere, e.g. from :func:`support_box`). The initial
            points and every step are projected onto it.
        backend: ``"geoopt"`` (geoopt's optimisers, one parameter group per factor) or
            ``"block"`` (the same steps on whole tensors with the product's block geometry; see
            the module docstring for the speed of each).
        stop: end the steps before ``num_iter`` once no start gains more than
            ``stop.tolerance`` in ``stop.patience`` steps (:class:`Stopping`; all the problems
            of a batch are checked together); None: all ``num_iter`` steps.

    Returns:
        A :class:`MAPResult`; ``point`` lies on the manifold to 1e-6 and in ``bounds``.

    Raises:
        ValueError: bad arguments, or an objective that is -inf or NaN at every initial point
            (of some problem, named by its index), or ``init`` not finite or off the manifold.
    """
    if optimizer not in ("adam", "sgd"):
        raise ValueError(f"optimizer must be 'adam' or 'sgd', got {optimizer!r}")
    if backend not in ("geoopt", "block"):
        raise ValueError(f"backend must be 'geoopt' or 'block', got {backend!r}")
    if backend == "block" and not BlockGeometry.supports(manifold):
        raise ValueError(f"backend='block' needs Euclidean and sphere factors, got {manifold!r}")
    if not isinstance(init, Tensor) or init.dim() not in (2, 3) or init.shape[-1] != manifold.D:
        shape = tuple(init.shape) if isinstance(init, Tensor) else type(init).__name__
        raise ValueError(
            f"init must have shape (N, {manifold.D}) or (B, N, {manifold.D}), got {shape}"
        )
    if init.shape[-2] == 0 or (init.dim() == 3 and init.shape[0] == 0):
        raise ValueError(f"init must hold at least one point, got shape {tuple(init.shape)}")
    manifold.check(init, "init")  # scores off the manifold would pick the wrong starts
    if num_to_optimize < 1 or num_iter < 0:
        raise ValueError(
            f"num_to_optimize must be >= 1 and num_iter >= 0, got {num_to_optimize}, {num_iter}"
        )
    if stop is not None and not (stop.patience >= 1 and stop.tolerance >= 0):
        raise ValueError(f"stop needs patience >= 1 and tolerance >= 0, got {stop}")
    batched = init.dim() == 3
    fn = objective if batched else (lambda t: objective(t[0])[None])
    init = init if batched else init[None]
    rates = factor_step_sizes(manifold, learning_rate)
    box = None if bounds is None else _check_bounds(manifold, bounds, init)
    init = project_box(init, box)

    scores = finite_or(evaluate_in_chunks(fn, init, dim=1), float("-inf"))
    dead = ~torch.isfinite(scores).any(-1)
    if dead.any():
        where = f" of problem {int(torch.nonzero(dead)[0])}" if batched else ""
        raise ValueError(f"the objective is -inf or NaN at every initial point{where}")
    k = min(int(num_to_optimize), init.shape[1])
    kept = torch.topk(scores, k, dim=-1).indices
    x = _gather_rows(init, kept).detach()
    if box is not None and box[0].shape[1] > 1:
        box = tuple(_gather_rows(b.expand(init.shape[0], -1, -1), kept) for b in box)

    if backend == "geoopt":
        best_x, history = geoopt_steps(
            fn, manifold, x, box, rates, optimizer, betas, eps, num_iter, stop
        )
    else:
        # The block steps run on the (B K, D) matrix of all starts; one problem's objective
        # takes it as it is, without reshaping nodes in its graph.
        b, k, d = x.shape
        flat_fn = objective if not batched else (lambda t: objective(t.view(b, k, d)).reshape(-1))
        best_x, history = block_steps(
            flat_fn, manifold, x, box, rates, optimizer, betas, eps, num_iter, stop
        )
    points = project_box(manifold.projx(best_x), box)
    values = finite_or(evaluate_in_chunks(fn, points, dim=1), float("-inf"))
    order = torch.argsort(values, dim=-1, descending=True)
    points, values = _gather_rows(points, order), values.gather(1, order)
    _check_on_manifold(manifold, points)
    if isinstance(history, list):  # geoopt's steps: one (B, K) tensor per step
        history = torch.stack(history, -1)
    history_t = history.max(-2).values
    result = MAPResult(points[:, 0], values[:, 0], points, values, history_t)
    if not batched:
        result = MAPResult(*(t[0] for t in (result.point, result.value, result.points,
                                             result.values, result.history)))  # fmt: skip
    return result


def _check_on_manifold(manifold: Manifold, points: Tensor, atol: float = 1e-6) -> None:
    err = (manifold.projx(points) - points).abs().max()
    if not float(err) <= atol:
        raise RuntimeError(f"MAP points are off the manifold by {float(err):.3g} > {atol:g}")
