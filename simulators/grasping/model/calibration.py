r"""Calibration of the predicted success of planned grasps, fitted on held-out scenes.

The ensemble's ratio and the base rate a = p(S = 1) of its training data give a predicted
success :math:`\hat p(h, V) = \sigma(\ell)`, with the logit

.. math:: \ell(h, V) = \log r(S{=}1 \mid h, V) - \log r(S{=}0 \mid h, V) + \log \frac{a}{1 - a}.

For grasps drawn from the prior, :math:`\hat p` is as calibrated as the classifier. The grasps
a planner returns are not prior draws: they are the maxima of :math:`\ell` over many
candidates, and the maximum of a noisy estimate is biased upwards (the winner's curse), so a
planned grasp predicted at 0.9 may succeed 0.7 of the time. The map that corrects this is
measured, not assumed: on scenes held out from training (the ``val`` objects), the planner's
grasps are executed and a logistic map of their logits is fitted by maximum likelihood (Platt
scaling),

.. math:: p(S{=}1 \mid \ell) = \sigma(\alpha \ell + \beta), \qquad \alpha > 0,

which keeps the ranking of grasps (it is increasing in :math:`\ell`) and changes only what
their probabilities say. It is stored in the model's ``model.json`` with what it was fitted on
(``files.write_calibration``) and applied by ``GraspPlanner.success_probability`` to the
planner's grasps alone: fitted on the upper tail of the logits, where the planned grasps lie,
it is no map for prior draws, whose probability stays the classifier's. (Applied to the prior
draws of 1,568 held-out floating scenes, a parallel-jaw map of slope 0.33 turned predictions
of 0.66 into realised rates of 0.22-0.32; the classifier's own were within 0.08, 0.10 and
0.14 of the realised rate in every bin of >= 30 draws on the test objects, pybullet's objects
and its random shapes.)
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["SuccessCalibration", "fit_calibration", "reliability_table", "largest_gap"]


@dataclass(frozen=True)
class SuccessCalibration:
    """The map :math:`p = \\sigma(\\alpha \\ell + \\beta)` of a planner's logits (module docstring).

    Args:
        slope: :math:`\\alpha > 0`.
        intercept: :math:`\\beta`.
        grasps: executed grasps it was fitted on.
        scenes: held-out scenes they were planned in.
        object_set: the object set of those scenes.
        method: the planning method of those grasps ("map", "mle", ...).
        trial_version: the trial that executed them.
    """

    slope: float
    intercept: float
    grasps: int
    scenes: int
    object_set: str
    method: str
    trial_version: str

    def __post_init__(self) -> None:
        if not (math.isfinite(self.slope) and self.slope > 0 and math.isfinite(self.intercept)):
            raise ValueError(
                "a success calibration needs a finite slope > 0 (it must keep the ranking of "
                f"grasps) and a finite intercept, got slope={self.slope!r}, "
                f"intercept={self.intercept!r}"
            )
        if self.grasps < 1 or self.scenes < 1:
            raise ValueError(f"a calibration fitted on {self.grasps} grasps is no calibration")

    @property
    def formula(self) -> str:
        """The map in words, e.g. ``"sigmoid(0.482 l + 0.981)"`` (l: the uncalibrated logit)."""
        sign = "+" if self.intercept >= 0 else "-"
        return f"sigmoid({self.slope:.3f} l {sign} {abs(self.intercept):.3f})"

    def __call__(self, logit):
        """Calibrated p(S = 1) for logits of any shape (a numpy array or a torch tensor)."""
        z = self.slope * logit + self.intercept
        if isinstance(z, np.ndarray) or np.isscalar(z):
            return 1.0 / (1.0 + np.exp(-np.asarray(z, dtype=float)))
        return z.sigmoid()

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict, where: str = "calibration") -> SuccessCalibration:
        """Read :meth:`to_dict`'s output; a missing or wrong field is an error naming it."""
        try:
            return cls(
                slope=float(data["slope"]),
                intercept=float(data["intercept"]),
                grasps=int(data["grasps"]),
                scenes=int(data["scenes"]),
                object_set=str(data["object_set"]),
                method=str(data["method"]),
                trial_version=str(data["trial_version"]),
            )
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"{where} is corrupt: {err}") from err


def fit_calibration(
    logits, successes, ridge: float = 1e-3, max_iter: int = 100
) -> tuple[float, float]:
    """Maximum-likelihood (alpha, beta) of :math:`p = \\sigma(\\alpha \\ell + \\beta)`.

    Newton's method on the Bernoulli log likelihood of the outcomes, with a small ridge
    ``ridge`` (alpha - 1)^2 + ridge beta^2 that keeps the fit finite when the outcomes are
    separable (all successes, say); it starts at the identity (1, 0).

    Args:
        logits: (n,) logits of the executed grasps.
        successes: (n,) outcomes, 0 or 1.

    Raises:
        ValueError: shapes differ, fewer than 2 grasps, non-finite logits, or outcomes not 0/1.
    """
    x = np.asarray(logits, dtype=float).reshape(-1)
    y = np.asarray(successes, dtype=float).reshape(-1)
    if x.shape != y.shape or x.size < 2:
        raise ValueError(f"need as many outcomes as logits, at least 2; got {x.size}, {y.size}")
    if not np.isfinite(x).all():
        raise ValueError("the logits hold NaN or infinite values")
    if not np.isin(y, (0.0, 1.0)).all():
        raise ValueError("outcomes must be 0 or 1")
    w = np.array([1.0, 0.0])
    design = np.stack([x, np.ones_like(x)], axis=1)
    prior = np.array([1.0, 0.0])
    for _ in range(max_iter):
        p = 1.0 / (1.0 + np.exp(-(design @ w)))
        grad = design.T @ (y - p) - 2 * ridge * (w - prior)
        hess = -(design.T * (p * (1 - p))) @ design - 2 * ridge * np.eye(2)
        step = np.linalg.solve(hess, grad)
        w = w - step
        if np.abs(step).max() < 1e-10:
            break
    return float(w[0]), float(w[1])


def reliability_table(predicted, successes, bins: int = 10) -> list[dict]:
    """Per bin of predicted p ([0, 0.1), ..., [0.9, 1]): its count, mean prediction and
    realised success rate (None where the bin is empty)."""
    p = np.asarray(predicted, dtype=float).reshape(-1)
    s = np.asarray(successes, dtype=float).reshape(-1)
    edges = np.linspace(0.0, 1.0, bins + 1)
    out = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        sel = (p >= lo) & ((p < hi) | (hi == 1.0))
        k = int(sel.sum())
        out.append({"low": float(lo), "high": float(hi), "n": k,
                    "mean_p": float(p[sel].mean()) if k else None,
                    "rate": float(s[sel].mean()) if k else None})  # fmt: skip
    return out


def largest_gap(table: list[dict], min_count: int = 30) -> float | None:
    """The largest |mean prediction - realised rate| over the bins of ``reliability_table``
    with at least ``min_count`` grasps (None when no bin has that many)."""
    gaps = [abs(b["mean_p"] - b["rate"]) for b in table if b["n"] >= min_count]
    return max(gaps) if gaps else None
