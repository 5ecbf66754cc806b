r"""Ensembles of ratio estimators.

An ensemble of :math:`n` estimators averages the *ratios*, not the logits:

.. math::

    \log r(\theta, x \mid c) = \log \frac{1}{n} \sum_{i=1}^n \exp \log r_i(\theta, x \mid c)
                            = \operatorname{logsumexp}_i \log r_i - \log n,

computed with ``torch.logsumexp`` so that large or very negative member logits neither overflow
nor underflow. Averaging ratios is what the source paper does (an ensemble of 4) and is known to
give more conservative posteriors than single members (Hermans et al. 2022, "A trust crisis in
simulation-based inference?").

Members trained with the contrastive loss (NRE-B) learn :math:`\log r_i + c_i(x)` with a
constant :math:`c_i(x)` of their own, and the log-mean-exp then weights member :math:`i` by
:math:`e^{c_i(x)}`, an arbitrary factor that lets one member dominate. For them,
``combine="log_ratio"`` averages the logits instead,

.. math::

    \log r(\theta, x \mid c) = \frac{1}{n} \sum_{i=1}^n \log r_i(\theta, x \mid c),

whose :math:`\theta`-dependence does not depend on the constants: the normalised geometric mean
of the members' posteriors. Measured on the rotation task (10^4 simulations, four NRE-B members
with K = 15, 40 observations): KL(exact || learned) 0.016-0.026 for the members, 0.017 for the
log-mean-exp and 0.014 for the mean of the logits, the same as a normalised mixture of the
members' posteriors (which needs a normalising constant per observation).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch
from torch import Tensor, nn

from sbi_manifold.estimator import RatioEstimator
from sbi_manifold.utils.shapes import broadcast_shapes

__all__ = ["EnsembleRatioEstimator"]

COMBINE = ("ratio", "log_ratio")


class EnsembleRatioEstimator(RatioEstimator):
    """Log-mean-exp (or mean) of the members' log ratios.

    Args:
        estimators: at least one :class:`RatioEstimator`, all on the same manifold
            with the same ``x_shape`` and ``context_shape``.
        combine: ``"ratio"`` (default: log-mean-exp, the average ratio) or ``"log_ratio"``
            (the mean log ratio, for members that are exact only up to a constant in theta,
            such as NRE-B's; see the module docstring).

    Attributes:
        estimators: the members, an ``nn.ModuleList``.
        history: list of the members' training histories (set by the trainer).

    The embedding of the ensemble is the concatenation of the members' embeddings, so that
    :meth:`embed` runs every member's (possibly expensive) observation network once.
    """

    def __init__(self, estimators: Sequence[RatioEstimator], combine: str = "ratio") -> None:
        if combine not in COMBINE:
            raise ValueError(f"combine must be one of {COMBINE}, got {combine!r}.")
        estimators = list(estimators)
        if not estimators:
            raise ValueError("estimators must hold at least one RatioEstimator.")
        for i, est in enumerate(estimators):
            if not isinstance(est, RatioEstimator):
                raise ValueError(
                    f"estimators[{i}] is a {type(est).__name__}, not a RatioEstimator."
                )
        first = estimators[0]
        for i, est in enumerate(estimators[1:], start=1):
            if (est.theta_dim, est.x_shape, est.context_shape) != (
                first.theta_dim,
                first.x_shape,
                first.context_shape,
            ):
                raise ValueError(
                    f"estimators[{i}] has (D, x_shape, context_shape) = "
                    f"{(est.theta_dim, est.x_shape, est.context_shape)} but estimators[0] has "
                    f"{(first.theta_dim, first.x_shape, first.context_shape)}."
                )
            if est.manifold != first.manifold:
                raise ValueError(
                    f"estimators[{i}] is on {est.manifold!r} but estimators[0] on "
                    f"{first.manifold!r}."
                )
        super().__init__(
            first.manifold,
            first.x_shape,
            first.context_shape,
            embedding_dim=sum(e.embedding_dim for e in estimators),
        )
        self.estimators = nn.ModuleList(estimators)
        self.combine = combine
        self.splits = [e.embedding_dim for e in estimators]

    def __len__(self) -> int:
        return len(self.estimators)

    def embed(self, x: Tensor, context: Tensor | None = None) -> Tensor:
        """Concatenated member embeddings, shape ``(*B, sum_i E_i)``."""
        embs = [est.embed(x, context) for est in self.estimators]
        batch = broadcast_shapes(*(e.shape[:-1] for e in embs))
        return torch.cat([e.expand(*batch, e.shape[-1]) for e in embs], dim=-1)

    def embed_grouped(self, x: Tensor, contexts: Tensor, context_index: Tensor) -> Tensor:
        """Concatenated members' :meth:`RatioEstimator.embed_grouped`, shape ``(B, sum_i E_i)``."""
        return torch.cat([e.embed_grouped(x, contexts, context_index) for e in self.estimators], -1)

    def member_log_ratios_from_embedding(self, theta: Tensor, embedding: Tensor) -> Tensor:
        """Members' log ratios, shape ``(n, *broadcast(S, S'))``."""
        parts = self._split(embedding)
        return torch.stack(
            [
                est.log_ratio_from_embedding(theta, part)
                for est, part in zip(self.estimators, parts, strict=True)
            ]
        )

    def _split(self, embedding: Tensor) -> tuple[Tensor, ...]:
        """The members' parts of a concatenated embedding."""
        if embedding.dim() < 1 or embedding.shape[-1] != self.embedding_dim:
            raise ValueError(
                f"embedding must have last dimension {self.embedding_dim} (the ensemble's "
                f"concatenated member embeddings), got shape {tuple(embedding.shape)}."
            )
        return embedding.split(self.splits, dim=-1)

    def member_log_ratios(self, theta: Tensor, x: Tensor, context: Tensor | None = None) -> Tensor:
        """Members' log ratios ``(n, *batch)`` for ``theta (*S, D)``, ``x (*B, *x_shape)``."""
        return self.member_log_ratios_from_embedding(theta, self.embed(x, context))

    def log_ratio_from_embedding(self, theta: Tensor, embedding: Tensor) -> Tensor:
        """``logsumexp_i log r_i - log n`` (or ``mean_i log r_i`` with
        ``combine="log_ratio"``), shape ``broadcast(S, S')``."""
        return self._combined(self.member_log_ratios_from_embedding(theta, embedding))

    def log_ratio_given(self, embedding: Tensor) -> Callable[[Tensor], Tensor]:
        """The combined log ratio at one fixed embedding, from each member's own
        :meth:`~sbi_manifold.estimator.RatioEstimator.log_ratio_given` (for inference)."""
        members = [
            est.log_ratio_given(part)
            for est, part in zip(self.estimators, self._split(embedding), strict=True)
        ]
        return lambda theta: self._combined(torch.stack([member(theta) for member in members]))

    def _combined(self, members: Tensor) -> Tensor:
        """The members' log ratios ``(n, *batch)`` combined into ``(*batch)``."""
        if self.combine == "log_ratio":
            return members.mean(dim=0)
        return torch.logsumexp(members, dim=0) - math.log(len(self.estimators))
