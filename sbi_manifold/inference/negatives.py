r"""Contrastive parameters theta' for NRE: draws independent of x given the context.

For a positive :math:`(\theta_i, x_i, c_i)` of a batch:

- unconditional prior :math:`p(\theta)`: :math:`\theta' = \theta_j` for a random
  :math:`j \ne i` of the same batch, a draw of :math:`p(\theta)` independent of :math:`x_i`
  (shuffling across the batch, as sbi and lampe do);
- conditional prior :math:`p(\theta \mid c)`: a fresh draw :math:`\theta' \sim p(\theta
  \mid c_i)`. Shuffling would draw from the marginal :math:`\int p(\theta \mid c) p(c) dc`
  instead and bias the learnt ratio by :math:`p(\theta \mid c) / p(\theta)`. With a context
  table, the rows sharing a context get distinct draws of one batched call.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor
from torch.distributions import Distribution

__all__ = ["draw_negatives"]


def draw_negatives(
    prior: Distribution | Callable[[Tensor], Distribution],
    conditional: bool,
    theta: Tensor,
    context: Tensor | None = None,
    num_negatives: int = 1,
    context_index: Tensor | None = None,
) -> Tensor:
    r"""Draw contrastive parameters :math:`\theta'` for each row of a batch.

    Args:
        prior: the prior, a distribution or (``conditional``) a callable ``context ->
            Distribution``.
        conditional: whether ``prior`` is conditional.
        theta: the batch's parameters ``(B, D)``.
        context: the batch's contexts ``(B, *C)``, or with ``context_index`` a table
            ``(U, *C)`` (required with a conditional prior).
        num_negatives: ``K``, the number of negatives per positive.
        context_index: ``(B,)`` rows of ``context`` of each row, or ``None``.

    Returns:
        ``(K, B, D)``: with an unconditional prior ``theta[j]`` for random ``j != i``;
        with a conditional prior fresh draws from ``prior(context)`` (row ``i`` from
        :math:`p(\theta \mid c_i)`, independent across rows). Uses torch's global random
        state.
    """
    b, d = theta.shape
    if not conditional:
        if b < 2:
            raise ValueError("shuffling negatives needs a batch of at least 2 simulations.")
        offsets = torch.randint(1, b, (num_negatives, b))
        return theta[(torch.arange(b) + offsets) % b]
    if context is None:
        raise ValueError("context is required to sample from a conditional prior.")
    u = len(context)
    if context_index is None:
        rank, per_context = torch.zeros(b, dtype=torch.long), 1
        context_index = torch.arange(b)
    else:
        rank = _rank_within_group(context_index)
        per_context = int(rank.max()) + 1
    with torch.no_grad():
        draws = prior(context).sample((num_negatives * per_context,))
    if tuple(draws.shape) != (num_negatives * per_context, u, d):
        raise ValueError(
            f"prior(context) must have batch_shape ({u},) and event_shape ({d},); its "
            f"samples have shape {tuple(draws.shape[1:])}."
        )
    draws = draws.reshape(num_negatives, per_context, u, d)
    return draws[:, rank, context_index].to(theta)


def _rank_within_group(index: Tensor) -> Tensor:
    """``(B,)`` ints -> ``(B,)``: how many earlier rows share each row's value (0, 1, ...)."""
    order = torch.argsort(index, stable=True)
    sorted_index = index[order]
    starts = torch.searchsorted(sorted_index, sorted_index, side="left")
    rank = torch.empty_like(index)
    rank[order] = torch.arange(len(index)) - starts
    return rank
