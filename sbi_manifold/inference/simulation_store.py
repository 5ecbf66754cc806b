r"""The simulations a trainer has been given: checked, freed of non-finite rows, stored in chunks.

Simulations arrive as chunks :math:`\{(\theta_i, x_i, c_i)\}` with :math:`\theta_i \in
\mathcal{M}` of shape ``(D,)``. A chunk's contexts come one per row or as a table of distinct
contexts with an index per row (``context_index``, e.g. one context per scene shared by its
grasps); tables of later chunks are appended, their indices offset, so each context is stored
once. :meth:`SimulationStore.prepare` checks a chunk (shapes, dtypes, points on the manifold,
agreement with earlier chunks) and drops rows with a NaN or inf in :math:`\theta`, :math:`x` or
their context; :meth:`SimulationStore.add` stores it. Splitting the two lets the caller check
what depends on the data (a conditional prior at the chunk's contexts) before anything is
stored, so a refused chunk leaves the store as it was.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from sbi_manifold.inference.training import Simulations
from sbi_manifold.manifolds import Manifold

__all__ = ["Chunk", "SimulationStore"]


@dataclass(frozen=True)
class Chunk:
    """A checked chunk: ``theta (n, D)``, ``x (n, *X)``, the context table ``(M, *C)`` or
    ``None``, each row's table index ``(n,)`` or ``None``, and what was dropped."""

    theta: Tensor
    x: Tensor
    contexts: Tensor | None
    context_index: Tensor | None
    grouped: bool  # contexts came as a table with an index
    offered: int  # rows given
    dropped: int  # rows with a non-finite entry, not kept

    def first_contexts(self, num: int) -> Tensor:
        """The contexts ``(min(num, n), *C)`` of the first kept rows."""
        if self.contexts is None:
            raise ValueError("context is required: the prior is conditional, p(theta | context).")
        return self.contexts[self.context_index[:num]]


class SimulationStore:
    """Simulations for a parameter manifold, appended chunk by chunk.

    Args:
        manifold: where ``theta`` lives; its rows are checked to lie on it.
        conditional: whether the prior is conditional (every chunk must then carry contexts).
    """

    def __init__(self, manifold: Manifold, conditional: bool) -> None:
        self.manifold = manifold
        self.conditional = conditional
        self._theta: list[Tensor] = []
        self._x: list[Tensor] = []
        self._contexts: list[Tensor] = []  # context tables
        self._context_index: list[Tensor] = []  # rows -> table rows, offsets applied
        self._grouped = False

    def __len__(self) -> int:
        return sum(len(t) for t in self._theta)

    def prepare(
        self,
        theta: Tensor,
        x: Tensor,
        context: Tensor | None = None,
        context_index: Tensor | None = None,
    ) -> Chunk:
        """Check a chunk and drop its non-finite rows; nothing is stored yet.

        Raises:
            ValueError: complex values, wrong or inconsistent shapes, an empty chunk, no row
                left after dropping, or ``theta`` off the manifold.
        """
        theta, x = torch.as_tensor(theta), torch.as_tensor(x)
        context = None if context is None else torch.as_tensor(context)
        if context_index is not None:
            context_index = torch.as_tensor(context_index)
        for name, value in (("theta", theta), ("x", x), ("context", context)):
            if value is not None and value.is_complex():  # casting would drop the imaginary part
                raise ValueError(
                    f"append_simulations: {name} is complex ({value.dtype}); pass real numbers "
                    "(e.g. the real and imaginary parts as features)"
                )
        self._check_shapes(theta, x, context, context_index)
        if len(theta) == 0:
            raise ValueError(
                "append_simulations: theta and x hold no simulations (their first dimension "
                "is 0); pass at least one."
            )
        if context is not None and len(context) == 0:
            raise ValueError("append_simulations: context holds no rows (first dimension 0).")

        valid = _finite_rows(theta) & _finite_rows(x)
        index = None
        if context is not None:
            index = torch.arange(len(theta)) if context_index is None else context_index.long()
            valid &= _finite_rows(context)[index]
            index = index[valid]
        offered, dropped = len(valid), int((~valid).sum())
        if dropped == offered:
            raise ValueError(
                f"append_simulations: no valid simulations left: all {offered} rows hold a NaN "
                "or inf in theta, x or their context."
            )
        theta, x = theta[valid], x[valid]
        self.manifold.check(theta, "theta")
        return Chunk(
            theta.float(),
            x.float(),
            None if context is None else context.float(),
            index,
            context_index is not None,
            offered,
            dropped,
        )

    def add(self, chunk: Chunk) -> None:
        """Store a chunk made by :meth:`prepare` (its table indices offset past earlier ones)."""
        if chunk.contexts is not None:
            offset = sum(len(c) for c in self._contexts)
            self._context_index.append(chunk.context_index + offset)
            self._contexts.append(chunk.contexts)
            self._grouped |= chunk.grouped
        self._theta.append(chunk.theta)
        self._x.append(chunk.x)

    def stored(self) -> Simulations:
        """The stored simulations, contexts kept as a table (see :class:`Simulations`)."""
        if not self._theta:
            raise ValueError("no simulations: call append_simulations(theta, x) first.")
        contexts = torch.cat(self._contexts) if self._contexts else None
        index = torch.cat(self._context_index) if self._contexts else None
        return Simulations(
            torch.cat(self._theta), torch.cat(self._x), contexts, index, self._grouped
        )

    def _check_shapes(
        self, theta: Tensor, x: Tensor, context: Tensor | None, context_index: Tensor | None
    ) -> None:
        d = int(self.manifold.D)
        if theta.dim() != 2 or theta.shape[1] != d:
            raise ValueError(f"theta must have shape (N, {d}), got {tuple(theta.shape)}.")
        n = theta.shape[0]
        if x.dim() < 2 or x.shape[0] != n:
            raise ValueError(
                f"x must have shape (N, *x_shape) with N = {n} rows like theta, "
                f"got {tuple(x.shape)}."
            )
        if self.conditional and context is None:
            raise ValueError("context is required: the prior is conditional, p(theta | context).")
        if context_index is not None:
            if context is None:
                raise ValueError("context_index was given without a context table.")
            if context_index.shape != (n,) or context_index.is_floating_point():
                raise ValueError(
                    f"context_index must be an integer tensor of shape ({n},), got "
                    f"{context_index.dtype} of shape {tuple(context_index.shape)}."
                )
            if n and (int(context_index.min()) < 0 or int(context_index.max()) >= len(context)):
                raise ValueError(f"context_index must lie in [0, {len(context)}).")
        elif context is not None and (context.dim() < 2 or context.shape[0] != n):
            raise ValueError(
                f"context must have shape (N, *context_shape) with N = {n} (or pass "
                f"context_index), got {tuple(context.shape)}."
            )
        if self._x and tuple(x.shape[1:]) != tuple(self._x[0].shape[1:]):
            raise ValueError(
                f"x has event shape {tuple(x.shape[1:])} but earlier simulations had "
                f"{tuple(self._x[0].shape[1:])}."
            )
        if self._theta and (context is None) != (not self._contexts):
            raise ValueError("context must be given for all simulations or for none.")
        if self._contexts and tuple(context.shape[1:]) != tuple(self._contexts[0].shape[1:]):
            raise ValueError(
                f"context has event shape {tuple(context.shape[1:])} but earlier simulations "
                f"had {tuple(self._contexts[0].shape[1:])}."
            )


def _finite_rows(value: Tensor) -> Tensor:
    """``(N, ...) -> (N,)`` bool: every entry of the row is finite."""
    return torch.isfinite(value.reshape(value.shape[0], -1)).all(dim=1)
