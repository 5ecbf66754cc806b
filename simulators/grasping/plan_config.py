"""The grasp planning protocol: ``PlanConfig`` (the methods, the MAP's draws, steps and score)
and the paper's protocol, ``PAPER_PROTOCOL``; :mod:`simulators.grasping.planning` runs it."""

from __future__ import annotations

from dataclasses import dataclass

from sbi_manifold.inference.map import Stopping
from simulators.grasping.model.scores import SCORES

__all__ = ["METHODS", "PlanConfig", "PAPER_PROTOCOL"]

METHODS = ("map", "mle", "best_of_prior", "prior")


@dataclass(frozen=True)
class PlanConfig:
    """The planning protocol (:mod:`simulators.grasping.planning` describes each method).

    The defaults make the MAP pay off against the ranked draw it starts from: the ascent starts
    from the ``best_of_prior`` grasp and its result is kept only if it scores at least as high,
    over at most 100 steps, which end once 20 steps have gained no more than 1e-4 of the
    objective (``Stopping``; on 30 test scenes after 43 steps on average, forgoing at most
    7.2e-5 of it, which halves the planning time: ``benchmarks/plan_time.py``).
    :data:`PAPER_PROTOCOL` is the paper's: all 300 steps from the draws with the highest
    posterior density, the result always kept.

    Args:
        num_init_samples: prior draws scored.
        num_to_optimize: best draws optimised together.
        num_iter: Riemannian steps (at most, with ``stop_tolerance``).
        stop_tolerance, stop_patience: end the steps once no start has gained more than
            ``stop_tolerance`` in ``stop_patience`` steps (:class:`Stopping`); None: all
            ``num_iter`` steps.
        learning_rate: step sizes (position, orientation).
        optimizer: ``"sgd"`` (the paper's plain steps, with backtracking) or ``"adam"``.
        score: ``"ensemble"``, ``"mean"`` or ``"min"`` of the members' log ratios.
        keep_best_draw: never return an optimised grasp whose score (log r) is below that of
            the best ranked draw (the ``best_of_prior`` grasp).
        start: ``"posterior"`` (the paper: the ascent starts from the draws with the highest
            log r + log p) or ``"ratio"`` (from the draws with the highest log r, the
            ``best_of_prior`` grasp first).
        smoothing: standard deviations (m, rad) of the hand-pose noise the MAP and MLE
            average their score over (:class:`ScoredEnsemble`); ``(0, 0)``: off.
        smoothing_samples: noise draws of that average (fixed per planner: common random
            numbers, so the objective stays a smooth, deterministic function of h).
        ascent_margin: clearance (m) the hand must keep along the approach at every point of
            the ascent, instead of the prior's (``ClearanceConfig.margin``, 4 mm); a start
            closer than that is not moved. None: the prior's.
    """

    num_init_samples: int = 1000
    num_to_optimize: int = 1
    num_iter: int = 100
    stop_tolerance: float | None = 1e-4
    stop_patience: int = 20
    learning_rate: tuple[float, float] = (0.008, 0.005)
    optimizer: str = "sgd"
    score: str = "ensemble"
    keep_best_draw: bool = True
    start: str = "ratio"
    smoothing: tuple[float, float] = (0.0, 0.0)
    smoothing_samples: int = 8
    ascent_margin: float | None = None

    @property
    def stop(self) -> Stopping | None:
        """The stopping rule of the ascent (None: all ``num_iter`` steps)."""
        if self.stop_tolerance is None:
            return None
        return Stopping(self.stop_tolerance, self.stop_patience)

    def __post_init__(self) -> None:
        if self.score not in SCORES:
            raise ValueError(f"score must be one of {SCORES}, got {self.score!r}")
        if self.start not in ("posterior", "ratio"):
            raise ValueError(f"start must be 'posterior' or 'ratio', got {self.start!r}")
        if self.optimizer not in ("sgd", "adam"):
            raise ValueError(f"optimizer must be 'sgd' or 'adam', got {self.optimizer!r}")
        if self.num_init_samples < 1 or self.num_to_optimize < 1 or self.num_iter < 0:
            raise ValueError("num_init_samples, num_to_optimize must be >= 1, num_iter >= 0")
        if self.stop_tolerance is not None and not (
            self.stop_tolerance >= 0 and self.stop_patience >= 1
        ):
            raise ValueError(
                f"stop_tolerance must be >= 0 (or None) and stop_patience >= 1, got "
                f"{self.stop_tolerance} and {self.stop_patience}"
            )
        if self.ascent_margin is not None and not 0 <= self.ascent_margin < 0.05:
            raise ValueError(f"ascent_margin must be in [0, 0.05) m, got {self.ascent_margin}")
        if len(self.smoothing) != 2 or min(self.smoothing) < 0 or self.smoothing_samples < 1:
            raise ValueError(
                f"smoothing must be two standard deviations >= 0 and smoothing_samples >= 1, "
                f"got {self.smoothing} and {self.smoothing_samples}"
            )


#: The paper's MAP protocol: 1000 draws, the one with the highest log r + log p optimised by
#: 300 plain Riemannian steps, the result returned whatever its score.
PAPER_PROTOCOL = PlanConfig(
    num_iter=300, stop_tolerance=None, keep_best_draw=False, start="posterior"
)
