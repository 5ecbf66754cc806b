r"""Grasp planning on a trained ensemble: ``GraspPlanner`` (MAP, MLE, ranked and random prior
draws).

With :math:`\hat r` the ensemble's ratio and :math:`p(h \mid V)` the prior (paper, "Maximum a
posteriori estimation" and "Simulated experiments"):

- ``"map"``: :math:`\arg\max_h s(h) + \log p(h \mid V)`, ``"mle"``: :math:`\arg\max_h s(h)` over
  the prior's support, with :math:`s = \log \hat r(S{=}1 \mid h, V)`. 1000 prior draws are
  scored, the best ``num_to_optimize`` are optimised for ``num_iter`` Riemannian steps (the
  paper: 300, :data:`PAPER_PROTOCOL`; default 100)
  :math:`h \leftarrow \exp_h(\alpha \operatorname{grad} f)` (position step 0.008, orientation step
  0.005; ``ManifoldPosterior.map``: projected onto the prior's position box, and a step that
  lowers :math:`f` is undone and its step size halved, so the ascent never loses ground on
  :math:`f`).
- ``"best_of_prior"``: the draw with the largest :math:`s`; ``"prior"``: one random draw.

The score :math:`s` (``PlanConfig.score``): ``"ensemble"`` is the paper's
:math:`\log \frac1n \sum_i \hat r_i`, which the most optimistic member dominates; ``"mean"``
is :math:`\frac1n \sum_i \log \hat r_i` and ``"min"`` :math:`\min_i \log \hat r_i`, more
conservative: gradient ascent on a classifier seeks the places where it is wrong, and a point
all members agree on is less likely to be one. ``start="ratio"`` starts the ascent from the
draws ranked highest by :math:`s` (the ``best_of_prior`` grasp first) instead of those with the
highest :math:`f`, and with ``keep_best_draw`` the optimised grasp is returned only if its
score :math:`s` is at least that of the best ranked draw, which is returned otherwise: the
defaults (``start="ratio"``, ``keep_best_draw=True``), so that the MAP is never predicted to
do worse than ranking the draws. ``smoothing`` averages the score over small hand-pose
perturbations (:class:`ScoredEnsemble`). The predicted log r returned with a grasp is always
the paper's ensemble :math:`\log \hat r(S{=}1 \mid h, V)`.

Predicted success probability: the head gives :math:`\ell_S = \log \hat r(S \mid h, V)` for both
outcomes, and with a base rate :math:`a \approx p(S{=}1)` (the training data's),
:math:`p(S{=}1 \mid h, V) \approx a e^{\ell_1} / (a e^{\ell_1} + (1 - a) e^{\ell_0})`.

The geometric baseline is :func:`simulators.grasping.baselines.geometric_grasp`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from sbi_manifold.inference import ManifoldPosterior, RatioEstimator
from sbi_manifold.inference.map import riemannian_map
from simulators.grasping.context import grasp_manifold, scene_context, tsdf_context
from simulators.grasping.hand.hands import DEFAULT_HAND
from simulators.grasping.model.calibration import SuccessCalibration
from simulators.grasping.model.files import (
    load_model,
    model_base_rate,
    model_calibration,
    pretrained_model_path,
)
from simulators.grasping.model.network import GraspNetworkConfig
from simulators.grasping.model.scores import ScoredEnsemble
from simulators.grasping.perception.tsdf import WORKSPACE_ORIGIN, TSDFVolume
from simulators.grasping.plan_config import METHODS, PAPER_PROTOCOL, PlanConfig
from simulators.grasping.prior.feasible import NoFeasibleGraspError
from simulators.grasping.prior.paper import ContextGraspPrior
from simulators.grasping.prior.planning import DrawCache, PlanningPrior

__all__ = [
    "METHODS",
    "MAX_FEASIBILITY_CHECKS",
    "PlanConfig",
    "PAPER_PROTOCOL",
    "PlannedGrasp",
    "GraspPlanner",
]

#: A check of the executing robot, ``h (7,) -> bool`` (e.g. the arm's reach), or None.
Feasible = Callable[[np.ndarray], bool] | None
#: Ranked draws a ``feasible`` check is tried on before the planner gives up on it.
MAX_FEASIBILITY_CHECKS = 20


def _unit_grasp(h: Tensor) -> np.ndarray:
    """h (7,) as float64 numbers with a unit quaternion."""
    out = h.detach().double().cpu().numpy()
    out[3:] /= np.linalg.norm(out[3:])
    return out


def _passing(draws: Tensor, order: Tensor, feasible, k: int) -> Tensor:
    """The first ``k`` indices of ``order`` whose draws pass ``feasible`` (at most
    :data:`MAX_FEASIBILITY_CHECKS` tried, in order), or ``order[:1]`` when none does."""
    chosen = []
    for i in order[:MAX_FEASIBILITY_CHECKS].tolist():
        if feasible(_unit_grasp(draws[i])):
            chosen.append(i)
            if len(chosen) == k:
                break
    return torch.tensor(chosen, dtype=torch.long) if chosen else order[:1]


class PlannedGrasp(NamedTuple):
    """A planned grasp: ``h`` (7,) float64 (x, y, z, qw, qx, qy, qz), unit quaternion, and the
    ensemble's predicted ``log_r`` = log r(S=1 | h, V)."""

    h: np.ndarray
    log_r: float


