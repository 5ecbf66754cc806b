r"""How well a grasp classifier ranks the grasps of a scene: the within-scene AUC.

Planning keeps the grasps that score highest in *their own* scene, so what matters is the order
of :math:`\log r(S = 1 \mid h, V)` among a scene's grasps, not its level across scenes. For
scenes :math:`u` with successes :math:`P_u` and failures :math:`N_u` among their trials,

.. math::

    \mathrm{AUC} = \frac{\sum_u \sum_{i \in P_u, j \in N_u} [s_i > s_j] + \tfrac12 [s_i = s_j]}
                        {\sum_u |P_u|\, |N_u|},

the share of (success, failure) pairs of the same scene ordered correctly, pooled over scenes
(a scene with one outcome only has no pairs). Training's validation uses it to record (and,
with ``TrainOptions.stop_on = "auc"``, to choose) the epoch that ranks best;
``benchmarks/heldout_scores.py`` uses it on held-out scenes.
"""

from __future__ import annotations

import torch
from torch import Tensor

from simulators.grasping.model.batches import SceneTensors

__all__ = ["scene_pair_counts", "scene_scores", "within_scene_auc"]


def scene_scores(estimator, scenes: SceneTensors, chunk: int = 16, device="cpu") -> Tensor:
    """log r(S = 1 | h, V) of every grasp of ``scenes``, ``(U, M)`` on the CPU (no gradient).
    The hand views of ``scenes.views``, where read beforehand, are used rather than read again
    (``estimator`` must then be a single network with a hand view)."""
    out = []
    with torch.no_grad():
        for b in range(0, len(scenes), chunk):
            part = scenes.take(torch.arange(b, min(b + chunk, len(scenes))))
            ones = torch.ones(*part.success.shape, 1, device=device)
            emb = estimator.embed(ones, part.contexts().to(device)[:, None])
            grasps = part.grasps.to(device)
            if part.views is None:
                log_r = estimator.log_ratio_from_embedding(grasps, emb)
            else:
                log_r = estimator.log_ratio_from_embedding(grasps, emb, views=part.views.to(device))
            out.append(log_r.cpu())
    return torch.cat(out)


def scene_pair_counts(scores: Tensor, success: Tensor) -> tuple[Tensor, Tensor]:
    """Per scene, the (success, failure) pairs with the success scored higher (ties count one
    half) and the number of pairs, both ``(U,)`` float64; ``scores``, ``success``: ``(U, M)``."""
    if scores.shape != success.shape or scores.dim() != 2:
        raise ValueError(
            f"scores and success must both be (U, M), got {tuple(scores.shape)} and "
            f"{tuple(success.shape)}"
        )
    right, pairs = [], []
    for s, y in zip(scores, success.bool(), strict=True):
        pos, neg = s[y], s[~y]
        diff = pos[:, None] - neg[None, :]
        right.append(float((diff > 0).sum() + 0.5 * (diff == 0).sum()))
        pairs.append(float(len(pos) * len(neg)))
    return torch.tensor(right, dtype=torch.float64), torch.tensor(pairs, dtype=torch.float64)


def within_scene_auc(scores: Tensor, success: Tensor) -> float:
    """The pooled within-scene AUC (module docstring) of ``scores (U, M)`` against ``success
    (U, M)``; NaN where no scene has both outcomes."""
    right, pairs = scene_pair_counts(scores, success)
    total = float(pairs.sum())
    return float(right.sum()) / total if total > 0 else float("nan")
