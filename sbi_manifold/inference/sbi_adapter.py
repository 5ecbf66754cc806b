r"""Use a ratio estimator trained by sbi (``NRE_A``, ``BNRE``, ...) with this library.

sbi's ``RatioEstimator`` computes
:math:`\log r(\theta, x) = g([e_\theta(\theta), e_x(x)])` with ``net`` :math:`g`,
``embedding_net_theta`` :math:`e_\theta` and ``embedding_net_x`` :math:`e_x`.
:class:`SBIRatioEstimator` exposes the same function through this library's protocol:
``embed(x)`` is :math:`e_x(x)` and ``log_ratio_from_embedding(theta, e)`` is
:math:`g([e_\theta(T(\theta)), e])`, so the observation is embedded once for many parameters.
:math:`T` is an optional map from manifold points to the parameterisation sbi was trained on
(e.g. spherical angles for :math:`S^2`); by default sbi saw the ambient coordinates themselves.
Estimators that override sbi's ``unnormalized_log_ratio`` are called as a whole instead
(the "embedding" is then the flattened observation).

sbi's estimators know no context, so ``context`` must be ``None``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import torch
from torch import Tensor, nn

from sbi_manifold.estimator import (
    RatioEstimator,
    batch_shape_of,
    broadcast_theta_embedding,
)

if TYPE_CHECKING:
    from sbi_manifold.manifolds import Manifold

__all__ = ["SBIRatioEstimator"]


def _uses_default_combination(estimator: nn.Module) -> bool:
    from sbi.neural_nets.ratio_estimators import RatioEstimator as SbiRatioEstimator

    cls = type(estimator)
    return all(
        getattr(cls, name) is getattr(SbiRatioEstimator, name)
        for name in ("unnormalized_log_ratio", "combine_theta_and_x", "forward")
    )


class SBIRatioEstimator(RatioEstimator):
    """Wrap an sbi ``RatioEstimator`` so that it satisfies :class:`RatioEstimator`.

    Args:
        estimator: the ``sbi.neural_nets.ratio_estimators.RatioEstimator`` returned by
            ``NRE_A(...).append_simulations(theta, x).train()`` (or ``BNRE``).
        manifold: the manifold of the parameters this estimator is queried with.
        theta_transform: map ``(N, D) -> (N, *sbi_theta_shape)`` from manifold points to the
            parameters sbi was trained on; ``None`` if sbi was trained on the points themselves.
    """

    def __init__(
        self,
        estimator: nn.Module,
        manifold: Manifold,
        theta_transform: Callable[[Tensor], Tensor] | None = None,
    ) -> None:
        from sbi.neural_nets.ratio_estimators import RatioEstimator as SbiRatioEstimator

        if not isinstance(estimator, SbiRatioEstimator):
            raise ValueError(
                f"estimator must be an sbi RatioEstimator, got {type(estimator).__name__}."
            )
        x_shape = tuple(estimator.x_shape)
        theta_shape = tuple(estimator.theta_shape)
        super().__init__(manifold, x_shape, None)
        if theta_transform is None and theta_shape != (self.theta_dim,):
            raise ValueError(
                f"sbi's estimator takes theta of shape {theta_shape} but the manifold has "
                f"D = {self.theta_dim}: pass theta_transform."
            )
        self.sbi_estimator = estimator
        self.theta_transform = theta_transform
        self.split_embedding = _uses_default_combination(estimator)
        if self.split_embedding:
            was_training = estimator.training
            estimator.eval()
            with torch.no_grad():
                out = estimator.embedding_net_x(torch.zeros(2, *x_shape))
            estimator.train(was_training)
            self.embedding_dim = int(out.reshape(2, -1).shape[1])
        else:
            self.embedding_dim = int(torch.Size(x_shape).numel())

    def _sbi_theta(self, theta: Tensor) -> Tensor:
        return theta if self.theta_transform is None else self.theta_transform(theta)

    def embed(self, x: Tensor, context: Tensor | None = None) -> Tensor:
        """``x (*B, *x_shape)`` -> ``(*B, E)``; ``context`` must be ``None``."""
        if context is not None:
            raise ValueError("sbi ratio estimators take no context; pass context=None.")
        batch = batch_shape_of(x, self.x_shape, "x")
        flat = x.reshape(-1, *self.x_shape)
        if self.split_embedding:
            return self.sbi_estimator.embedding_net_x(flat).reshape(*batch, -1)
        return flat.reshape(*batch, -1)

    def log_ratio_from_embedding(self, theta: Tensor, embedding: Tensor) -> Tensor:
        """``theta (*S, D)``, ``embedding (*S', E)`` -> sbi's log ratio ``broadcast(S, S')``."""
        theta_flat, emb_flat, batch = broadcast_theta_embedding(theta, embedding, self.theta_dim)
        sbi_theta = self._sbi_theta(theta_flat)
        est = self.sbi_estimator
        if self.split_embedding:
            theta_emb = est.embedding_net_theta(sbi_theta)
            out = est.net(torch.cat([theta_emb, emb_flat], dim=-1)).squeeze(-1)
        else:
            out = est.unnormalized_log_ratio(sbi_theta, emb_flat.reshape(-1, *self.x_shape))
        return out.reshape(batch)
