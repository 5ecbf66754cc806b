r"""The prior term of the grasp planner's objective, and the draws it starts from.

:class:`PlanningPrior` maps a packed scene context to the term the MAP (or MLE) adds to
:math:`\log \hat r(S{=}1 \mid h, V)`: the paper's :math:`\log p(h \mid V)` (box x orientation
mixture) for the MAP, 0 for the MLE, and :math:`-\infty` outside the prior's support (the
position box, and for the default prior the grasps V does not rule out). Its draws are the
scene prior's own; :class:`DrawCache` remembers them, so that ranking the seed's draws and
starting the MAP from the same draws rejection-samples them once.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor
from torch.distributions import Distribution

from sbi_manifold.distributions import ProductDistribution
from simulators.grasping.context import unpack_context
from simulators.grasping.prior.paper import ContextGraspPrior, grasp_prior

__all__ = ["PlanningPrior", "DrawCache"]


class _PlanningPrior(ProductDistribution):
    """The objective's prior term for one scene: the paper's ``p(h | V)`` (the box x the
    orientation mixture) for the MAP, or the box alone (density 1 on it) for the MLE; its draws
    are the scene's own prior's (truncated to the grasps V does not rule out, by default).

    As a product with a box factor, the library projects every Riemannian step onto the box.
    Outside the truncated prior's support the log density is ``-inf``, so a step that leaves it
    is undone (without the test, measured on a test scene, the MAP slid down to the table top
    where the open hand hits the table). With ``margin``, the support is that of the prior with
    the hand's boxes inflated by ``margin`` instead: an ascent that must keep more clearance
    than the draws. The truncated prior's normaliser Z(V) is left out: a
    constant per V, it moves neither the MAP nor its gradient.
    """

    def __init__(
        self,
        draws: Distribution,
        paper: ProductDistribution,
        density: bool,
        cache=None,
        key=b"",
        margin: float | None = None,
    ) -> None:
        super().__init__(paper.distributions, validate_args=False)
        # the MAP's steps stay on the manifold by construction and log_prob tests the box and
        # V's support itself: the product's support check (log_prob_on_support) is skipped
        self._trusted_points = True
        self.draws, self.density, self.cache, self.key = draws, density, cache, key
        self.support_prior = draws
        if margin is not None and hasattr(draws, "with_margin"):
            self.support_prior = draws.with_margin(margin)

    def sample(self, sample_shape=()) -> Tensor:
        if self.cache is None:
            return self.draws.sample(sample_shape)
        return self.cache.sample(self.draws, self.key, sample_shape)

    def log_prob(self, value: Tensor) -> Tensor:
        box = self.distributions[0]
        inside = ((value[..., :3] >= box.low) & (value[..., :3] <= box.high)).all(-1)
        inside = inside & self.feasible(value)
        if not self.density:
            return torch.where(inside, 0.0, -math.inf).to(value.dtype)
        lp = super().log_prob(value)
        return torch.where(inside, lp, torch.full_like(lp, -math.inf))

    def feasible(self, value: Tensor) -> Tensor:
        """Whether grasps ``value`` (*S, 7) lie in the scene prior's support."""
        if hasattr(self.support_prior, "feasible"):
            return self.support_prior.feasible(value)
        return torch.ones(value.shape[:-1], dtype=torch.bool)


class DrawCache:
    """Draws of the truncated prior remembered by (prior, shape, torch's random state): the
    planner ranks the seed's 1000 draws and the MAP then draws the same 1000 from the same
    seed; rejection sampling them again cost about 0.2 s. A hit returns the draws and moves
    the random state to where sampling would have left it, so it equals sampling again."""

    def __init__(self, size: int = 4) -> None:
        self.size, self.entries = size, {}

    def sample(self, dist: Distribution, scene: bytes, sample_shape) -> Tensor:
        key = (scene, tuple(torch.Size(sample_shape)), torch.get_rng_state().numpy().tobytes())
        if key in self.entries:
            draws, state = self.entries[key]
            torch.set_rng_state(state)
            return draws.clone()
        draws = dist.sample(sample_shape)
        if len(self.entries) >= self.size:
            self.entries.pop(next(iter(self.entries)))
        self.entries[key] = (draws.clone(), torch.get_rng_state())
        return draws


class PlanningPrior:
    """Conditional prior ``context (1, C) -> _PlanningPrior`` for the planner's objective.
    The scene prior of a context is built once and kept (``cache`` its draws)."""

    def __init__(
        self,
        prior: ContextGraspPrior,
        density: bool,
        cache: DrawCache,
        margin: float | None = None,
    ) -> None:
        self.prior, self.density, self.cache, self.margin = prior, density, cache, margin
        self._last: tuple[bytes, Distribution] | None = None

    def scene_prior(self, context: Tensor) -> tuple[Distribution, bytes]:
        """``prior(context)`` (the same object for the same context) and the context's bytes."""
        digest = context.detach().cpu().numpy().tobytes()
        if self._last is None or self._last[0] != digest:
            self._last = (digest, self.prior(context))
        return self._last[1], digest

    def __call__(self, context: Tensor) -> Distribution:
        context = torch.as_tensor(context)
        context = context[None] if context.dim() == 1 else context
        _, _, low, high = unpack_context(context, self.prior.resolution)
        paper = grasp_prior(
            low.double().numpy(), high.double().numpy(), self.prior.config, validate_args=False
        )
        scene, digest = self.scene_prior(context)
        return _PlanningPrior(scene, paper, self.density, self.cache, digest, self.margin)
