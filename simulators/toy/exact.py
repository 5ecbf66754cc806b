r"""A ratio estimator that is exact for a toy task: the reference for testing inference.

For a task with a known likelihood, :math:`\log p(x \mid \theta)` equals the true log ratio
:math:`\log p(x \mid \theta) - \log p(x)` up to a constant in :math:`\theta`; MAP, MLE, MCMC,
importance resampling and HPD coverage are all invariant to that constant. Wrapping the
likelihood in the ratio-estimator protocol lets them be checked against closed form, with no
training in the way.
"""

from __future__ import annotations

from torch import Tensor

from sbi_manifold.estimator import RatioEstimator
from simulators.toy.base import ToyTask

__all__ = ["ExactRatioEstimator"]


class ExactRatioEstimator(RatioEstimator):
    """log r(theta, x) = log p(x | theta) of a toy task (exact up to a constant in theta).

    Args:
        task: a :class:`~simulators.toy.base.ToyTask`.

    The embedding of x is x itself (flattened), so embedding_dim = prod(x_shape).
    """

    def __init__(self, task: ToyTask) -> None:
        size = 1
        for s in task.x_shape:
            size *= s
        super().__init__(task.manifold, task.x_shape, None, embedding_dim=size)
        self.task = task

    def embed(self, x: Tensor, context: Tensor | None = None) -> Tensor:
        """x (*B, *x_shape) -> (*B, prod(x_shape))."""
        self.check_context(context)
        n = len(self.x_shape)
        return x.reshape(*x.shape[: x.dim() - n], self.embedding_dim)

    def log_ratio_from_embedding(self, theta: Tensor, embedding: Tensor) -> Tensor:
        """log p(x | theta), shape broadcast(S, S') for theta (*S, D), embedding (*S', E)."""
        x = embedding.reshape(*embedding.shape[:-1], *self.x_shape)
        return self.task.log_likelihood(theta, x)
