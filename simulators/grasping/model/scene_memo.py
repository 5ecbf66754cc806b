"""A memo of a network's scene features, for inference on the same V.

Planning one grasp embeds the same observation up to five times (ranking the prior's draws,
the ascent's objective, the two score checks of its result, the returned log r), and every
embedding runs the CNN over the whole TSDF: about 10 ms per plan and member. The scene part
of the embedding does not depend on the outcome S, so S = 0 and S = 1 share it too.
"""

from __future__ import annotations

from collections import OrderedDict

import torch
from torch import Tensor, nn

__all__ = ["SceneFeatureMemo"]


class SceneFeatureMemo:
    """Scene features of the last ``size`` distinct contexts a module embedded one at a time.

    Read and written only for a single context ``(1, C)`` embedded where no gradient is
    recorded (``torch.is_grad_enabled()`` False), as inference embeds; batches of scenes
    (training, its validation) and anything with gradients on are computed afresh. An
    entry is keyed by the context's shape, dtype and bytes and by the versions of the module's
    parameters, so that another V, or weights changed in place (an optimiser's step,
    ``load_state_dict``), never reads a stale entry.
    """

    def __init__(self, size: int = 4) -> None:
        if size < 1:
            raise ValueError(f"size must be >= 1, got {size}")
        self.size = size
        self._entries: OrderedDict[tuple, Tensor] = OrderedDict()

    @staticmethod
    def _key(context: Tensor, module: nn.Module) -> tuple:
        versions = tuple(p._version for p in module.parameters())
        data = context.detach().cpu().numpy().tobytes()
        return tuple(context.shape), str(context.dtype), data, versions

    @staticmethod
    def _used(context: Tensor) -> bool:
        return len(context) == 1 and not torch.is_grad_enabled()

    def recall(self, context: Tensor, module: nn.Module) -> Tensor | None:
        """The features remembered for ``context`` under ``module``'s current weights, or None."""
        if not self._used(context):
            return None
        key = self._key(context, module)
        if key not in self._entries:
            return None
        self._entries.move_to_end(key)
        return self._entries[key]

    def keep(self, context: Tensor, module: nn.Module, features: Tensor) -> Tensor:
        """Remember ``features`` of ``context`` (one context, no gradients); returns them."""
        if self._used(context):
            self._entries[self._key(context, module)] = features
            while len(self._entries) > self.size:
                self._entries.popitem(last=False)
        return features
