r"""Log densities that compute their gradient in the same pass: one autograd node per call.

The MAP evaluates the prior's density and its gradient at every step (300 times per estimate),
MCMC at every proposal. Written with tensor operations, a mixture density costs about 30
autograd nodes forward and as many backward; each costs microseconds of dispatch, which is
most of the time at ten points. A distribution may instead offer

.. code-block:: python

    def _value_and_grad(self, value, need_grad):  # value (..., d)
        return log_p, grad  # log_p (...,), grad (..., d) or None (a zero gradient)

and return ``fused_log_prob(value, self._value_and_grad)`` from ``log_prob``:
:class:`_FusedLogProb` runs it once, stores the gradient and returns it, scaled by the
incoming gradient, in the backward pass. Without a gradient to track (``value`` not requiring
one, or under ``torch.no_grad``) the function runs with ``need_grad=False`` and no node is made.
The gradient is with respect to the ambient coordinates; on a sphere only its tangential part
(the Riemannian gradient) is meaningful, and any formula for the density that agrees on the
sphere may be differentiated.

The gradient returned is that of ``value`` only: parameters of the distribution get none, so
a distribution takes this path only when none of its parameters requires a gradient (a prior),
see ``_fusable``. The node is differentiable once: a gradient taken with ``create_graph=True``
(a Hessian, ``torch.autograd.functional.hessian``, a gradient penalty) raises rather than
giving a second derivative of zero.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor
from torch.distributions import Distribution

__all__ = ["fused_log_prob", "fusable"]

ValueAndGrad = Callable[[Tensor, bool], tuple[Tensor, Tensor | None]]

SECOND_DERIVATIVE_ERROR = (
    "this log density computes its gradient in one pass (sbi_manifold.distributions.fused) and "
    "is differentiable once: its second derivative (create_graph=True, "
    "torch.autograd.functional.hessian) would come out as zero. For second derivatives, "
    "evaluate a copy whose parameters require a gradient, which takes the autograd path"
)


class _FusedLogProb(torch.autograd.Function):
    """log p from ``fn(value, True)``; the backward pass returns ``grad_output * grad``."""

    @staticmethod
    def forward(ctx, value: Tensor, fn: ValueAndGrad) -> Tensor:  # noqa: D102
        lp, grad = fn(value, True)
        ctx.grad = grad
        ctx.value_shape = value.shape
        return lp

    @staticmethod
    def backward(ctx, grad_output: Tensor) -> tuple[Tensor, None]:  # noqa: D102
        grad = ctx.grad
        if grad is None:  # a constant density: its derivatives of every order are zero
            return grad_output.new_zeros(ctx.value_shape), None
        # The engine enables grad mode in a backward pass exactly when it builds a graph of the
        # gradient (create_graph=True: a Hessian, a gradient penalty). The stored gradient has
        # no graph, so its derivative would come out as zero: refuse instead.
        if torch.is_grad_enabled():
            raise RuntimeError(SECOND_DERIVATIVE_ERROR)
        grad = grad_output.unsqueeze(-1) * grad
        if grad.shape != ctx.value_shape:
            grad = grad.sum_to_size(ctx.value_shape)
        return grad, None


def fused_log_prob(value: Tensor, fn: ValueAndGrad) -> Tensor:
    """``fn(value, need_grad)[0]``, differentiable in ``value`` through ``fn``'s gradient."""
    if value.requires_grad and torch.is_grad_enabled():
        return _FusedLogProb.apply(value, fn)
    return fn(value, False)[0]


def fusable(distribution: Distribution) -> bool:
    """Whether ``distribution`` offers ``_value_and_grad`` and none of its parameters needs a
    gradient (then ``fused_log_prob`` gives the gradient of its density)."""
    check = getattr(distribution, "_fusable", None)
    return check is not None and bool(check())
