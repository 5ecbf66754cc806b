"""Seeded randomness: one way to run code reproducibly without touching the caller's state.

- :func:`seeded` runs a block with torch's global generator forked and seeded (CPU and, when
  given, CUDA devices), so that the caller's random stream is left as it was;
- :func:`as_generator` builds a ``torch.Generator`` from a seed (or passes one through);
- :func:`as_numpy_rng` does the same for numpy's ``Generator``.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager

import numpy as np
import torch

__all__ = ["seeded", "as_generator", "as_numpy_rng"]


@contextmanager
def seeded(
    seed: int | None, devices: Sequence[torch.device | str | int] | None = None
) -> Iterator[None]:
    """Run a block with torch's global generator forked and seeded; a no-op for ``None``.

    Args:
        seed: the seed; ``None`` runs the block on the caller's random stream.
        devices: CUDA devices whose generators are forked too (none by default: forking every
            visible GPU is slow and only matters for draws made on a GPU).
    """
    if seed is None:
        yield
        return
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ValueError(f"seed must be an int or None, got {seed!r}")
    cuda = [torch.device(d) for d in (devices or [])]
    cuda = [d for d in cuda if d.type == "cuda"]
    with torch.random.fork_rng(devices=cuda):
        torch.manual_seed(int(seed))
        yield


def as_generator(
    seed: int | torch.Generator | None, device: torch.device | str = "cpu"
) -> torch.Generator | None:
    """A ``torch.Generator`` seeded with ``seed`` on ``device``; a generator is returned as is
    and ``None`` gives ``None`` (torch's global stream)."""
    if seed is None or isinstance(seed, torch.Generator):
        return seed
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ValueError(f"seed must be an int, a torch.Generator or None, got {seed!r}")
    return torch.Generator(device=device).manual_seed(int(seed))


def as_numpy_rng(seed: int | np.random.Generator | None) -> np.random.Generator:
    """A numpy generator from a seed, a generator (returned as is) or None (fresh entropy)."""
    if isinstance(seed, np.random.Generator):
        return seed
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))):
        raise ValueError(f"seed must be an int, a numpy Generator or None, got {type(seed)}")
    return np.random.default_rng(seed)