class GraspPlanner:
    """Plans grasps from a trained ensemble.

    Args:
        estimator: the trained ratio estimator (ensemble or network).
        network_config: its architecture (the prior's parameters and the TSDF resolution).
        config: the planning protocol.
        base_rate: p(S = 1) of the training data, for :meth:`success_probability` (None: the
            planner plans, and refuses to turn log ratios into probabilities).
        calibration: the map of predicted successes fitted on executed planned grasps of
            held-out scenes (``model.calibration``), applied by :meth:`success_probability`
            to planned grasps;
            None: the uncalibrated prediction.

    Example::

        planner = GraspPlanner.pretrained()
        h, log_r = planner.plan(scene, method="map")
    """

    def __init__(
        self,
        estimator: RatioEstimator,
        network_config: GraspNetworkConfig,
        config: PlanConfig | None = None,
        base_rate: float | None = None,
        calibration: SuccessCalibration | None = None,
    ) -> None:
        self.estimator = estimator.eval()
        self.calibration = calibration
        self.network_config = network_config
        self.config = config or PlanConfig()
        self.base_rate = None if base_rate is None else float(base_rate)
        self.prior = ContextGraspPrior(
            network_config.prior, network_config.resolution, hand=network_config.hand
        )
        self._posteriors: dict[str, ManifoldPosterior] = {}
        self._cache = DrawCache()

    @classmethod
    def load(cls, folder: str | os.PathLike, config: PlanConfig | None = None) -> GraspPlanner:
        """A planner on the model in ``folder`` (written by ``sbi-grasp train``); CPU.

        Raises:
            FileNotFoundError, ValueError: a file of the model is missing, corrupt or edited
                (:func:`~simulators.grasping.model.files.load_model`,
                :func:`~simulators.grasping.model.files.model_base_rate`); the message names it.
        """
        estimator, network_config = load_model(folder)
        return cls(
            estimator, network_config, config, model_base_rate(folder), model_calibration(folder)
        )

    @classmethod
    def pretrained(cls, config: PlanConfig | None = None, hand: str = DEFAULT_HAND) -> GraspPlanner:
        """A planner on the ensemble shipped with the package for ``hand`` (see
        ``models/grasp/MODEL.md`` for the Robotiq 3F's).

        Raises:
            ValueError: an unknown hand (the message lists the known ones).
            FileNotFoundError: this installation ships no trained model for that hand.
        """
        folder = pretrained_model_path(hand)
        if not (folder / "model.json").is_file():
            raise FileNotFoundError(
                f"no shipped grasp model for the hand {hand!r} in {str(folder)!r}: train one "
                f"with `sbi-grasp train --hand {hand}` and use GraspPlanner.load(folder)"
            )
        return cls.load(folder, config)

    def posterior(
        self, score: str | None = None, prior: str = "map", ascent: bool = False
    ) -> ManifoldPosterior:
        """The planner's objective as a posterior: r(S | h, V) (member ``score``) times
        ``p_paper(h | V)`` (``prior="map"``) or 1 (``"mle"``) on the prior's support; with
        ``ascent``, the objective the MAP's ascent climbs (the score averaged over
        ``config.smoothing``, the support with ``config.ascent_margin``)."""
        score = score or self.config.score
        cfg = self.config
        smoothing = tuple(cfg.smoothing) if ascent else (0.0, 0.0)
        margin = cfg.ascent_margin if ascent else None
        key = f"{score}/{prior}/{smoothing}/{cfg.smoothing_samples}/{margin}"
        if key not in self._posteriors:
            self._posteriors[key] = ManifoldPosterior(
                ScoredEnsemble(self.estimator, score, smoothing, cfg.smoothing_samples),
                PlanningPrior(self.prior, prior == "map", self._cache, margin),
                grasp_manifold(),
            )
        return self._posteriors[key]

    # ------------------------------------------------------------------ planning
    def plan(
        self, scene, method: str = "map", seed: int | None = None, feasible: Feasible = None
    ) -> PlannedGrasp:
        """Plan a grasp for a simulator ``Scene`` (seed: default the scene's seed; ``feasible``:
        see :meth:`plan_context`)."""
        seed = scene.seed if seed is None else seed
        return self.plan_context(scene_context(scene), method, seed, feasible)

    def plan_from_tsdf(
        self,
        tsdf: np.ndarray | TSDFVolume,
        method: str = "map",
        seed: int = 0,
        size: float = 0.30,
        origin: tuple[float, float, float] = WORKSPACE_ORIGIN,
    ) -> PlannedGrasp:
        """Plan a grasp for a TSDF from elsewhere: a grid (N, N, N) in [-1, 1] over the cube of
        side ``size`` at ``origin`` (world frame, table top at z = 0), or a ``TSDFVolume``."""
        volume = tsdf if isinstance(tsdf, TSDFVolume) else TSDFVolume(tsdf, size, origin)
        n = self.network_config.resolution
        if volume.resolution != n:
            raise ValueError(f"the model takes a {n}^3 TSDF, got {volume.resolution}^3")
        side = self.network_config.workspace_size
        if abs(volume.size - side) > 1e-9 or not np.allclose(volume.origin, WORKSPACE_ORIGIN):
            raise ValueError(
                f"the model works on the {side} m cube with lower corner {WORKSPACE_ORIGIN}, got "
                f"a {volume.size} m cube at {tuple(volume.origin.tolist())}"
            )
        return self.plan_context(tsdf_context(volume), method, seed)

    def plan_context(
        self, context: Tensor, method: str, seed: int, feasible: Feasible = None
    ) -> PlannedGrasp:
        """Plan a grasp for one packed context (N^3 + 10,).

        ``feasible``: a check of the robot that will execute the grasp, ``h (7,) -> bool``
        (e.g. the arm's reach, ``lambda h: cell.feasibility(h) == "ok"``). The ranked draws are
        then taken in order of r until one passes (at most :data:`MAX_FEASIBILITY_CHECKS`
        tried; the best-ranked draw when none does), the ascent starts from the passing ones,
        and an ascended grasp that fails the check gives way to the draw it started from.
        """
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        cfg = self.config
        success = torch.ones(1)
        if method == "prior":
            h = self._draws(context, seed, 1)[0]
        else:
            draws = self._draws(context, seed)
            post = self.posterior()
            with torch.no_grad():
                scores = post.log_ratio(draws, success, context)
            order = torch.argsort(scores, descending=True, stable=True)  # ties: argmax first
            if feasible is not None:
                order = _passing(draws, order, feasible, cfg.num_to_optimize)
            h = start = draws[order[0]]
            if method != "best_of_prior" and cfg.start == "posterior":
                result = self.posterior(prior=method, ascent=True).map(
                    success, context, num_init_samples=len(draws),
                    num_to_optimize=cfg.num_to_optimize, num_iter=cfg.num_iter,
                    learning_rate=cfg.learning_rate, prior=True,
                    optimizer=cfg.optimizer, seed=seed, return_result=True, stop=cfg.stop,
                )  # fmt: skip
                h = self._accept(result, h, context, method)
            elif method != "best_of_prior":
                starts = draws[order[: cfg.num_to_optimize]]
                if cfg.ascent_margin is not None:  # starts closer than the margin stay put
                    starts = starts[self.posterior(prior=method, ascent=True)
                                    .prior_at(context).feasible(starts)]  # fmt: skip
                if len(starts):
                    result = self._ascend(starts, context, method)
                    h = self._accept(result, h, context, method)
            if feasible is not None and h is not start and not feasible(_unit_grasp(h)):
                h = start
        h = _unit_grasp(h)
        return PlannedGrasp(h, float(self.log_ratio(h, context)))

    def _draws(self, context: Tensor, seed: int, n: int | None = None) -> Tensor:
        """The first ``n`` (default ``num_init_samples``) prior draws of a seed (``map``'s).

        Where V leaves so little room that the truncated prior's rejection sampler gives up
        before ``n`` draws (``NoFeasibleGraspError``; measured on 10-25% of the pybullet
        scenes, most of which still had hundreds of feasible draws), a quarter as many are
        drawn, down to 16, instead of giving up on the scene."""
        n = n or self.config.num_init_samples
        while True:
            try:
                with torch.random.fork_rng(devices=[]):
                    torch.manual_seed(int(seed))
                    draws = self.posterior(prior="map").prior_at(context).sample((n,))
                return draws.reshape(n, 7).float()
            except NoFeasibleGraspError:
                if n <= 16:
                    raise
                n = max(16, n // 4)

    def _ascend(self, init: Tensor, context: Tensor, method: str):
        """Riemannian ascent of the objective from the given starts ``(K, 7)`` (``start="ratio"``:
        the draws the score ranks highest), steps projected onto the prior's box."""
        post = self.posterior(prior=method, ascent=True)
        objective = post.potential(torch.ones(1), context, prior=True)
        box = post.prior_at(context).distributions[0]
        inf = torch.full((4,), math.inf)
        bounds = (torch.cat([box.low.reshape(3).float(), -inf]),
                  torch.cat([box.high.reshape(3).float(), inf]))  # fmt: skip
        cfg = self.config
        return riemannian_map(
            objective, grasp_manifold(), init, num_to_optimize=len(init), num_iter=cfg.num_iter,
            learning_rate=cfg.learning_rate, optimizer=cfg.optimizer, bounds=bounds,
            stop=cfg.stop,
        )  # fmt: skip

    def _accept(self, result, draw: Tensor, context: Tensor, method: str) -> Tensor:
        """The best optimised grasp in the prior's support (``result.points`` is sorted by the
        objective); the best ranked draw when none is, or, with ``keep_best_draw``, when the
        draw's score (the member-combined log r) is higher."""
        post = self.posterior(prior=method)
        ok = post.prior_at(context).feasible(result.points)
        if not ok.any():
            return draw
        best = result.points[int(torch.nonzero(ok)[0])]
        if self.config.keep_best_draw and self._score(best, context) < self._score(draw, context):
            return draw  # (scores smoothed as the ascent's objective)
        return best

    def _score(self, h: Tensor, context: Tensor) -> float:
        h = torch.as_tensor(h, dtype=torch.float32).reshape(1, 7)
        with torch.no_grad():
            return float(self.posterior(ascent=True).log_ratio(h, torch.ones(1), context)[0])

    def _objective(self, h: Tensor, context: Tensor, method: str) -> float:
        h = torch.as_tensor(h, dtype=torch.float32).reshape(1, 7)
        with torch.no_grad():
            return float(self.posterior(prior=method).log_prob(h, torch.ones(1), context)[0])

    # --------------------------------------------------------------- predictions
    def log_ratio(self, h, context: Tensor, outcome: int = 1) -> Tensor:
        """The ensemble's log r(S | h, V) for grasps h (*, 7) (no gradients)."""
        h = torch.as_tensor(np.asarray(h, dtype=np.float32))
        with torch.no_grad():
            outcomes = torch.full((1,), float(outcome))
            return self.posterior("ensemble").log_ratio(h, outcomes, context)

    def success_logit(self, h, context: Tensor) -> Tensor:
        """The logit of the uncalibrated predicted p(S = 1 | h, V) for grasps h (*, 7):
        log r(S=1 | h, V) - log r(S=0 | h, V) + log(a / (1 - a)), a the base rate.

        Raises:
            ValueError: the planner was made without the base rate of its training data.
        """
        a = self.base_rate
        if a is None:
            raise ValueError(
                "this planner has no base rate p(S = 1) of its training data, so its log "
                "ratios give no probability: pass base_rate= (GraspPlanner.load reads it)"
            )
        l1, l0 = self.log_ratio(h, context, 1), self.log_ratio(h, context, 0)
        return l1 - l0 + math.log(a / (1 - a))

    def success_probability(self, h, context: Tensor, planned: bool = False) -> Tensor:
        """Predicted p(S = 1 | h, V) for grasps h (*, 7): the sigmoid of :meth:`success_logit`.

        Args:
            planned: h are grasps this planner returned (the maxima of the logit over many
                candidates), not prior draws: their probability goes through the planner's
                ``calibration``, fitted on such grasps, where it has one. For prior draws the
                classifier's own probability is the calibrated one (NRE trains it on them),
                and the map fitted on the upper tail would distort it (see
                ``model.calibration``).

        Raises:
            ValueError: the planner was made without the base rate of its training data.
        """
        logit = self.success_logit(h, context)
        if planned and self.calibration is not None:
            return self.calibration(logit)
        return torch.sigmoid(logit)
