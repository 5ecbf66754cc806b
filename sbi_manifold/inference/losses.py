r"""Losses of ratio classifiers, on logits :math:`\ell = \log \hat r`.

Both classes are weighted equally and the :math:`K` negatives per positive are averaged:

- :class:`NRELoss`, binary cross-entropy (Hermans et al. 2020, "Likelihood-free MCMC with
  amortized approximate ratio estimators"):
  :math:`-\tfrac12 \mathbb{E}_{\text{joint}}[\log \sigma(\ell)] - \tfrac12
  \mathbb{E}_{\text{marg}}[\log \sigma(-\ell)]`, minimised by :math:`\ell^* = \log r`.
- :class:`BNRELoss` (Delaunoy et al. 2022, "Towards reliable simulation-based inference with
  balanced neural ratio estimation"): the same plus the balance term
  :math:`\lambda\, (\mathbb{E}_{\text{joint}}[d] + \mathbb{E}_{\text{marg}}[d] - 1)^2`,
  :math:`d = \sigma(\ell)`, :math:`\lambda = 100`, which pushes the estimator towards
  conservative posteriors.
- :class:`ContrastiveNRELoss` (NRE-B; Durkan et al. 2020, "On contrastive learning for
  likelihood-free inference"): the positive against its :math:`K` negatives in one softmax,
  :math:`-\mathbb{E}[\ell_0 - \log \sum_{k=0}^{K} e^{\ell_k}]`, whose minimiser is
  :math:`\log r(\theta, x) + c(x)`. The constant :math:`c(x)` cancels in everything a
  posterior does with :math:`\hat r` (SIR weights, MCMC, MAP, HPD ranks), and the loss keeps
  a gradient where the ratio is large: binary cross-entropy saturates there, which leaves
  sharp posteriors too flat at their peak (measured on the rotation task: coverage 0.57 at
  nominal 0.5 with ``"nre"`` whatever the number of simulations).

The losses take logits, not the estimator, so that the caller decides how the negatives are
drawn (from :math:`p(\theta \mid c)` for a conditional prior) and a user can swap the loss
without touching the estimator.

Weighted negatives. Where the marginal is discrete and known per positive, the expectation
:math:`\mathbb{E}_{\text{marg}}` can be taken exactly instead of sampled:
:class:`NRELoss` and :class:`BNRELoss` take ``marginal_weights`` of the negatives' shape
``(K, B)``, summing to 1 over ``K`` for every positive, and weight the negatives by them
instead of averaging them. For a binary outcome whose marginal is estimated from other trials,
``K = 2`` negatives (the two outcomes) with weights their frequencies give the same expected
loss as one sampled negative, with less variance.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["NRELoss", "BNRELoss", "ContrastiveNRELoss"]


class NRELoss(nn.Module):
    r"""Binary cross-entropy of the ratio classifier.

    ``forward(log_r_joint, log_r_marginal)`` with ``log_r_joint`` of shape ``(B,)`` (positives)
    and ``log_r_marginal`` of shape ``(K, B)`` or ``(B,)`` (negatives) returns
    :math:`-\tfrac12 \overline{\log \sigma(\ell_+)} - \tfrac12 \overline{\log \sigma(-\ell_-)}`;
    with ``marginal_weights`` ``(K, B)`` (module docstring) the negatives' mean is
    :math:`\tfrac1B \sum_b \sum_k w_{kb} \log \sigma(-\ell_{kb})`.
    """

    def forward(
        self, log_r_joint: Tensor, log_r_marginal: Tensor, marginal_weights: Tensor | None = None
    ) -> Tensor:
        negative = _marginal_mean(F.logsigmoid(-log_r_marginal), marginal_weights)
        return -0.5 * (F.logsigmoid(log_r_joint).mean() + negative)


def _marginal_mean(values: Tensor, weights: Tensor | None) -> Tensor:
    """The mean of the negatives' ``values``, or their weighted mean (weights ``(K, B)``
    summing to 1 over K) averaged over the positives."""
    if weights is None:
        return values.mean()
    if weights.shape != values.shape or values.dim() != 2:
        raise ValueError(
            f"marginal_weights must have the negatives' shape (K, B) = {tuple(values.shape)}, "
            f"got {tuple(weights.shape)}"
        )
    if not torch.allclose(weights.sum(0), torch.ones_like(weights[0]), atol=1e-5):
        raise ValueError("marginal_weights must sum to 1 over the K negatives of each positive")
    if bool((weights < 0).any()):
        raise ValueError("marginal_weights must be >= 0")
    return (weights * values).sum(0).mean()


class BNRELoss(NRELoss):
    r"""Balanced NRE loss: :class:`NRELoss` plus
    :math:`\lambda (\overline{\sigma(\ell_+)} + \overline{\sigma(\ell_-)} - 1)^2`.

    Args:
        lmbda: weight :math:`\lambda` of the balance term (100 in Delaunoy et al. 2022).
    """

    def __init__(self, lmbda: float = 100.0) -> None:
        super().__init__()
        self.lmbda = float(lmbda)

    def forward(
        self, log_r_joint: Tensor, log_r_marginal: Tensor, marginal_weights: Tensor | None = None
    ) -> Tensor:
        marginal = _marginal_mean(torch.sigmoid(log_r_marginal), marginal_weights)
        balance = torch.sigmoid(log_r_joint).mean() + marginal - 1
        loss = super().forward(log_r_joint, log_r_marginal, marginal_weights)
        return loss + self.lmbda * balance.square()


class ContrastiveNRELoss(nn.Module):
    r"""Contrastive (NRE-B) loss: cross-entropy of picking the positive among ``K + 1``.

    ``forward(log_r_joint, log_r_marginal)`` with ``log_r_joint`` of shape ``(B,)`` and
    ``log_r_marginal`` of shape ``(K, B)`` (``K >= 1`` negatives per positive) returns
    :math:`-\overline{\ell_0 - \operatorname{logsumexp}_k \ell_k} - \log(K + 1)`, which is
    0 for a classifier that cannot tell the positive apart and negative for one that can.
    """

    def forward(self, log_r_joint: Tensor, log_r_marginal: Tensor) -> Tensor:
        if log_r_marginal.dim() == log_r_joint.dim():
            log_r_marginal = log_r_marginal.unsqueeze(0)
        logits = torch.cat([log_r_joint.unsqueeze(0), log_r_marginal], 0)
        k = logits.shape[0]
        return -(log_r_joint - torch.logsumexp(logits, 0)).mean() - math.log(k)
