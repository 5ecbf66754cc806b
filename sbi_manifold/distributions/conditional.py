r"""Conditional priors p(theta | c): callables from a batch of contexts to a distribution.

A *conditional prior* is any callable ``prior(context) -> Distribution`` such that for a
context tensor of shape (B, *C) the returned distribution has ``batch_shape == (B,)`` and
``event_shape == (D,)``: row b of a sample or of ``log_prob`` belongs to context b. Example,
the grasp prior p(h | V) = U_box(x; bbox(V)) PS-mixture(q):

.. code-block:: python

    def grasp_prior(bbox: Tensor) -> Distribution:  # bbox (B, 2, 3): low and high corners
        box = UniformBox(bbox[:, 0], bbox[:, 1])
        return ProductDistribution([box, orientation_prior.expand((len(bbox),))])

``is_conditional_prior`` tells such callables from plain distributions, ``as_conditional``
turns a plain prior into one that ignores its context, and ``check_conditional_prior`` calls a
prior and verifies the shape contract.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch
from torch import Tensor
from torch.distributions import Distribution

__all__ = [
    "ConditionalPrior",
    "ConstantConditionalPrior",
    "as_conditional",
    "is_conditional_prior",
    "check_conditional_prior",
]


@runtime_checkable
class ConditionalPrior(Protocol):
    """Protocol: ``__call__(context (B, *C)) -> Distribution`` of batch_shape (B,), event (D,)."""

    def __call__(self, context: Tensor) -> Distribution: ...


class ConstantConditionalPrior:
    """A prior that ignores its context: ``prior(context)`` is ``base.expand((B,))``.

    Args:
        base: a distribution with ``batch_shape == ()`` and a 1-D event.
    """

    def __init__(self, base: Distribution) -> None:
        if not isinstance(base, Distribution):
            raise ValueError(f"base must be a torch Distribution, got {type(base).__name__}")
        if base.batch_shape != torch.Size():
            raise ValueError(f"base must have batch_shape (), got {tuple(base.batch_shape)}")
        self.base = base

    def __call__(self, context: Tensor) -> Distribution:
        return self.base.expand(torch.Size((context.shape[0],)))

    def __repr__(self) -> str:
        return f"ConstantConditionalPrior({self.base!r})"


def is_conditional_prior(prior: object) -> bool:
    """True for callables that are not distributions (i.e. conditional priors)."""
    return callable(prior) and not isinstance(prior, Distribution)


def as_conditional(prior: Distribution | ConditionalPrior) -> ConditionalPrior:
    """Return ``prior`` if it is conditional, else a context-ignoring wrapper of it."""
    if is_conditional_prior(prior):
        return prior  # type: ignore[return-value]
    return ConstantConditionalPrior(prior)  # type: ignore[arg-type]


def check_conditional_prior(prior: ConditionalPrior, context: Tensor) -> Distribution:
    """Call ``prior(context)`` and check it returns batch_shape (B,) and a 1-D event.

    Raises:
        ValueError: naming what came back when the contract is broken.
    """
    if not isinstance(context, Tensor) or context.dim() < 1:
        raise ValueError("context must be a tensor of shape (B, *C)")
    dist = prior(context)
    if not isinstance(dist, Distribution):
        raise ValueError(f"prior(context) must return a Distribution, got {type(dist).__name__}")
    b = context.shape[0]
    if dist.batch_shape != torch.Size((b,)) or len(dist.event_shape) != 1:
        raise ValueError(
            f"prior(context) for a context of shape {tuple(context.shape)} must have "
            f"batch_shape ({b},) and a 1-D event_shape, got batch_shape "
            f"{tuple(dist.batch_shape)} and event_shape {tuple(dist.event_shape)}"
        )
    return dist
