r"""The ratio-estimator protocol shared by networks, training, ensembles and posteriors.

This module sits below :mod:`sbi_manifold.nn` and :mod:`sbi_manifold.inference`, which both
build on it.

A ratio estimator approximates the likelihood-to-evidence ratio

.. math::

    \log r(\theta, x \mid c) = \log \frac{p(x \mid \theta, c)}{p(x \mid c)}
                            = \log \frac{p(\theta \mid x, c)}{p(\theta \mid c)},

for parameters :math:`\theta` on a manifold :math:`\mathcal{M}` (flat points of ambient size
``D``), an observation :math:`x` of event shape ``x_shape`` and an optional context :math:`c` of
event shape ``context_shape`` (the conditioning variable of a conditional prior
:math:`p(\theta \mid c)`). The unnormalised log posterior is then
:math:`\log r(\theta, x \mid c) + \log p(\theta \mid c)`.

The computation is split in two so that an expensive observation embedding is computed once and
reused for many parameters (MAP from many starts, MCMC chains, training batches grouped by scene):

- ``embed(x, context)`` maps ``x`` of shape ``(*B, *x_shape)`` and ``context`` of shape
  ``(*B', *context_shape)`` (``*B`` and ``*B'`` broadcastable) to an embedding of shape
  ``(*broadcast(B, B'), embedding_dim)``;
- ``log_ratio_from_embedding(theta, embedding)`` maps ``theta`` of shape ``(*S, D)`` and an
  embedding of shape ``(*S', embedding_dim)`` (``*S`` and ``*S'`` broadcastable) to
  :math:`\log r` of shape ``broadcast(S, S')``; it is differentiable in ``theta``.

``embed_grouped(x, contexts, context_index)`` embeds rows ``x`` of shape ``(B, *x_shape)``
whose contexts are ``contexts[context_index]`` for a table ``contexts`` of shape
``(U, *context_shape)``; the default gathers the contexts and calls ``embed``, and networks with an
expensive context embedding override it to embed each of the ``U`` contexts once (training batches
grouped by scene).

``log_ratio_given(embedding)`` returns the function :math:`\theta \mapsto \log r` at one fixed
embedding, which inference calls many times; the default wraps ``log_ratio_from_embedding`` and
:class:`~sbi_manifold.nn.RatioNetwork` folds the embedding into its first layer
(:mod:`sbi_manifold.folding`).

``forward(theta, x, context)`` composes both. For instance, 1000 parameters for one observation:
``emb = est.embed(x[None])`` (shape ``(1, E)``), then ``est.log_ratio_from_embedding(theta, emb)``
with ``theta`` of shape ``(1000, D)`` gives ``(1000,)``.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor, nn

from sbi_manifold.manifolds import Manifold
from sbi_manifold.utils.shapes import broadcast_shapes

__all__ = [
    "RatioEstimator",
    "broadcast_theta_embedding",
    "broadcast_leading",
    "batch_shape_of",
    "broadcast_shapes",
]


def batch_shape_of(value: Tensor, event_shape: tuple[int, ...], name: str) -> torch.Size:
    """Leading (batch) shape of ``value`` whose trailing shape must equal ``event_shape``.

    Args:
        value: a tensor of shape ``(*B, *event_shape)``.
        event_shape: the expected trailing shape.
        name: the argument's name, used in the error message.

    Returns:
        ``B`` as a ``torch.Size``.

    Raises:
        ValueError: if the trailing dimensions of ``value`` are not ``event_shape``.
    """
    n = len(event_shape)
    if value.dim() < n or tuple(value.shape[value.dim() - n :]) != tuple(event_shape):
        raise ValueError(
            f"{name} must have shape (*batch, {', '.join(map(str, event_shape))}) "
            f"but has shape {tuple(value.shape)}."
        )
    return value.shape[: value.dim() - n]


def broadcast_theta_embedding(
    theta: Tensor, embedding: Tensor, theta_dim: int
) -> tuple[Tensor, Tensor, torch.Size]:
    """Broadcast ``theta`` and an embedding against each other and flatten the batch.

    Args:
        theta: parameters of shape ``(*S, D)``.
        embedding: embeddings of shape ``(*S', E)``; ``S`` and ``S'`` must broadcast.
        theta_dim: the expected ``D``.

    Returns:
        ``(theta_flat (N, D), embedding_flat (N, E), batch_shape)`` with
        ``N = prod(batch_shape)`` and ``batch_shape = broadcast(S, S')``.
    """
    if theta.dim() < 1 or theta.shape[-1] != theta_dim:
        raise ValueError(
            f"theta must have shape (*batch, {theta_dim}) but has shape {tuple(theta.shape)}."
        )
    if embedding.dim() < 1:
        raise ValueError("embedding must have shape (*batch, embedding_dim).")
    theta_b, emb_b, batch = broadcast_leading(theta, embedding, "theta", "embedding")
    return theta_b.reshape(-1, theta.shape[-1]), emb_b.reshape(-1, embedding.shape[-1]), batch


def broadcast_leading(
    a: Tensor, b: Tensor, a_name: str, b_name: str
) -> tuple[Tensor, Tensor, torch.Size]:
    """Expand ``a (*S, A)`` and ``b (*S', B)`` to ``(*batch, A)`` and ``(*batch, B)``, with
    ``batch = broadcast(S, S')``; a ValueError naming both when the batch shapes do not broadcast.
    """
    try:
        batch = broadcast_shapes(a.shape[:-1], b.shape[:-1])
    except RuntimeError as err:
        raise ValueError(
            f"{a_name} batch shape {tuple(a.shape[:-1])} and {b_name} batch shape "
            f"{tuple(b.shape[:-1])} do not broadcast."
        ) from err
    return a.expand(*batch, a.shape[-1]), b.expand(*batch, b.shape[-1]), batch


class RatioEstimator(nn.Module):
    r"""Base class of every estimator of :math:`\log r(\theta, x \mid c)`.

    Subclasses implement :meth:`embed` and :meth:`log_ratio_from_embedding`; ``forward`` composes
    them.

    Args:
        manifold: the parameter manifold (points of shape ``(*, D)``, ``D = manifold.D``).
        x_shape: event shape of one observation ``x``.
        context_shape: event shape of one context ``c``, or ``None`` when there is no context.
        embedding_dim: size ``E`` of the vector returned by :meth:`embed`.

    Attributes:
        manifold: the parameter manifold.
        theta_dim: ``D``, the size of a point.
        x_shape: event shape of one observation.
        context_shape: event shape of one context, or ``None``.
        embedding_dim: size of the embedding returned by :meth:`embed`.
        history: training curves, set by the trainer (``None`` before training).
    """

    def __init__(
        self,
        manifold: Manifold,
        x_shape: tuple[int, ...] | torch.Size,
        context_shape: tuple[int, ...] | torch.Size | None = None,
        embedding_dim: int = 0,
    ) -> None:
        super().__init__()
        self.manifold = manifold
        self.theta_dim = int(manifold.D)
        self.x_shape = tuple(int(s) for s in x_shape)
        self.context_shape = None if context_shape is None else tuple(int(s) for s in context_shape)
        self.embedding_dim = int(embedding_dim)
        self.history = None

    def check_context(self, context: Tensor | None) -> None:
        """Raise ``ValueError`` when ``context`` is given without being expected, or vice versa."""
        if self.context_shape is None and context is not None:
            raise ValueError("context was given but this estimator was built without a context.")
        if self.context_shape is not None and context is None:
            raise ValueError(
                f"this estimator needs a context of shape (*batch, {self.context_shape})."
            )

    def embed(self, x: Tensor, context: Tensor | None = None) -> Tensor:
        """Embed observations (and contexts).

        Args:
            x: observations of shape ``(*B, *x_shape)``.
            context: contexts of shape ``(*B', *context_shape)`` or ``None``.

        Returns:
            Embedding of shape ``(*broadcast(B, B'), embedding_dim)``.
        """
        raise NotImplementedError

    def embed_grouped(self, x: Tensor, contexts: Tensor, context_index: Tensor) -> Tensor:
        """Embed rows whose contexts come from a table: ``embed(x, contexts[context_index])``.

        Args:
            x: observations of shape ``(B, *x_shape)``.
            contexts: the distinct contexts, shape ``(U, *context_shape)``.
            context_index: row ``b`` uses ``contexts[context_index[b]]``; shape ``(B,)``.

        Returns:
            Embedding of shape ``(B, embedding_dim)``. Override to embed each context once.
        """
        return self.embed(x, contexts[context_index])

    def log_ratio_from_embedding(self, theta: Tensor, embedding: Tensor) -> Tensor:
        r"""Evaluate :math:`\log r` from a precomputed embedding.

        Args:
            theta: parameters of shape ``(*S, D)``.
            embedding: output of :meth:`embed`, shape ``(*S', embedding_dim)``, ``S'``
                broadcastable with ``S``.

        Returns:
            Log ratios of shape ``broadcast(S, S')``, differentiable in ``theta``.
        """
        raise NotImplementedError

    def log_ratio_given(self, embedding: Tensor) -> Callable[[Tensor], Tensor]:
        r"""The function :math:`\theta \mapsto \log r(\theta, x \mid c)` at one fixed embedding,
        for inference (MAP, MCMC, sampling); networks override it with a faster form.

        Args:
            embedding: output of :meth:`embed`, shape ``(*S', embedding_dim)``.

        Returns:
            A function of ``theta (*S, D)`` giving ``broadcast(S, S')`` log ratios,
            differentiable in ``theta`` (not necessarily in the estimator's weights: train with
            :meth:`log_ratio_from_embedding`).
        """
        return lambda theta: self.log_ratio_from_embedding(theta, embedding)

    def forward(self, theta: Tensor, x: Tensor, context: Tensor | None = None) -> Tensor:
        r"""Log ratio :math:`\log r(\theta, x \mid c)`.

        Args:
            theta: parameters of shape ``(*S, D)``, e.g. ``(B, D)``.
            x: observations of shape ``(*B, *x_shape)``, e.g. ``(B, *x_shape)``.
            context: contexts of shape ``(*B', *context_shape)`` or ``None``.

        Returns:
            Log ratios of shape ``broadcast(S, B, B')``, e.g. ``(B,)``.
        """
        return self.log_ratio_from_embedding(theta, self.embed(x, context))
