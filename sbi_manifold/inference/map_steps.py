r"""The two implementations of the MAP's Riemannian steps (see
:mod:`sbi_manifold.inference.map` for the mathematics, the protocol and their speed).

:func:`block_steps` runs the steps on the (B K, D) matrix of all starts with the product's block
geometry (the default); :func:`geoopt_steps` runs them through geoopt's optimisers, one
``ManifoldParameter`` and parameter group per factor. Both take the objective, the manifold,
the starts (B, K, D), the box (or None), one step size per factor, the optimiser's name and
coefficients, the number of steps and the stopping rule (:class:`Stopping`, or None for all
the steps), and return the best iterate of every start (B, K, D) and the per-step best values.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import geoopt
import torch
from torch import Tensor

from sbi_manifold.distributions.support import Bounds, project_box
from sbi_manifold.manifolds import Euclidean, Manifold, Sphere, factor_row, geometry

__all__ = ["Stopping", "block_steps", "geoopt_steps", "geoopt_factors", "finite_or"]


class Stopping(NamedTuple):
    r"""Stop the steps once no start gains more than ``tolerance`` in ``patience`` steps:
    after step :math:`t \ge` ``patience``, when :math:`\max_k (b_{k,t} - b_{k,t-p}) \le`
    ``tolerance`` for the running best values :math:`b_{k,t}` of every start :math:`k`.

    The best value of a start never falls, so what a stop forgoes is what the remaining steps
    would have gained: on the grasp planner's objective (at most 100 SGD steps from the best of
    1,000 prior draws, 30 test scenes) ``Stopping(1e-4, 20)`` stops after 43 steps on average
    and forgoes at most 7.2e-5 of the log posterior (``benchmarks/plan_time.py``).

    With SGD (backtracking) every step raises the value or is undone, so a stall is where the
    steps have converged; Adam's values oscillate about the mode, and its running best can
    stall short of it for a few steps: give it a longer patience."""

    tolerance: float
    patience: int = 20


def _stalled(running: list[Tensor], stop: Stopping | None) -> bool:
    """Whether the running best values (one (B K,) tensor per step so far) meet ``stop``."""
    if stop is None or len(running) <= stop.patience:
        return False
    gain = (running[-1] - running[-1 - stop.patience]).max()
    return bool(gain <= stop.tolerance)  # NaN (a start still at -inf) never stops


def finite_or(values: Tensor, fill: float) -> Tensor:
    """values with every non-finite entry replaced by fill."""
    return torch.where(torch.isfinite(values), values, torch.full_like(values, fill))


def geoopt_factors(manifold: Manifold) -> list[geoopt.Manifold]:
    """The geoopt manifold of each factor: ``Euclidean(ndim=1)`` for R^n, ``SphereExact()``
    (retraction = exponential map) for spheres and quaternions, else ``factor.to_geoopt()``."""
    out = []
    for f in manifold.factors:
        if isinstance(f, Euclidean):
            out.append(geoopt.Euclidean(ndim=1))
        elif isinstance(f, Sphere):
            out.append(geoopt.SphereExact())
        else:
            out.append(f.to_geoopt())
    return out


def geoopt_steps(fn, manifold, x, box, rates, optimizer, betas, eps, num_iter, stop=None):
    """The steps through geoopt: one ManifoldParameter and parameter group per factor.

    Returns the best iterate of every start (B, K, D) and the per-step best values.
    """
    params = [
        geoopt.ManifoldParameter(part.clone(), manifold=m)
        for part, m in zip(manifold.split(x), geoopt_factors(manifold), strict=True)
    ]
    groups = [{"params": [p], "lr": r} for p, r in zip(params, rates, strict=True)]
    if optimizer == "adam":
        opt: torch.optim.Optimizer = geoopt.optim.RiemannianAdam(groups, betas=betas, eps=eps)
    else:
        opt = geoopt.optim.RiemannianSGD(groups, lr=rates[0])
    boxes = [None] * len(params) if box is None else _split_box(manifold, box)
    scale = torch.ones(x.shape[:-1] + (1,), dtype=x.dtype, device=x.device)
    active = torch.ones(x.shape[:-1], dtype=torch.bool, device=x.device)

    sgd = optimizer == "sgd"
    frozen = False  # some Adam start was stopped (see the module docstring)

    def evaluate() -> tuple[Tensor, list[Tensor]]:
        val = fn(torch.cat(params, -1))
        # Gradients with respect to the points only: the objective's own parameters (network
        # weights) need none, and backward() would compute them too.
        grads = torch.autograd.grad((-finite_or(val, 0.0)).sum(), params)
        return val.detach(), [torch.nan_to_num(g, nan=0.0, posinf=0.0, neginf=0.0) for g in grads]

    val, grads = evaluate()
    best_x, best_v = x.clone(), finite_or(val, float("-inf"))
    history = [best_v]
    prev_x, prev_v, prev_g = x, val, grads
    for _ in range(num_iter):
        for p, g in zip(params, prev_g, strict=True):
            p.grad = g * scale if sgd else g
        opt.step()
        with torch.no_grad():
            for p, b, old in zip(params, boxes, manifold.split(prev_x), strict=True):
                if b is not None:
                    p.copy_(project_box(p, b))
                if frozen:
                    p.copy_(torch.where(active[..., None], p, old))
        val, grads = evaluate()
        with torch.no_grad():
            bad = ~torch.isfinite(val)
            if sgd:
                # Fixed-length gradient steps overshoot where the objective is steep: a step
                # that lowers the objective is undone and that start's step halved.
                bad = bad | (val < prev_v)
            if bad.any():
                for p, old in zip(params, manifold.split(prev_x), strict=True):
                    p.copy_(torch.where(bad[..., None], old, p))
                val = torch.where(bad, prev_v, val)
                grads = [
                    torch.where(bad[..., None], a, b) for a, b in zip(prev_g, grads, strict=True)
                ]
                if sgd:
                    scale = torch.where(bad[..., None], 0.5 * scale, scale)
                else:
                    active, frozen = active & ~bad, True
            now = torch.cat([p.detach() for p in params], -1)
            improved = val > best_v
            best_x = torch.where(improved[..., None], now, best_x)
            best_v = torch.where(improved, val, best_v)
            history.append(best_v)
            prev_x, prev_v, prev_g = now, val, grads
            if _stalled(history, stop):
                break
    return best_x, history


def block_steps(fn, manifold, x, box, rates, optimizer, betas, eps, num_iter, stop=None):
    """The same steps written on whole tensors with the product's block geometry
    (:class:`~sbi_manifold.manifolds.BlockGeometry`); Adam's second moment is per coordinate.

    ``fn`` maps the (B K, D) matrix of all starts to (B K,) values; ``x`` is (B, K, D). The
    loop has about 35 tensor operations per step besides the objective, mostly in place and
    with no Python number inside a tensor operation (each costs a conversion): at ten points a
    step's time is their dispatch. Returns the best iterate of every start (B, K, D) and the
    running best value of every start after each step taken (B, K, steps + 1; steps is
    ``num_iter`` unless ``stop`` ended them sooner).
    """
    geo = geometry(manifold)
    sgd = optimizer == "sgd"
    shape = x.shape
    flat_shape = (shape[0] * shape[1], shape[2])
    x = x.detach().reshape(flat_shape).clone()
    lr = factor_row(manifold, rates, x.dtype).to(x.device).expand(flat_shape).clone()
    if box is not None:
        low, high = (b.expand(shape).reshape(flat_shape) for b in box)
    m1, m2 = torch.zeros_like(x), torch.zeros_like(x)
    ones, zero = torch.ones_like(x), x.new_zeros(())

    def evaluate(points: Tensor) -> tuple[Tensor, Tensor, Tensor | None]:
        """Objective (B K,), its gradient (B K, D), zero where the value is not finite, and the
        mask of non-finite values (None when all are finite, the usual case, checked on their
        sum so that the graph needs no masking node)."""
        points.requires_grad_(True)
        val = fn(points)
        total = val.sum()
        bad = None
        if not math.isfinite(total.item()):
            bad = ~torch.isfinite(val)
            total = torch.where(bad, zero, val).sum()
        (grad,) = torch.autograd.grad(total, points)
        return val.detach(), torch.nan_to_num_(grad, nan=0.0, posinf=0.0, neginf=0.0), bad

    val, grad, _ = evaluate(x)
    x = x.detach()
    # NaN or +inf starts count as -inf: a step from them is kept if it reaches a finite value.
    val = finite_or(val, float("-inf"))
    # Every iterate and value is kept (a few kB); the best of each start is picked at the end.
    iterates, values = [x], [val]
    running = [val]  # the best value of each start so far, for ``stop``
    b1, b2 = betas
    with torch.no_grad():
        for t in range(1, num_iter + 1):
            rgrad = geo.proju(x, grad)
            if sgd:
                step = rgrad * lr
            else:
                m1.lerp_(rgrad, 1.0 - b1)
                m2.lerp_(rgrad * rgrad, 1.0 - b2)
                # lr (m1 / c1) / (sqrt(m2 / c2) + eps) = lr (sqrt(c2) / c1) m1 / (sqrt(m2) +
                # eps sqrt(c2)), c_i = 1 - b_i^t the bias corrections.
                root_c2 = math.sqrt(1.0 - b2**t)
                denom = m2.sqrt().add_(ones, alpha=eps * root_c2)
                step = torch.addcdiv(zero, m1, denom, value=root_c2 / (1.0 - b1**t))
                step = geo.proju(x, step.mul_(lr))
            new = geo.expmap(x, step)
            if box is not None:
                new = torch.clamp(new, low, high)
            with torch.enable_grad():
                new_val, new_grad, bad = evaluate(new)
            new = new.detach()
            if sgd:
                # Fixed-length steps overshoot where the objective is steep: a step that
                # lowers the objective is undone and that start's step halved.
                worse = new_val < val
                bad = worse if bad is None else bad | worse
            if bad is not None and bad.any():
                new = torch.where(bad[:, None], x, new)
                new_val = torch.where(bad, val, new_val)
                new_grad = torch.where(bad[:, None], grad, new_grad)
                lr = torch.where(bad[:, None], 0.5 * lr, lr)
            x, val, grad = new, new_val, new_grad
            if not sgd:
                m1 = geo.proju(x, m1)  # vector transport by projection
            iterates.append(x)
            values.append(val)
            if stop is not None:
                running.append(torch.maximum(running[-1], val))
                if _stalled(running, stop):
                    break
        values_t = torch.stack(values)  # (T + 1, B K)
        first_best = values_t.argmax(0)  # the first maximum: the earliest best iterate
        best_x = torch.stack(iterates)[first_best, torch.arange(x.shape[0], device=x.device)]
        history = values_t.cummax(0).values.T.reshape(*shape[:2], -1)
    return best_x.reshape(shape), history


def _split_box(manifold: Manifold, box: Bounds) -> list[Bounds | None]:
    """Per-factor bounds (None for factors without a finite bound)."""
    out: list[Bounds | None] = []
    for low, high in zip(manifold.split(box[0]), manifold.split(box[1]), strict=True):
        finite = torch.isfinite(low).any() or torch.isfinite(high).any()
        out.append((low, high) if finite else None)
    return out
