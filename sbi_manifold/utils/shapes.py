"""Shape arithmetic in plain Python, for inner loops where torch's own costs show."""

from __future__ import annotations

import torch

__all__ = ["broadcast_shapes"]


def broadcast_shapes(*shapes: tuple[int, ...] | torch.Size) -> torch.Size:
    """NumPy broadcasting of shapes, in plain Python (``torch.broadcast_shapes`` costs tens of
    microseconds per call, which shows in the inner loops of MAP and MCMC).

    Raises:
        RuntimeError: when the shapes do not broadcast (as ``torch.broadcast_shapes`` does).
    """
    n = max((len(s) for s in shapes), default=0)
    out = [1] * n
    for shape in shapes:
        for i, size in enumerate(shape, start=n - len(shape)):
            if size != out[i]:
                if out[i] == 1:
                    out[i] = size
                elif size != 1:
                    raise RuntimeError(f"shapes {[tuple(s) for s in shapes]} do not broadcast")
    return torch.Size(out)
