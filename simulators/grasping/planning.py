r"""Grasp planning on a trained ensemble: MAP, MLE and the best of the prior's draws.

Grasp planning on a scene (paper, "Maximum a posteriori estimation" and "Simulated
experiments"): with :math:`\hat r` the ensemble's ratio and :math:`p(h \mid V)` the prior,

- MAP: :math:`\arg\max_h \log \hat r(S{=}1 \mid h, V) + \log p(h \mid V)`; MLE: the same without
  the prior term, over the prior's support. 1000 prior draws are scored, the best is kept and
  optimised for 300 Riemannian steps h <- exp_h(alpha grad f) (position step 0.008, orientation
  step 0.005: the paper's plain gradient steps; ``optimizer="adam"`` takes Riemannian Adam steps
  instead, whose step length does not shrink where the estimated log ratio is flat). The
  position step is projected onto the prior's box of the scene (``ManifoldPosterior.map``), so
  a grasp whose best position lies on the box's boundary is reached and the iterate never
  leaves the support.
- best-of-prior: the prior draw with the largest :math:`\hat r(S{=}1 \mid h, V)` (no gradient
  steps); random: the success rate of plain prior draws (the data's base rate).

The paper recomputes the MAP (at most 3 times) when the path planner fails. This simulator has a
floating hand and no planner; its nearest counterpart is a grasp whose pre-grasp pose is already
in collision, so a planned grasp that ends as ``"collision"`` is recomputed from fresh prior
draws, at most ``max_recomputes`` times; success rates are reported for the first attempt and
after recomputing. Every stage is seeded; training (per ensemble member) and evaluation (per
scene) resume from what is on disk.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from sbi_manifold.inference import ManifoldPosterior
from simulators.grasping.context import grasp_manifold, pack_context
from simulators.grasping.network import GraspNetworkConfig
from simulators.grasping.prior import ContextGraspPrior

__all__ = ["METHODS", "PlanConfig", "grasp_posterior", "scene_context", "plan_grasp"]

METHODS = ("map", "mle", "best_of_prior")


@dataclass(frozen=True)
class PlanConfig:
    """The planning protocol (defaults: the paper's MAP protocol): prior draws scored, starts
    optimised, Riemannian steps, step sizes (position, orientation) and the optimiser."""

    num_init_samples: int = 1000
    num_to_optimize: int = 1
    num_iter: int = 300
    learning_rate: tuple[float, float] = (0.008, 0.005)
    optimizer: str = "sgd"


def grasp_posterior(estimator, config: GraspNetworkConfig) -> ManifoldPosterior:
    """p(h | S, V) = r(S | h, V) p(h | V) over packed scene contexts."""
    return ManifoldPosterior(
        estimator, ContextGraspPrior(config.prior, config.resolution), grasp_manifold()
    )


def scene_context(scene) -> torch.Tensor:
    """The packed context (N^3 + 10,) of a simulator ``Scene``."""
    return pack_context(scene.tsdf, scene.object_pose, scene.bbox[0], scene.bbox[1])


def plan_grasp(
    posterior: ManifoldPosterior, context: torch.Tensor, method: str, config: PlanConfig, seed: int
) -> np.ndarray:
    """A grasp (7,) float64 for one scene, conditioned on S = 1.

    MAP and MLE are ``posterior.map`` (with and without the prior term): its Riemannian steps
    are projected onto the prior's position box of this scene, so both estimates stay on the
    support of p(h | V) and a maximiser on the box's boundary is reached.

    Args:
        posterior: from :func:`grasp_posterior`.
        context: the scene's packed context.
        method: ``"map"``, ``"mle"`` or ``"best_of_prior"``.
        config: the protocol (prior draws, steps, step sizes, optimiser).
        seed: seed of the prior draws (the same draws for every method).
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    success = torch.ones(1)  # condition on S = 1
    if method == "best_of_prior":
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            draws = posterior.prior_at(context).sample((config.num_init_samples,)).reshape(-1, 7)
        h = draws[torch.argmax(posterior.log_ratio(draws, success, context))]
    else:
        h = posterior.map(
            success,
            context,
            num_init_samples=config.num_init_samples,
            num_to_optimize=config.num_to_optimize,
            num_iter=config.num_iter,
            learning_rate=config.learning_rate,
            prior=method == "map",
            optimizer=config.optimizer,
            seed=seed,
        )
    h = h.detach().double().numpy()
    h[3:] /= np.linalg.norm(h[3:])
    return h
