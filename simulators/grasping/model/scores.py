r"""The score the grasp planner ascends: the ensemble's log ratio, or the mean or the minimum
of its members', optionally averaged over small hand-pose perturbations."""

from __future__ import annotations

import torch
from torch import Tensor

from sbi_manifold.inference import EnsembleRatioEstimator, RatioEstimator
from sbi_manifold.rotations import quaternion_multiply, rotation_vector_to_quaternion

__all__ = ["SCORES", "ScoredEnsemble"]

#: The scores of a planner (``PlanConfig.score``): the paper's log-mean-exp of the members'
#: ratios, their mean log ratio, their smallest.
SCORES = ("ensemble", "mean", "min")


class ScoredEnsemble(RatioEstimator):
    r"""An ensemble whose log ratio is the ``"mean"`` or ``"min"`` of its members' (or, for
    ``"ensemble"``, the ensemble's own log-mean-exp); shapes as the ensemble's.

    With ``smoothing = (sigma_x, sigma_r)`` the score is averaged over ``samples`` fixed
    perturbations of the hand pose, :math:`\bar s(h) = \frac1n \sum_i s(x + \delta_i,
    q \otimes \exp(\omega_i / 2))`, :math:`\delta_i \sim N(0, \sigma_x^2 I_3)`,
    :math:`\omega_i \sim N(0, \sigma_r^2 I_3)` (axis-angle in the hand frame): the ascent then
    seeks grasps whose predicted outcome survives the millimetre and degree errors that flip a
    trial's outcome, instead of a narrow peak of the classifier.

    Args:
        ensemble: an :class:`EnsembleRatioEstimator` (a single network is used as it is).
        score: one of :data:`SCORES`.
        smoothing: ``(sigma_x (m), sigma_r (rad))``; ``(0, 0)`` for none.
        samples: the number ``n`` of perturbations (seeded by ``seed``).
    """

    def __init__(
        self,
        ensemble: RatioEstimator,
        score: str,
        smoothing: tuple[float, float] = (0.0, 0.0),
        samples: int = 8,
        seed: int = 0,
    ) -> None:
        super().__init__(
            ensemble.manifold, ensemble.x_shape, ensemble.context_shape, ensemble.embedding_dim
        )
        if score not in SCORES:
            raise ValueError(f"score must be one of {SCORES}, got {score!r}")
        self.ensemble, self.score = ensemble, score
        self.offsets = None
        if max(smoothing) > 0:
            g = torch.Generator().manual_seed(seed)
            shift = smoothing[0] * torch.randn(samples, 3, generator=g)
            omega = smoothing[1] * torch.randn(samples, 3, generator=g)
            self.offsets = (shift, rotation_vector_to_quaternion(omega))

    def embed(self, x: Tensor, context: Tensor | None = None) -> Tensor:
        return self.ensemble.embed(x, context)

    def log_ratio_from_embedding(self, theta: Tensor, embedding: Tensor) -> Tensor:
        if self.offsets is None:
            return self._score(theta, embedding)
        shift, turn = (t.to(theta).reshape(-1, *([1] * (theta.dim() - 1)), t.shape[-1])
                       for t in self.offsets)  # fmt: skip
        x = theta[..., :3] + shift
        q = quaternion_multiply(theta[..., 3:], turn)  # (n, *S, 4), broadcast
        return self._score(torch.cat([x, q], dim=-1), embedding).mean(0)

    def _score(self, theta: Tensor, embedding: Tensor) -> Tensor:
        if self.score == "ensemble" or not isinstance(self.ensemble, EnsembleRatioEstimator):
            return self.ensemble.log_ratio_from_embedding(theta, embedding)
        members = self.ensemble.member_log_ratios_from_embedding(theta, embedding)
        return members.mean(0) if self.score == "mean" else members.min(0).values
